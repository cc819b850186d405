#!/usr/bin/env python3
"""Cross-checks `fisheyedet eval detections` against pycocotools' COCOeval and an independent
VOC all-point implementation (the classic voc_eval.py logic), on the same inputs.

    coco_eval.py perturb DATA OUT.json SEED   # predictions made from the ground truth: shifted,
                                              # rescored, some dropped, duplicates and false positives
    coco_eval.py compare DATA PRED.json REPORT.json
        REPORT.json is `fisheyedet eval detections --data DATA --predictions PRED.json --json`.
        Checks bbox and segm AP@0.5 per category and their mean, COCO 101-point (COCOeval) and
        VOC all-point, to 1e-3; and, counted here with numpy, the objects found per category
        (a detection of the class with score >= 0.25 and box IoU >= 0.3) and the false alarms
        (score >= 0.5, box IoU < 0.3 with every object of the class), exactly. Exit 1 on any
        difference.
"""

import json
import sys

import numpy as np
from pycocotools import mask as mu
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

TOL = 1e-3


def perturb(data, out, seed):
    rng = np.random.default_rng(seed)
    gt = json.load(open(f"{data}/annotations.json"))
    size = {i["id"]: (i["height"], i["width"]) for i in gt["images"]}
    res = []
    for a in gt["annotations"]:
        h, w = size[a["image_id"]]
        m = mu.decode(a["segmentation"])
        copies = 0 if rng.random() < 0.15 else (2 if rng.random() < 0.1 else 1)
        for _ in range(copies):
            dx, dy = (int(v) for v in rng.integers(-6, 7, 2))
            mm = np.roll(np.roll(m, dy, 0), dx, 1)
            x, y, bw, bh = a["bbox"]
            s = float(rng.uniform(0.9, 1.1))
            bbox = [x + dx + rng.normal(0, 2), y + dy + rng.normal(0, 2), bw * s, bh * s]
            seg = mu.encode(np.asfortranarray(mm.astype(np.uint8)))
            seg["counts"] = seg["counts"].decode()
            res.append({"image_id": a["image_id"], "category_id": a["category_id"],
                        "score": round(float(rng.uniform(0.05, 1.0)), 4), "bbox": bbox, "segmentation": seg})
    for img in gt["images"]:
        h, w = img["height"], img["width"]
        for _ in range(int(rng.integers(0, 4))):
            bw, bh = float(rng.uniform(10, 200)), float(rng.uniform(10, 200))
            x, y = float(rng.uniform(0, w - bw)), float(rng.uniform(0, h - bh))
            mm = np.zeros((h, w), np.uint8)
            mm[int(y):int(y + bh), int(x):int(x + bw)] = 1
            seg = mu.encode(np.asfortranarray(mm))
            seg["counts"] = seg["counts"].decode()
            res.append({"image_id": img["id"], "category_id": int(rng.choice([c["id"] for c in gt["categories"]])),
                        "score": round(float(rng.uniform(0.0, 0.6)), 4), "bbox": [x, y, bw, bh], "segmentation": seg})
    json.dump(res, open(out, "w"))
    print(f"{out}: {len(res)} predictions")


def coco_ap50(gt, dt, iou_type, names):
    e = COCOeval(gt, dt, iou_type)
    e.params.iouThrs = np.array([0.5])
    e.evaluate()
    e.accumulate()
    p = e.eval["precision"][0, :, :, 0, -1]  # [recall, category], area all, maxDets 100
    per = {}
    for k, cid in enumerate(e.params.catIds):
        v = p[:, k]
        if (v > -1).any():
            per[names[cid]] = float(v[v > -1].mean())
    return per


def voc_ap50(gt, dt, iou_type, names):
    """VOC 2010+ all-point AP: detections of all images by score, each matched to its best-IoU
    ground truth when IoU > 0.5 and not yet taken."""
    per = {}
    for cid in gt.getCatIds():
        gts = {i: gt.loadAnns(gt.getAnnIds(imgIds=[i], catIds=[cid])) for i in gt.getImgIds()}
        npos = sum(len(v) for v in gts.values())
        if npos == 0:
            continue
        dets = dt.loadAnns(dt.getAnnIds(catIds=[cid]))
        dets = sorted(dets, key=lambda d: -d["score"])
        taken = {i: np.zeros(len(v), bool) for i, v in gts.items()}
        tp, fp = np.zeros(len(dets)), np.zeros(len(dets))
        for k, d in enumerate(dets):
            g = gts.get(d["image_id"], [])
            if not g:
                fp[k] = 1
                continue
            if iou_type == "bbox":
                ious = mu.iou([d["bbox"]], [a["bbox"] for a in g], [0] * len(g))[0]
            else:
                ious = mu.iou([d["segmentation"]], [a["segmentation"] for a in g], [0] * len(g))[0]
            j = int(np.argmax(ious))
            if ious[j] > 0.5 and not taken[d["image_id"]][j]:
                tp[k] = 1
                taken[d["image_id"]][j] = True
            else:
                fp[k] = 1
        tp, fp = np.cumsum(tp), np.cumsum(fp)
        rec = tp / npos
        prec = tp / np.maximum(tp + fp, np.finfo(np.float64).eps)
        mrec = np.concatenate(([0.0], rec, [1.0]))
        mpre = np.concatenate(([0.0], prec, [0.0]))
        for i in range(len(mpre) - 1, 0, -1):
            mpre[i - 1] = max(mpre[i - 1], mpre[i])
        i = np.where(mrec[1:] != mrec[:-1])[0]
        per[names[cid]] = float(np.sum((mrec[i + 1] - mrec[i]) * mpre[i + 1]))
    return per


