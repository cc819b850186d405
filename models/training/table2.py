#!/usr/bin/env python3
"""Prints the README's Table II from `fisheyedet eval detections --json` reports.

    table2.py box.json oriented_box.json ellipse.json polygon24.json
"""
import json
import sys

PAPER = {  # mAP@0.5 on the paper's data: rep vs rep, rep vs instance (vehicle, pedestrian, mean)
    "box": ((0.6627, 0.3157, 0.4892), (0.5132, 0.3150, 0.4141)),
    "oriented_box": ((0.6548, 0.3010, 0.4779), (0.5234, 0.3185, 0.4210)),
    "ellipse": ((0.6601, 0.2900, 0.4751), (0.5290, 0.2889, 0.4090)),
    "polygon24": ((0.6624, 0.3140, 0.4882), (0.6761, 0.3155, 0.4958)),
}
NAMES = {"box": "box", "oriented_box": "oriented box", "ellipse": "ellipse", "polygon24": "polygon (24 rays)"}


def cells(row):
    p = row["per_category"]
    return [p.get("vehicle", float("nan")), p.get("pedestrian", float("nan")), row["mean"]]


def main():
    reports = [json.load(open(f)) for f in sys.argv[1:]]
    for interp, label in (("voc_all_point", "VOC all-point"), ("coco_101_point", "COCO 101-point")):
        print(f"\n{label} AP at IoU 0.5 (vehicle / pedestrian / mAP):\n")
        print("| representation | rep vs rep | rep vs instance | axis box vs instance box |")
        print("|---|---|---|---|")
        for r in reports:
            f = lambda m: " / ".join(f"{v:.3f}" for v in cells(r["ap"][m][interp]))
            print(f"| {NAMES.get(r['representation'], r['representation'])} | {f('rep_vs_rep')} | {f('rep_vs_instance')} | {f('bbox')} |")
    print("\nFound at the default score threshold (box IoU >= 0.3) and confident false alarms per frame:\n")
    print("| representation | found (vehicle / pedestrian) | false alarms per frame |")
    print("|---|---|---|")
    for r in reports:
        f = r["found"]["per_category"]
        found = " / ".join(f"{f[c]['recall']:.3f}" if c in f else "-" for c in ("vehicle", "pedestrian"))
        print(f"| {NAMES.get(r['representation'], r['representation'])} | {found} | {r['false_alarms']['per_frame']:.3f} |")
    print("\nThe paper's Table II (its data; interpolation not stated):\n")
    print("| representation | rep vs rep | rep vs instance |")
    print("|---|---|---|")
    for k, (rr, ri) in PAPER.items():
        print(f"| {NAMES[k]} | {' / '.join(f'{v:.3f}' for v in rr)} | {' / '.join(f'{v:.3f}' for v in ri)} |")


if __name__ == "__main__":
    main()
