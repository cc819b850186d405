"""Checks fisheyedet's COCO RLE masks against pycocotools and shapely.

Input: a JSON list written by tests/mask_crosscheck.rs, each item an outline (the polygon
Rust rasterised), the RLE it produced ({"size": [h, w], "counts": "..."}) and its area.
For each mask:

- pycocotools decodes the string (so the format is pycocotools-compatible);
- the decoded pixels are exactly those whose centre (x + 0.5, y + 0.5) shapely finds inside
  the outline, ignoring centres within 1e-7 px of the boundary (ties are decided by the
  documented half-open rule, which shapely does not share);
- pycocotools' area equals Rust's, and pycocotools re-encodes the decoded mask to the same
  counts string, byte for byte.

Run by `cargo test`; by hand: .venv/bin/python tests/crosscheck/masks.py masks.json
"""

import json
import sys

import numpy as np
import shapely
from pycocotools import mask as mask_utils
from shapely.geometry import Polygon

EDGE = 1e-7


def main(path):
    items = json.load(open(path))
    errors = []
    pixels = 0
    for i, item in enumerate(items):
        h, w = item["rle"]["size"]
        rle = {"size": [h, w], "counts": item["rle"]["counts"].encode()}
        m = mask_utils.decode(rle)
        if m.shape != (h, w):
            errors.append(f"mask {i}: decoded shape {m.shape}, want {(h, w)}")
            continue
        ys, xs = np.mgrid[0:h, 0:w]
        cx, cy = xs.ravel() + 0.5, ys.ravel() + 0.5
        if len(item["outline"]) >= 3:
            poly = Polygon(item["outline"])
            inside = shapely.contains_xy(poly, cx, cy)
            near = shapely.distance(poly.boundary, shapely.points(cx, cy)) < EDGE
        else:
            inside = np.zeros(h * w, bool)
            near = np.zeros(h * w, bool)
        got = m.ravel().astype(bool)
        bad = (got != inside) & ~near
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            errors.append(f"mask {i}: {int(bad.sum())} pixels differ from shapely, first at x={k % w} y={k // w}")
        area = int(mask_utils.area(rle))
        if area != item["area"] or area != int(got.sum()):
            errors.append(f"mask {i}: pycocotools area {area}, Rust {item['area']}, decoded {int(got.sum())}")
        again = mask_utils.encode(np.asfortranarray(m))["counts"].decode()
        if again != item["rle"]["counts"]:
            errors.append(f"mask {i}: pycocotools re-encodes to {again[:40]!r}, Rust wrote {item['rle']['counts'][:40]!r}")
        pixels += h * w
    if errors:
        print("\n".join(errors[:20]))
        print(f"masks: {len(errors)} disagreements in {len(items)} masks")
        sys.exit(1)
    print(f"masks: {len(items)} masks agree ({pixels} pixels compared)")


if __name__ == "__main__":
    main(sys.argv[1])
