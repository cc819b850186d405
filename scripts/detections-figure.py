#!/usr/bin/env python3
"""The four bundled graphs' detections on one frame, as a 2×2 picture (box, oriented box /
ellipse, polygon-24), each drawn by `fisheyedet detect --draw`.

    .venv/bin/python scripts/detections-figure.py FRAME.jpg OUT.jpg
"""

import os
import subprocess
import sys
import tempfile

from PIL import Image, ImageDraw

MODELS = ["box", "oriented_box", "ellipse", "polygon24"]


def main(frame, out):
    root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
    binary = os.path.join(root, "target", "release", "fisheyedet")
    sheet = Image.new("RGB", (1280, 966))
    with tempfile.TemporaryDirectory() as tmp:
        for k, m in enumerate(MODELS):
            drawn = os.path.join(tmp, f"{m}.png")
            subprocess.run([binary, "detect", "--model", os.path.join(root, "models", f"{m}.onnx"), frame,
                            "--draw", drawn], check=True, stdout=subprocess.DEVNULL)
            tile = Image.open(drawn).convert("RGB").resize((640, 483))
            ImageDraw.Draw(tile).text((8, 8), m, fill=(255, 255, 0))
            sheet.paste(tile, ((k % 2) * 640, (k // 2) * 483))
    sheet.save(out, quality=85)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
