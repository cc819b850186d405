"""Checks fisheyedet's areas and IoU against shapely.

Input: a JSON list of cases written by tests/geometry_crosscheck.rs. Each case gives the
parameters of two shapes of one representation, the transform (sx, sy, ox, oy) applied to
both, and what Rust computed (the outlines it clipped, their areas, the IoU). This script
builds every shape again from its parameters with shapely's own constructors and affinity
transforms, then checks:

- boxes, oriented boxes, polar polygons: area and IoU within 1e-6 relative (1e-9 absolute
  near 0) of shapely's;
- ellipses: Rust's outline lies on the true ellipse, its area is within the documented bound
  (0 < 1 - area / (pi a b) <= 4.02e-4), its IoU matches shapely's IoU of the same outlines to
  1e-6 and shapely's IoU of 4096-gon ellipses to the documented 8.1e-4.

Exits non-zero with the first failures listed. Run by `cargo test`; by hand:
    .venv/bin/python tests/crosscheck/geometry.py cases.json
"""

import json
import math
import sys

import shapely
from shapely import affinity
from shapely.geometry import Polygon, box

REL = 1e-6
ABS = 1e-9
ELLIPSE_AREA_LOSS = 4.02e-4
ELLIPSE_IOU = 8.1e-4


def close(got, want, rel=REL, abs_=ABS):
    return abs(got - want) <= max(abs_, rel * abs(want))


def build(kind, p, t):
    sx, sy, ox, oy = t
    if kind == "box":
        g = box(p["cx"] - p["w"] / 2, p["cy"] - p["h"] / 2, p["cx"] + p["w"] / 2, p["cy"] + p["h"] / 2)
    elif kind == "oriented_box":
        g = box(p["cx"] - p["w"] / 2, p["cy"] - p["h"] / 2, p["cx"] + p["w"] / 2, p["cy"] + p["h"] / 2)
        # angle turns +x toward +y (y down): shapely's counter-clockwise rotation in y-up maths
        g = affinity.rotate(g, p["angle"], origin=(p["cx"], p["cy"]), use_radians=True)
    elif kind == "ellipse":
        g = shapely.Point(p["cx"], p["cy"]).buffer(1.0, quad_segs=1024)  # 4096-gon
        g = affinity.scale(g, p["a"], p["b"], origin=(p["cx"], p["cy"]))
        g = affinity.rotate(g, p["angle"], origin=(p["cx"], p["cy"]), use_radians=True)
    elif kind == "polygon":
        r = p["radii"]
        n = len(r)
        g = Polygon(
            [(p["cx"] + r[k] * math.cos(2 * math.pi * k / n), p["cy"] + r[k] * math.sin(2 * math.pi * k / n)) for k in range(n)]
        )
    else:
        raise ValueError(kind)
    return affinity.affine_transform(g, [sx, 0, 0, sy, ox, oy])


def iou(a, b):
    inter = a.intersection(b).area
    if inter <= 0:
        return 0.0
    return inter / (a.area + b.area - inter)


def ellipse_checks(case, side, errors):
    p = case[side]
    sx, sy, ox, oy = case["transform"]
    out = case["outline_" + side]
    # Map the outline back to the untransformed frame and into the ellipse's own axes.
    c, s = math.cos(p["angle"]), math.sin(p["angle"])
    worst = 0.0
    for x, y in out:
        u, v = (x - ox) / sx - p["cx"], (y - oy) / sy - p["cy"]
        ex, ey = c * u + s * v, -s * u + c * v
        worst = max(worst, abs((ex / p["a"]) ** 2 + (ey / p["b"]) ** 2 - 1))
    if worst > 1e-9:
        errors.append(f"ellipse {side}: outline vertex off the ellipse by {worst:.2e}")
    true_area = math.pi * p["a"] * p["b"] * sx * sy
    loss = 1 - case["area_" + side] / true_area
    if not (0 < loss <= ELLIPSE_AREA_LOSS + 1e-12):
        errors.append(f"ellipse {side}: area loss {loss:.3e} outside (0, {ELLIPSE_AREA_LOSS}]")


def main(path):
    cases = json.load(open(path))
    errors = []
    worst = {"area": 0.0, "iou": 0.0, "ellipse_iou_vs_true": 0.0}
    for i, case in enumerate(cases):
        kind, t = case["kind"], case["transform"]
        errs = []
        if kind == "ellipse":
            for side in "ab":
                ellipse_checks(case, side, errs)
            oa, ob = Polygon(case["outline_a"]), Polygon(case["outline_b"])
            for side, g in (("a", oa), ("b", ob)):
                if not close(case["area_" + side], g.area):
                    errs.append(f"area_{side} {case['area_' + side]} vs shapely {g.area} of the same outline")
            want = iou(oa, ob)
            if not close(case["iou"], want):
                errs.append(f"iou {case['iou']} vs shapely {want} of the same outlines")
            true_iou = iou(build(kind, case["a"], t), build(kind, case["b"], t))
            d = abs(case["iou"] - true_iou)
            worst["ellipse_iou_vs_true"] = max(worst["ellipse_iou_vs_true"], d)
            if d > ELLIPSE_IOU:
                errs.append(f"iou {case['iou']} vs true-ellipse iou {true_iou}: off by {d:.2e} > {ELLIPSE_IOU}")
        else:
            ga, gb = build(kind, case["a"], t), build(kind, case["b"], t)
            for side, g in (("a", ga), ("b", gb)):
                got = case["area_" + side]
                worst["area"] = max(worst["area"], abs(got - g.area) / g.area)
                if not close(got, g.area):
                    errs.append(f"area_{side} {got} vs shapely {g.area}")
            want = iou(ga, gb)
            worst["iou"] = max(worst["iou"], abs(case["iou"] - want) / max(want, 1e-300) if want > 0 else abs(case["iou"]))
            if not close(case["iou"], want):
                errs.append(f"iou {case['iou']} vs shapely {want}")
        errors += [f"case {i} ({kind}): {e}" for e in errs]
    if errors:
        print("\n".join(errors[:20]))
        print(f"geometry: {len(errors)} disagreements in {len(cases)} cases")
        sys.exit(1)
    print(
        f"geometry: {len(cases)} cases agree (max rel err: area {worst['area']:.1e}, iou {worst['iou']:.1e}; "
        f"ellipse iou vs true ellipses {worst['ellipse_iou_vs_true']:.1e})"
    )


if __name__ == "__main__":
    main(sys.argv[1])
