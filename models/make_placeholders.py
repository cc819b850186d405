#!/usr/bin/env python3
"""Builds the four UNTRAINED placeholder graphs in models/ (until the training issue replaces
them with trained FisheyeDetNet exports).

    .venv/bin/python models/make_placeholders.py

Each graph follows the fisheyedet ONNX contract (models/README.md) exactly as a trained export
will: input `images` float32 [N, 3, 288, 544] (the paper's 544x288, stretch resize, ImageNet
mean/std), three raw heads at strides 8/16/32 with three YOLOv3 anchors each, two classes
(vehicle, pedestrian), and the representation's extra channels (polygon: 24 rays).

The network is a small seeded random convolutional encoder (five 3x3 stride-2 conv+ReLU
stages, 16-32-64-128-256 channels, a 1x1 head per scale) built directly with the `onnx`
helper API, so the placeholders need no PyTorch. Its weights are random (seed 2026), and the
objectness bias is calibrated with Python onnxruntime so that about a dozen cells of the
committed sample picture pass the default score threshold: the detections it makes are
meaningless, but not an empty list nor a flood of 300. It exists so `fisheyedet detect` and the service run out
of the box on graphs with the real input size, output shapes and cost profile of a small model.
"""

import json
import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

HERE = os.path.dirname(os.path.abspath(__file__))
W, H = 544, 288
STRIDES = [8, 16, 32]
ANCHORS = [[[10, 13], [16, 30], [33, 23]], [[30, 61], [62, 45], [59, 119]], [[116, 90], [156, 198], [373, 326]]]
CLASSES = ["vehicle", "pedestrian"]
# FISHEYEDET_WIDTH_MULT=4 makes a heavier variant of the same graph for benchmarks only
# (about the paper network's cost on CPU); the bundled graphs use 1.
WIDTHS = [w * int(os.environ.get("FISHEYEDET_WIDTH_MULT", "1")) for w in (16, 32, 64, 128, 256)]
SEED = 2026
REPS = {"box": ("box", 0), "oriented_box": ("oriented_box", 0), "ellipse": ("ellipse", 0), "polygon24": ("polygon", 24)}


def conv(nodes, inits, rng, x, cin, cout, k, stride, name, relu=True, bias=None, gain=1.0):
    w = (gain * rng.normal(0, np.sqrt(2.0 / (cin * k * k)), (cout, cin, k, k))).astype(np.float32)
    b = np.zeros(cout, np.float32) if bias is None else bias.astype(np.float32)
    inits += [numpy_helper.from_array(w, f"{name}.w"), numpy_helper.from_array(b, f"{name}.b")]
    out = f"{name}.out"
    nodes.append(helper.make_node("Conv", [x, f"{name}.w", f"{name}.b"], [out], kernel_shape=[k, k],
                                  strides=[stride, stride], pads=[k // 2] * 4))
    if relu:
        nodes.append(helper.make_node("Relu", [out], [f"{name}.relu"]))
        return f"{name}.relu"
    return out


def sample_tensor():
    """The committed test picture, resized and normalised as fisheyedet does (Pillow BILINEAR)."""
    from PIL import Image
    img = Image.open(os.path.join(HERE, "..", "tests", "fixtures", "sample_1280x966.jpg")).convert("RGB")
    a = np.asarray(img.resize((W, H), Image.BILINEAR), np.float32) / 255.0
    a = (a - np.array([0.485, 0.456, 0.406], np.float32)) / np.array([0.229, 0.224, 0.225], np.float32)
    return a.transpose(2, 0, 1)[None].copy()


def calibrate(model, cpa, target=12):
    """Objectness bias that lets about `target` cells of the sample picture pass score 0.25."""
    import onnxruntime as ort
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    outs = sess.run(None, {"images": sample_tensor()})
    obj, pmax = [], []
    for o in outs:
        t = o[0].reshape(3, cpa, -1)
        obj.append(t[:, 4].ravel())
        logits = t[:, 5:5 + len(CLASSES)]
        e = np.exp(logits - logits.max(1, keepdims=True))
        pmax.append((e.max(1) / e.sum(1)).ravel())
    obj, pmax = np.concatenate(obj), np.concatenate(pmax)
    lo, hi = -50.0, 50.0
    for _ in range(60):  # bisection: the bias at which `target` cells score >= 0.25
        mid = (lo + hi) / 2
        n = int((pmax / (1 + np.exp(-(obj + mid))) >= 0.25).sum())
        lo, hi = (mid, hi) if n < target else (lo, mid)
    return hi


def build(key, obj_bias=None):
    rep, rays = REPS[key]
    k_extra = {"box": 0, "oriented_box": 1, "ellipse": 1, "polygon": rays}[rep]
    cpa = 5 + len(CLASSES) + k_extra
    rng = np.random.default_rng(SEED)
    nodes, inits = [], []
    x, cin = "images", 3
    feats = {}
    for i, cout in enumerate(WIDTHS):
        x = conv(nodes, inits, rng, x, cin, cout, 3, 2, f"enc{i}")
        cin = cout
        feats[2 ** (i + 1)] = (x, cout)
    outputs, out_infos = [], []
    for s in STRIDES:
        fx, fc = feats[s]
        bias = np.zeros(3 * cpa, np.float32)
        for a in range(3):
            bias[a * cpa + 4] = 0.0 if obj_bias is None else obj_bias
        name = f"head_s{s}"
        # Small head weights keep the raw regressions near 0, so the untrained shapes stay
        # near their anchors instead of spraying across the image.
        o = conv(nodes, inits, rng, fx, fc, 3 * cpa, 1, 1, name, relu=False, bias=bias, gain=0.05)
        nodes.append(helper.make_node("Identity", [o], [name]))
        outputs.append(name)
        out_infos.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, ["N", 3 * cpa, -(-H // s), -(-W // s)]))
    inp = helper.make_tensor_value_info("images", TensorProto.FLOAT, ["N", 3, H, W])
    graph = helper.make_graph(nodes, f"fisheyedet_{key}_untrained", [inp], out_infos, inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="fisheyedet-placeholders")
    model.ir_version = 8
    meta = {
        "schema_version": 1,
        "name": f"{key}-untrained",
        "description": f"UNTRAINED placeholder (random weights, seed {SEED}; objectness bias {(obj_bias or 0.0):.3f} calibrated so that about a dozen cells of tests/fixtures/sample_1280x966.jpg pass score 0.25): contract-conformant, detections meaningless. See models/README.md.",
        "representation": rep,
        "classes": CLASSES,
        "input": {"name": "images", "width": W, "height": H, "resize": "stretch",
                  "mean": [0.485, 0.456, 0.406], "std": [0.229, 0.224, 0.225], "pad_value": 0.0},
        "strides": STRIDES,
        "anchors": ANCHORS,
        "rays": rays,
        "outputs": outputs,
    }
    helper.set_model_props(model, {"fisheyedet": json.dumps(meta)})
    onnx.checker.check_model(model, full_check=True)
    if obj_bias is None:
        return build(key, calibrate(model, cpa))
    return model


def main():
    out_dir = sys.argv[1] if len(sys.argv) > 1 else HERE
    only = os.environ.get("FISHEYEDET_ONLY")
    for key in REPS:
        if only and key != only:
            continue
        path = os.path.join(out_dir, f"{key}.onnx")
        onnx.save(build(key), path)
        print(f"{path}: {os.path.getsize(path) / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