def compare(data, preds, report):
    gt = COCO(f"{data}/annotations.json")
    dt = gt.loadRes(preds)
    names = {c["id"]: c["name"] for c in gt.dataset["categories"]}
    rep = json.load(open(report))["ap"]
    bad = 0
    for metric, iou_type in (("bbox", "bbox"), ("rep_vs_instance", "segm")):
        for interp, fn in (("coco_101_point", coco_ap50), ("voc_all_point", voc_ap50)):
            ref = fn(gt, dt, iou_type, names)
            ours = rep[metric][interp]
            ref_mean = float(np.mean(list(ref.values())))
            for k in sorted(set(ref) | set(ours["per_category"])):
                a, b = ours["per_category"].get(k, float("nan")), ref.get(k, float("nan"))
                ok = abs(a - b) <= TOL
                bad += not ok
                print(f"{iou_type:4} {interp:14} {k:10} fisheyedet {a:.6f} reference {b:.6f} {'ok' if ok else 'DIFFERENT'}")
            ok = abs(ours["mean"] - ref_mean) <= TOL
            bad += not ok
            print(f"{iou_type:4} {interp:14} {'mean':10} fisheyedet {ours['mean']:.6f} reference {ref_mean:.6f} {'ok' if ok else 'DIFFERENT'}")
    bad += found_and_false_alarms(gt.dataset, json.load(open(preds)), json.load(open(report)), names)
    sys.exit(1 if bad else 0)


def box_iou(a, b):
    """COCO boxes [x, y, w, h]."""
    ix = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = a[2] * a[3] + b[2] * b[3] - inter
    return inter / union if union > 0 else 0.0


def found_and_false_alarms(gt, dets, report, names):
    """The report's `found` and `false_alarms`, counted again from the files; returns the number
    of differences."""
    bad = 0
    objects = [a for a in gt["annotations"] if not a.get("iscrowd", 0)]
    for cid, name in sorted(names.items()):
        mine = [a for a in objects if a["category_id"] == cid]
        if not mine:
            continue
        def found(a):
            return any(d["category_id"] == cid and d["image_id"] == a["image_id"] and d["score"] >= 0.25
                       and box_iou(d["bbox"], a["bbox"]) >= 0.3 for d in dets)

        hits = sum(found(a) for a in mine)
        ours = report["found"]["per_category"][name]
        ok = ours["objects"] == len(mine) and ours["found"] == hits
        bad += not ok
        print(f"found {name:10} fisheyedet {ours['found']}/{ours['objects']} reference {hits}/{len(mine)} {'ok' if ok else 'DIFFERENT'}")
        # The same split by box height at 32, 96 and 256 pixels.
        edges = [0, 32, 96, 256, float("inf")]
        want = []
        for lo, hi in zip(edges, edges[1:]):
            rows = [a for a in mine if lo <= a["bbox"][3] < hi]
            want.append((len(rows), sum(found(a) for a in rows)))
        got = [(r["objects"], r["found"]) for r in ours["by_height"]]
        ok = got == want and sum(n for n, _ in want) == len(mine) and sum(1 for n, _ in want if n) > 1
        bad += not ok
        print(f"found {name:10} by height fisheyedet {got} reference {want} {'ok' if ok else 'DIFFERENT'}")
    alarms = sum(d["score"] >= 0.5 and all(box_iou(d["bbox"], a["bbox"]) < 0.3 for a in gt["annotations"]
                                           if a["image_id"] == d["image_id"] and a["category_id"] == d["category_id"])
                 for d in dets)
    ours = report["false_alarms"]["count"]
    bad += ours != alarms
    print(f"false alarms fisheyedet {ours} reference {alarms} {'ok' if ours == alarms else 'DIFFERENT'}")
    return bad


if __name__ == "__main__":
    if sys.argv[1] == "perturb":
        perturb(sys.argv[2], sys.argv[3], int(sys.argv[4]))
    else:
        compare(sys.argv[2], sys.argv[3], sys.argv[4])
