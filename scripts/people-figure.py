#!/usr/bin/env python3
"""The tallest people of two synthetic sets side by side, a row each (e.g. the same seed drawn
with `synth --people simple` and `--people detailed`): each crop is the person's box with a
margin, scaled to one height.

    .venv/bin/python scripts/people-figure.py OUT.jpg DATA_DIR [DATA_DIR ...] [--count N]
"""

import argparse
import json
import os

from PIL import Image

ROW = 220


def row(root, count):
    with open(os.path.join(root, "annotations.json")) as f:
        coco = json.load(f)
    images = {i["id"]: i for i in coco["images"]}
    people = [a for a in coco["annotations"] if a["category_id"] == 2 and not a.get("iscrowd")]
    # The tallest ones that are not cut by the frame's edge, one per scene and camera.
    seen, crops = set(), []
    for a in sorted(people, key=lambda a: -a["bbox"][3]):
        img = images[a["image_id"]]
        x, y, w, h = a["bbox"]
        if a["image_id"] in seen or x < 2 or y < 2 or x + w > img["width"] - 2 or y + h > img["height"] - 2:
            continue
        seen.add(a["image_id"])
        m = 0.12 * h
        frame = Image.open(os.path.join(root, img["file_name"])).convert("RGB")
        crop = frame.crop((int(x - m), int(y - m), int(x + w + m), int(y + h + m)))
        crops.append(crop.resize((max(1, round(crop.width * ROW / crop.height)), ROW), Image.BICUBIC))
        if len(crops) == count:
            break
    return crops


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("data", nargs="+")
    ap.add_argument("--count", type=int, default=9)
    a = ap.parse_args()
    rows = [row(d, a.count) for d in a.data]
    width = max(sum(c.width + 4 for c in r) for r in rows)
    sheet = Image.new("RGB", (width, (ROW + 4) * len(rows)), (255, 255, 255))
    for k, r in enumerate(rows):
        x = 0
        for c in r:
            sheet.paste(c, (x, k * (ROW + 4)))
            x += c.width + 4
    sheet.save(a.out, quality=88)


if __name__ == "__main__":
    main()
