#!/usr/bin/env python3
"""The Python reference decoder of the ONNX contract (models/README.md), written from the
contract alone with numpy and shapely: the golden test (tests/decode_golden.rs) feeds the same
raw heads to the Rust postprocessing and requires the same detections.

    decode_reference.py MODEL.onnx IMAGE OUT.json SCORE_THRESHOLD

Runs Python onnxruntime on the image (stretched with Pillow BILINEAR, normalised), then decodes
every anchor, keeps scores >= the threshold, and runs class-aware greedy NMS at IoU 0.7 with
shapely's polygon IoU (ellipses as 512-gons). Writes the raw heads and the detections (original
image pixels) to OUT.json.
"""

import json
import math
import sys

import numpy as np
import onnx
import onnxruntime as ort
from PIL import Image
from shapely.geometry import Polygon

NMS_IOU = 0.7


def outline(rep, cx, cy, w, h, extra):
    if rep == "box":
        return [(cx - w / 2, cy - h / 2), (cx + w / 2, cy - h / 2), (cx + w / 2, cy + h / 2), (cx - w / 2, cy + h / 2)]
    if rep in ("oriented_box", "ellipse"):
        t = math.pi * math.tanh(extra[0])
        u, v = (math.cos(t), math.sin(t)), (-math.sin(t), math.cos(t))
        if rep == "oriented_box":
            return [(cx + su * w / 2 * u[0] + sv * h / 2 * v[0], cy + su * w / 2 * u[1] + sv * h / 2 * v[1])
                    for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        pts = []
        for k in range(512):
            p = 2 * math.pi * k / 512
            a, b = math.cos(p) * w / 2, math.sin(p) * h / 2
            pts.append((cx + a * u[0] + b * v[0], cy + a * u[1] + b * v[1]))
        return pts
    raise ValueError(rep)


def main():
    model_path, image_path, out_path, threshold = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
    meta = json.loads({p.key: p.value for p in onnx.load(model_path).metadata_props}["fisheyedet"])
    inp = meta["input"]
    img = Image.open(image_path).convert("RGB")
    W, H = img.size
    x = np.asarray(img.resize((inp["width"], inp["height"]), Image.BILINEAR), np.float32) / 255.0
    x = ((x - np.array(inp["mean"], np.float32)) / np.array(inp["std"], np.float32)).transpose(2, 0, 1)[None]
    sess = ort.InferenceSession(model_path, providers=["CPUExecutionProvider"])
    heads = sess.run(meta["outputs"], {inp["name"]: np.ascontiguousarray(x, np.float32)})
    rep, classes = meta["representation"], len(meta["classes"])
    rays = meta.get("rays") or 0
    k_extra = {"box": 0, "oriented_box": 1, "ellipse": 1, "polygon": rays}[rep]
    cpa = 5 + classes + k_extra
    sx, sy = W / inp["width"], H / inp["height"]
    cands = []
    for head, stride, anchors in zip(heads, meta["strides"], meta["anchors"]):
        t = head[0].reshape(len(anchors), cpa, head.shape[2], head.shape[3])
        for a, (aw, ah) in enumerate(anchors):
            obj = 1 / (1 + np.exp(-t[a, 4].astype(np.float64)))
            logits = t[a, 5:5 + classes].astype(np.float64)
            e = np.exp(logits - logits.max(0))
            prob = e / e.sum(0)
            score = obj * prob.max(0)
            for gy, gx in zip(*np.nonzero(score >= threshold)):
                v = t[a, :, gy, gx].astype(np.float64)
                cx = (1 / (1 + math.exp(-v[0])) + gx) * stride
                cy = (1 / (1 + math.exp(-v[1])) + gy) * stride
                w, h = aw * math.exp(v[2]), ah * math.exp(v[3])
                extra = v[5 + classes:]
                if rep == "polygon":
                    r = np.exp(extra) * math.sqrt(aw * ah) / 2
                    ang = 2 * math.pi * np.arange(rays) / rays
                    pts = list(zip(cx + r * np.cos(ang), cy + r * np.sin(ang)))
                else:
                    pts = outline(rep, cx, cy, w, h, extra)
                cands.append({"score": float(score[gy, gx]), "class_id": int(prob[:, gy, gx].argmax()),
                              "outline": pts, "params": [cx, cy, w, h, *[float(q) for q in extra]]})
    cands.sort(key=lambda c: -c["score"])
    kept = []
    for c in cands[:30000]:
        pc = Polygon(c["outline"]).buffer(0)
        ok = True
        for k in kept:
            if k["class_id"] != c["class_id"]:
                continue
            pk = Polygon(k["outline"]).buffer(0)
            inter = pc.intersection(pk).area
            union = pc.area + pk.area - inter
            if union > 0 and inter / union > NMS_IOU:
                ok = False
                break
        if ok:
            kept.append(c)
        if len(kept) >= 300:
            break
    dets = []
    for c in kept:
        d = {"class_id": c["class_id"], "score": c["score"],
             "outline": [[px * sx, py * sy] for px, py in c["outline"]]}
        if rep == "ellipse":
            cx, cy, w, h, e0 = c["params"]
            d["ellipse"] = {"cx": cx * sx, "cy": cy * sy}
        dets.append(d)
    json.dump({"width": W, "height": H, "representation": rep,
               "heads": [{"shape": list(h.shape), "data": h.ravel().tolist()} for h in heads],
               "detections": dets}, open(out_path, "w"))
    print(f"{len(cands)} candidates, {len(dets)} detections")


if __name__ == "__main__":
    main()
