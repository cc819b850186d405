"""Cross-checks fisheyedet's inference inputs and outputs against Python implementations.

    onnxruntime_outputs.py outputs MANIFEST.json
        Each case names a graph, the float32 input Rust fed it and the raw head tensors Rust
        got back (little-endian f32 files). Python onnxruntime runs the same graph on the same
        input; every output must match to 1e-4 absolute + 1e-4 relative (thread scheduling
        may reorder float sums; nothing else may differ).

    onnxruntime_outputs.py preprocess SPEC.json
        Rust's decoded RGB pixels are resized by Pillow (Image.resize, BILINEAR, the filter the
        contract names) and normalised with numpy; Rust's tensor must be within 1 grey level
        (1/255, in the normalised units) at every value and 0.25 levels on average (both round
        to 8 bits with different fixed-point precision, so some values differ by one level). Rust's
        JPEG decode is compared with Pillow's decode of the same file: mean difference under
        1 level (two conforming decoders may differ by rounding).

Run by `cargo test`; by hand with .venv/bin/python.
"""

import json
import sys

import numpy as np
import onnxruntime as ort
from PIL import Image


def outputs(path):
    cases = json.load(open(path))
    worst = 0.0
    for c in cases:
        sess = ort.InferenceSession(c["model"], providers=["CPUExecutionProvider"])
        x = np.fromfile(c["input"]["file"], "<f4").reshape(c["input"]["shape"])
        names = [o["name"] for o in c["outputs"]]
        got = sess.run(names, {c["input"]["name"]: x})
        for o, want in zip(c["outputs"], got):
            rust = np.fromfile(o["file"], "<f4").reshape(o["shape"])
            if rust.shape != want.shape:
                sys.exit(f"{c['model']} {o['name']}: Rust shape {rust.shape}, Python {want.shape}")
            err = np.abs(rust - want)
            worst = max(worst, float(err.max()))
            if not np.all(err <= 1e-4 + 1e-4 * np.abs(want)):
                sys.exit(f"{c['model']} {o['name']}: max abs difference {err.max():.3e}")
    print(f"onnxruntime: {len(cases)} graphs agree (max abs difference {worst:.2e})")


def preprocess(path):
    s = json.load(open(path))
    w, h = s["size"]
    mw, mh = s["input"]
    mean, std = np.array(s["mean"], "f4"), np.array(s["std"], "f4")
    rust_pixels = np.fromfile(s["decoded"], np.uint8).reshape(h, w, 3)
    pil = np.asarray(Image.open(s["jpeg"]).convert("RGB"))
    dec = np.abs(pil.astype(int) - rust_pixels.astype(int))
    if dec.mean() >= 1.0:
        sys.exit(f"preprocess: JPEG decode differs from Pillow by {dec.mean():.3f} levels on average")
    resized = np.asarray(Image.fromarray(rust_pixels).resize((mw, mh), Image.BILINEAR), "f4")
    want = ((resized / 255.0 - mean) / std).transpose(2, 0, 1)
    rust = np.fromfile(s["tensor"], "<f4").reshape(3, mh, mw)
    levels = np.abs(rust - want) * std[:, None, None] * 255.0
    if levels.max() > 1.0 + 1e-3 or levels.mean() > 0.25:
        sys.exit(f"preprocess: tensor differs from Pillow by max {levels.max():.3f}, mean {levels.mean():.4f} levels")
    print(
        f"preprocess: agrees with Pillow (resize: max {levels.max():.2f}, mean {levels.mean():.4f} levels; "
        f"JPEG decode vs Pillow: max {dec.max()}, mean {dec.mean():.3f} levels)"
    )


if __name__ == "__main__":
    {"outputs": outputs, "preprocess": preprocess}[sys.argv[1]](sys.argv[2])
