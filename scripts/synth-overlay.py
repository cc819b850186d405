#!/usr/bin/env python3
"""One synthetic scene's four cameras with their instance masks tinted, as a 2×2 picture.

    .venv/bin/python scripts/synth-overlay.py DATA_DIR SCENE OUT.jpg
"""

import sys

import numpy as np
from PIL import Image


def main(root, scene, out):
    tiles = []
    palette = np.random.RandomState(3).randint(0, 255, (65536, 3))
    for cam in ["FV", "MVL", "MVR", "RV"]:
        stem = f"{int(scene):05d}_{cam}"
        img = np.asarray(Image.open(f"{root}/images/{stem}.jpg").convert("RGB")).astype(float)
        ids = np.asarray(Image.open(f"{root}/masks/{stem}.png"))
        sel = ids > 0
        img[sel] = 0.45 * img[sel] + 0.55 * palette[ids[sel]]
        tile = Image.fromarray(img.astype(np.uint8)).resize((640, 483))
        tiles.append(tile)
    sheet = Image.new("RGB", (1280, 966))
    for k, t in enumerate(tiles):
        sheet.paste(t, ((k % 2) * 640, (k // 2) * 483))
    sheet.save(out, quality=85)


if __name__ == "__main__":
    main(*sys.argv[1:4])
