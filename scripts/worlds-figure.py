#!/usr/bin/env python3
"""Two pictures for the README (issue 23).

    .venv/bin/python scripts/worlds-figure.py worlds CLASSIC_DIR STREET_DIR SCENE OUT.jpg
        the four cameras of scene SCENE of a classic set (top row) and of a street set
        (bottom row), as `fisheyedet synth` wrote them
    .venv/bin/python scripts/worlds-figure.py detections MODEL.onnx[,MODEL2.onnx…] DIR SCENE OUT.jpg
        the four cameras of scene SCENE of DIR with each MODEL's detections (a row per model,
        in the order given), each drawn by `fisheyedet detect --draw`

The binary is target/release/fisheyedet.
"""

import os
import subprocess
import sys
import tempfile

from PIL import Image, ImageDraw

CAMERAS = ["FV", "MVL", "MVR", "RV"]
ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
TILE = (320, 241)


def frame(folder, scene, cam):
    for ext in ("jpg", "png"):
        p = os.path.join(folder, "images", f"{int(scene):05d}_{cam}.{ext}")
        if os.path.exists(p):
            return p
    sys.exit(f"{folder}: no image for scene {scene} {cam}")


def row(paths, label):
    strip = Image.new("RGB", (TILE[0] * 4, TILE[1]))
    for k, p in enumerate(paths):
        tile = Image.open(p).convert("RGB").resize(TILE)
        ImageDraw.Draw(tile).text((6, 6), f"{label} {CAMERAS[k]}", fill=(255, 255, 0))
        strip.paste(tile, (k * TILE[0], 0))
    return strip


def main():
    kind, a, b, scene, out = sys.argv[1:6]
    if kind == "worlds":
        rows = [row([frame(a, scene, c) for c in CAMERAS], "classic"),
                row([frame(b, scene, c) for c in CAMERAS], "street")]
    else:
        binary = os.path.join(ROOT, "target", "release", "fisheyedet")
        rows = []
        with tempfile.TemporaryDirectory() as tmp:
            for m, model in enumerate(a.split(",")):
                drawn = []
                for c in CAMERAS:
                    d = os.path.join(tmp, f"{m}-{c}.png")
                    subprocess.run([binary, "detect", "--model", model, frame(b, scene, c), "--draw", d],
                                   check=True, stdout=subprocess.DEVNULL)
                    drawn.append(d)
                rows.append(row(drawn, os.path.basename(model)[:-5]))
    sheet = Image.new("RGB", (TILE[0] * 4, TILE[1] * len(rows)))
    for k, r in enumerate(rows):
        sheet.paste(r, (0, k * TILE[1]))
    sheet.save(out, quality=85)


if __name__ == "__main__":
    main()
