#!/usr/bin/env python3
"""The paper's parking case as a picture: the four bundled graphs' bird's-eye maps of one
synthetic parking scene side by side, the free slot outlined in white.

    ./scripts/run.sh synth --out out/synth-parking --scenes 36 --seed 4343 --scenario parking
    .venv/bin/python scripts/parking-figure.py out/synth-parking 1 docs/parking-bev.png
    .venv/bin/python scripts/parking-figure.py DATA SCENE OUT.png --models a.onnx,b.onnx

Runs `fisheyedet detect-frames --world --bev` (target/release) once per graph (the four
bundled ones unless --models names others; each is labelled with its file name) on the scene's
four images, keeps the map of each picture (the middle 484 x 484), draws the slot from
annotations.json, and labels each map with its representation and the share of the slot
it marks occupied. Needs Pillow and pycocotools (the test virtualenv has both).
"""
import argparse
import json
import subprocess
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw
from pycocotools import mask as cocomask

TILE_W, MAP = 320, 484
GRAPHS = ["box", "oriented_box", "ellipse", "polygon24"]


def main(data: Path, scene: int, out: Path, graphs: list) -> None:
    root = Path(__file__).resolve().parent.parent
    binary = root / "target" / "release" / "fisheyedet"
    ann = json.loads((data / "annotations.json").read_text())
    slot = next(s for s in ann["info"]["slots"] if s["scene"] == scene)
    images = [data / "images" / f"{scene:05d}_{c}.jpg" for c in ["FV", "MVL", "MVR", "RV"]]
    panels = []
    with tempfile.TemporaryDirectory() as tmp:
        for model in graphs:
            g = model.stem
            png = Path(tmp) / f"{g}.png"
            doc = json.loads(subprocess.run(
                [str(binary), "detect-frames", "--model", str(model),
                 "--world", "--bev", str(png), *map(str, images)],
                check=True, capture_output=True, text=True).stdout)
            occ = doc["world"]["occupancy"]
            occupied = cocomask.decode({"size": occ["occupied"]["size"],
                                        "counts": occ["occupied"]["counts"].encode()})
            ox, oy, cell = occ["origin"][0], occ["origin"][1], occ["cell_m"]
            n = occ["width"]
            # Cells of the slot: rows along -x, columns along -y from the origin.
            xs = [p[0] for p in slot["corners"]]
            ys = [p[1] for p in slot["corners"]]
            r0, r1 = int((ox - max(xs)) / cell), int((ox - min(xs)) / cell)
            c0, c1 = int((oy - max(ys)) / cell), int((oy - min(ys)) / cell)
            region = occupied[max(r0, 0):min(r1, n), max(c0, 0):min(c1, n)]
            share = float(region.mean()) if region.size else float("nan")
            img = Image.open(png).crop((TILE_W, 0, TILE_W + MAP, MAP))
            d = ImageDraw.Draw(img)
            scale = MAP / n
            to_px = lambda p: ((oy - p[1]) / cell * scale, (ox - p[0]) / cell * scale)
            pts = [to_px(p) for p in slot["corners"]]
            d.line(pts + [pts[0]], fill=(255, 255, 255), width=2)
            d.rectangle((0, 0, MAP, 18), fill=(0, 0, 0))
            d.text((4, 3), f"{g}: {share:.0%} of the free slot marked occupied", fill=(255, 255, 255))
            panels.append(img)
            print(f"{g}: slot occupied share {share:.3f}")
    fig = Image.new("RGB", (MAP * len(panels) + 6 * (len(panels) - 1), MAP), (255, 255, 255))
    for i, p in enumerate(panels):
        fig.paste(p, (i * (MAP + 6), 0))
    fig.save(out)
    print(f"wrote {out}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("scene", type=int)
    ap.add_argument("out", type=Path)
    ap.add_argument("--models", help="comma-separated graphs (default: the four bundled ones)")
    a = ap.parse_args()
    root = Path(__file__).resolve().parent.parent
    graphs = ([Path(m) for m in a.models.split(",")] if a.models
              else [root / "models" / f"{g}.onnx" for g in GRAPHS])
    main(a.data, a.scene, a.out, graphs)
