#!/usr/bin/env python3
"""Exports trained FisheyeDetNet representations to ONNX graphs that follow the fisheyedet
contract (models/README.md): input `images` [N, 3, H, W] with a dynamic batch axis, the three raw
heads `head_s8`, `head_s16`, `head_s32`, and the `fisheyedet` metadata.

    .venv-train/bin/python models/training/export.py --checkpoint out/train-half/best.pt --out models/
    .venv-train/bin/python models/training/export.py --paper-size --out out/paper/   # untrained, 544x288

Each graph is checked before it is kept: onnx.checker, then ONNX Runtime against PyTorch on a
batch of 4 (real frames when --frames is given, else seeded noise) to 1e-4 (max |difference| of
the raw heads).
"""

import argparse
import json
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from data import CLASSES, MEAN, STD  # noqa: E402
from model import FisheyeDetNet, SingleRepresentation  # noqa: E402
from onnx_init import runtime_diff  # noqa: E402
from reps import rep_kind  # noqa: E402

STRIDES = [8, 16, 32]
OUTPUTS = ["head_s8", "head_s16", "head_s32"]
# YOLOv3's anchors at 416 px, for the untrained paper-size graph (training computes its own).
YOLOV3_ANCHORS = [[[10, 13], [16, 30], [33, 23]], [[30, 61], [62, 45], [59, 119]], [[116, 90], [156, 198], [373, 326]]]
TOLERANCE = 1e-4


def sample_batch(frames, w, h):
    from PIL import Image
    if frames:
        files = sorted(os.path.join(frames, f) for f in os.listdir(frames) if f.endswith((".jpg", ".png")))[:4]
        arr = np.stack([np.asarray(Image.open(f).convert("RGB").resize((w, h), Image.BILINEAR), np.float32) / 255.0 for f in files])
    else:
        arr = np.random.default_rng(0).random((4, h, w, 3), np.float32)
    return np.ascontiguousarray(((arr - MEAN) / STD).transpose(0, 3, 1, 2).astype(np.float32))


def export_one(net, rep, anchors, size, path, name, description, frames):
    import onnx
    w, h = size
    kind, rays = rep_kind(rep)
    single = SingleRepresentation(net, rep).eval()
    dummy = torch.zeros(1, 3, h, w)
    torch.onnx.export(single, (dummy,), path, dynamo=False, opset_version=17, input_names=["images"],
                      output_names=OUTPUTS, dynamic_axes={k: {0: "N"} for k in ["images", *OUTPUTS]})
    model = onnx.load(path)
    meta = {
        "schema_version": 1,
        "name": name,
        "description": description,
        "representation": kind,
        "classes": CLASSES,
        "input": {"name": "images", "width": w, "height": h, "resize": "stretch",
                  "mean": [float(v) for v in MEAN], "std": [float(v) for v in STD], "pad_value": 0.0},
        "strides": STRIDES,
        "anchors": anchors,
        "rays": rays,
        "outputs": OUTPUTS,
    }
    del model.metadata_props[:]
    entry = model.metadata_props.add()
    entry.key, entry.value = "fisheyedet", json.dumps(meta)
    model.producer_name = "fisheyedet models/training/export.py"
    onnx.checker.check_model(model, full_check=True)
    onnx.save(model, path)
    x = sample_batch(frames, w, h)
    diff = runtime_diff(single, path, x)
    if diff > TOLERANCE:
        os.remove(path)
        raise SystemExit(f"{path}: ONNX Runtime differs from PyTorch by {diff:.2e} > {TOLERANCE}")
    print(f"{path}: {os.path.getsize(path) / 1e6:.2f} MB, ONNX Runtime vs PyTorch max |diff| {diff:.2e} on a batch of {len(x)}")
    return diff


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--frames", help="a folder of frames for the ORT-vs-PyTorch check")
    ap.add_argument("--paper-size", action="store_true", help="untrained ResNet18 polygon24 at 544x288")
    ap.add_argument("--description", default="")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    torch.manual_seed(0)
    if args.paper_size:
        # ResNet18 (width 1.0) with the decoder at 0.3125 of YOLOv3's: 13.2 M parameters, the
        # paper's ~13 M (YOLOv3's full decoder would make it 32 M).
        net = FisheyeDetNet(["polygon24"], classes=len(CLASSES), width=1.0, head_width=0.3125).eval()
        params = sum(p.numel() for p in SingleRepresentation(net, "polygon24").parameters())
        export_one(net, "polygon24", YOLOV3_ANCHORS, (544, 288), os.path.join(args.out, "polygon24-paper.onnx"),
                   "polygon24-paper-untrained",
                   f"UNTRAINED paper-size FisheyeDetNet (ResNet18 width 1.0, YOLOv3-style decoder at width 0.3125, polygon 24 rays, 544x288, "
                   f"{params / 1e6:.1f} M parameters, seeded init): for benchmarks of the real network's cost only.",
                   args.frames)
        return
    ck = torch.load(args.checkpoint, weights_only=False)
    net = FisheyeDetNet(ck["reps"], classes=len(ck["classes"]), width=ck["width"], head_width=ck.get("head_width"))
    net.load_state_dict(ck["model"])
    net.eval()
    for rep in ck["reps"]:
        params = sum(p.numel() for p in SingleRepresentation(net, rep).parameters())
        desc = (f"FisheyeDetNet {rep}: ResNet18 encoder at width {ck['width']}, YOLOv3 decoder, {params / 1e6:.2f} M parameters, "
                f"{ck['input'][0]}x{ck['input'][1]} input, epoch {ck['epoch']} checkpoint. {args.description} See models/README.md.")
        export_one(net, rep, ck["anchors"][rep], tuple(ck["input"]), os.path.join(args.out, f"{rep}.onnx"), rep, desc.strip(), args.frames)


if __name__ == "__main__":
    main()
