"""Stores an fp32 ONNX graph's weights as fp16, so the bundled graphs take half the space in
the repository. ONNX Runtime runs the graph as fp32: each fp16 initializer feeds a Cast to
float, and the session's constant folding turns every Cast back into an fp32 weight when the
graph is loaded. So inference speed is unchanged. Only the weights are rounded to fp16.

Usage: compact-graph.py IN.onnx OUT.onnx [--check FRAMES_DIR]

--check runs both graphs in onnxruntime on the first 16 images of FRAMES_DIR (stretched to the
input, normalised as the contract says). It prints the largest absolute difference of every
output head, and the largest relative to that head's range. The graph's metadata (the
fisheyedet contract) is kept as it is. Initializers under 16 elements stay fp32.
"""

import json
import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper


def compact(model):
    g = model.graph
    keep, casts = [], []
    for init in g.initializer:
        if init.data_type != TensorProto.FLOAT or np.prod(init.dims) < 16:
            keep.append(init)
            continue
        w = numpy_helper.to_array(init)
        half = numpy_helper.from_array(w.astype(np.float16), init.name + "__fp16")
        keep.append(half)
        casts.append(helper.make_node("Cast", [half.name], [init.name], to=TensorProto.FLOAT,
                                      name=init.name + "__upcast"))
    del g.initializer[:]
    g.initializer.extend(keep)
    nodes = list(g.node)
    del g.node[:]
    g.node.extend(casts + nodes)
    return model


def run(path, x):
    import onnxruntime as ort
    s = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    return {o.name: v for o, v in zip(s.get_outputs(), s.run(None, {s.get_inputs()[0].name: x}))}


def frames(model, folder):
    from PIL import Image
    meta = {p.key: p.value for p in model.metadata_props}
    spec = json.loads(meta["fisheyedet"])["input"]
    w, h = spec["width"], spec["height"]
    mean, std = np.array(spec["mean"], np.float32), np.array(spec["std"], np.float32)
    names = sorted(f for f in os.listdir(folder) if f.lower().endswith((".jpg", ".png")))[:16]
    xs = [(np.asarray(Image.open(os.path.join(folder, n)).convert("RGB").resize((w, h), Image.BILINEAR),
                      np.float32) / 255.0 - mean) / std for n in names]
    return np.ascontiguousarray(np.stack(xs).transpose(0, 3, 1, 2).astype(np.float32))


def main():
    src, dst = sys.argv[1], sys.argv[2]
    model = onnx.load(src)
    out = compact(onnx.load(src))
    onnx.checker.check_model(out)
    onnx.save(out, dst)
    print(f"{src}: {os.path.getsize(src) / 2**20:.2f} MiB -> {dst}: {os.path.getsize(dst) / 2**20:.2f} MiB")
    if "--check" in sys.argv:
        x = frames(model, sys.argv[sys.argv.index("--check") + 1])
        a, b = run(src, x), run(dst, x)
        for k in a:
            d = float(np.abs(a[k] - b[k]).max())
            span = float(a[k].max() - a[k].min())
            print(f"  {k}: max |fp32 - fp16-stored| {d:.3g} ({d / span:.2e} of its range) on {len(x)} frames")


if __name__ == "__main__":
    main()
