"""The paper's losses (equations 1–12) for one representation's three raw heads.

Assignment as YOLOv3: each ground truth goes to the anchor (of all nine) whose shape has the
best IoU with its (w, h), at the cell holding its centre; anchors of other cells whose decoded
box overlaps a ground truth by more than 0.5 are neither positive nor negative. An ignored
ground truth (class −1, data.IGNORED: too small to see) makes no positive; the anchors of the
cell holding its centre, and any whose box overlaps it by more than 0.5, are not negatives.

- L_xy  = λ_coord Σ_pos (σ(tx) − x*)² + (σ(ty) − y*)², x*, y* the centre's offset in its cell (eq. 1);
- L_wh  = λ_coord Σ_pos (√ŵ − √w)² + (√ĥ − √h)², w, h as fractions of the input size (eq. 2);
- L_obj = binary cross-entropy of the objectness over all non-ignored anchors (eq. 3);
- L_cls = categorical cross-entropy of the classes over positives (eq. 4);
- L_orn = Σ_pos (tanh(e₀) − θ/π)²: the angle −180°…180° normalised to −1…1 (eq. 10; the
  contract decodes θ = π·tanh(e₀));
- L_poly = λ_poly Σ_pos mean_k (e_k − ln(2 r_k / √(a_w a_h)))²: eq. 12's squared error, taken on
  the radius parameter the network outputs (the contract decodes r_k = exp(e_k)·√(a_w a_h)/2),
  i.e. on log radii, averaged over the R rays so R does not change the balance of the terms.

All terms are summed over anchors and divided by the batch size.
"""

import torch
import torch.nn.functional as F

from data import PEDESTRIAN as PEDESTRIAN_CLASS
from reps import rep_kind

LAMBDA_COORD = 5.0
LAMBDA_POLY = 5.0
IGNORE_IOU = 0.5
NEAR_IOU = 0.2


def wh_iou(wh, anchors):
    """IoU of boxes sharing a centre: [G, 2] × [K, 2] → [G, K]."""
    inter = torch.min(wh[:, None, 0], anchors[None, :, 0]) * torch.min(wh[:, None, 1], anchors[None, :, 1])
    return inter / (wh[:, None].prod(2) + anchors[None].prod(2) - inter)


def box_iou(a, b):
    """[P, 4] × [G, 4] (cx, cy, w, h) → [P, G]."""
    a1, a2 = a[:, None, :2] - a[:, None, 2:] / 2, a[:, None, :2] + a[:, None, 2:] / 2
    b1, b2 = b[None, :, :2] - b[None, :, 2:] / 2, b[None, :, :2] + b[None, :, 2:] / 2
    inter = (torch.min(a2, b2) - torch.max(a1, b1)).clamp(min=0).prod(2)
    return inter / (a[:, None, 2:].prod(2) + b[None, :, 2:].prod(2) - inter + 1e-9)


def ray_weights(rays, lower):
    """Per-ray weights of L_poly with mean 1: 1 + lower·max(0, sin(2πk/R)) before normalising,
    so the rays pointing down the image (k = R/4 points straight down), which draw the edge
    where an object meets the ground, count up to 1 + lower times as much as the others."""
    k = torch.arange(rays, dtype=torch.float32)
    w = 1.0 + lower * torch.sin(2 * torch.pi * k / rays).clamp(min=0)
    return w / w.mean()


def rep_loss(rep, heads, targets, anchors, strides, classes, size, lambda_poly=LAMBDA_POLY, lower_rays=0.0,
             lambda_vertex=0.0, near_ignore=False, pedestrian_weight=1.0, multi_anchor=0.0, obj_focal=0.0):
    """heads: [N, A·cpa, Hg, Wg] ×3; targets: per image [G, 5 + K] rows (cls, cx, cy, w, h, extra);
    anchors: [[[w, h]] ×3] ×3 in input pixels; size: (W, H); lambda_poly: L_poly's weight;
    lower_rays: extra weight of the downward rays (`ray_weights`; 0 = the paper's plain mean);
    lambda_vertex: weight of L_vertex, the polygon's vertices in input pixels (off by default);
    near_ignore: the anchors of the 3×3 cells around a ground truth's centre, at every scale,
    whose shape overlaps its (w, h) by IoU > NEAR_IOU are not negatives (only one of them is the
    positive; for a small object the centre cell and best anchor are a near toss-up). Written to
    test whether punishing the others made the network hedge on street pedestrians: it raised
    every objectness, false alarms too, and not the mAP (docs/training.md).
    pedestrian_weight: the weight of a pedestrian's positive anchor in L_obj and L_cls (1 = as
    every other term): written to test whether the small people the street graphs miss (found
    about one time in five, scoring 0.00-0.18) are missed for want of weight beside the many
    negatives around them.
    multi_anchor: besides its best anchor, every other anchor (of all nine) whose shape overlaps
    a ground truth's (w, h) by IoU > multi_anchor is a positive for it too, at the cell of its
    scale holding the centre, unless that anchor is another object's best (0 = off, YOLOv3's
    one positive). YOLOv4's "iou_thresh" assignment: a small pedestrian sits between the shapes
    of two anchors and scales, so with one positive the other, as good a fit, is taught to say
    "no object" for it. (YOLOv5's neighbour cells need a centre decoding of 2σ − 0.5, which
    the served contract, σ + cell, does not have.)
    obj_focal: γ of a focal L_obj (Lin et al. 2017, without α; YOLOv5's fl_gamma): each anchor's
    BCE times (1 − p_t)^γ, p_t the probability it gives its own target (0 = plain BCE). Written
    to test whether the street graphs miss small people (scoring 0.1-0.25) and fire on lamp posts
    because the many easy negatives dominate L_obj: focal weights shift it to the hard ones, the
    small people and the lamp posts both, where the pedestrian weight raised every pedestrian.
    Returns (total, parts)."""
    kind, rays = rep_kind(rep)
    width, height = size
    dev = heads[0].device
    n = heads[0].shape[0]
    na = len(anchors[0])
    all_anchors = torch.tensor([a for s in anchors for a in s], dtype=torch.float32, device=dev)
    parts = {k: torch.zeros((), device=dev) for k in ("xy", "wh", "obj", "cls", "extra")}
    if kind == "polygon" and lambda_vertex > 0:
        parts["vertex"] = torch.zeros((), device=dev)
    # Positives: (scale, image, anchor, gy, gx) → target row.
    pos = [dict() for _ in heads]
    for i, rows in enumerate(targets):
        if len(rows) == 0:
            continue
        rows_t = torch.as_tensor(rows, device=dev)
        fit = wh_iou(rows_t[:, 3:5].clamp(min=1e-3), all_anchors)
        best = fit.argmax(1)

        def cell(g, k):
            s, a = divmod(k, na)
            hg, wg = heads[s].shape[-2:]
            gx = min(max(int(rows[g][1] // strides[s]), 0), wg - 1)
            gy = min(max(int(rows[g][2] // strides[s]), 0), hg - 1)
            return s, (i, a, gy, gx)

        for g in range(len(rows)):
            if rows[g][0] >= 0:
                s, key = cell(g, int(best[g]))
                pos[s][key] = g
        if multi_anchor > 0:
            for g, k in (fit > multi_anchor).nonzero().tolist():
                if rows[g][0] >= 0 and k != int(best[g]):
                    s, key = cell(g, k)
                    pos[s].setdefault(key, g)
    for s, head in enumerate(heads):
        hg, wg = head.shape[-2:]
        p = head.view(n, na, -1, hg, wg).permute(0, 1, 3, 4, 2)  # [N, A, Hg, Wg, cpa]
        anc = torch.tensor(anchors[s], dtype=torch.float32, device=dev)
        gy, gx = torch.meshgrid(torch.arange(hg, device=dev), torch.arange(wg, device=dev), indexing="ij")
        stride = strides[s]
        with torch.no_grad():
            px = (torch.sigmoid(p[..., 0]) + gx) * stride
            py = (torch.sigmoid(p[..., 1]) + gy) * stride
            pw = anc[:, 0].view(1, na, 1, 1) * torch.exp(p[..., 2].clamp(max=6))
            ph = anc[:, 1].view(1, na, 1, 1) * torch.exp(p[..., 3].clamp(max=6))
            pred_boxes = torch.stack([px, py, pw, ph], -1)
            obj_weight = torch.ones(p.shape[:4], device=dev)
            for i, rows in enumerate(targets):
                if len(rows):
                    gt = torch.as_tensor(rows[:, 1:5], device=dev)
                    over = box_iou(pred_boxes[i].reshape(-1, 4), gt).max(1).values > IGNORE_IOU
                    obj_weight[i].view(-1)[over] = 0.0
                    for row in rows[rows[:, 0] < 0]:
                        obj_weight[i, :, min(max(int(row[2] // stride), 0), hg - 1), min(max(int(row[1] // stride), 0), wg - 1)] = 0.0
                    if near_ignore:
                        near = wh_iou(gt[:, 2:4].float().clamp(min=1e-3), anc) > NEAR_IOU  # [G, A]
                        for row, ok in zip(rows, near):
                            y, x = int(row[2] // stride), int(row[1] // stride)
                            obj_weight[i, ok, max(y - 1, 0):max(y + 2, 0), max(x - 1, 0):max(x + 2, 0)] = 0.0
        obj_target = torch.zeros(p.shape[:4], device=dev)
        if pos[s]:
            keys = list(pos[s].keys())
            idx = torch.tensor(keys, device=dev)
            ii, aa, yy, xx = idx.unbind(1)
            rows = torch.stack([torch.as_tensor(targets[i][g], device=dev) for (i, _, _, _), g in pos[s].items()])
            obj_target[ii, aa, yy, xx] = 1.0
            pos_weight = torch.where(rows[:, 0] == PEDESTRIAN_CLASS, pedestrian_weight, 1.0)
            obj_weight[ii, aa, yy, xx] = pos_weight
            q = p[ii, aa, yy, xx]  # [P, cpa]
            tx = rows[:, 1] / stride - xx.float()
            ty = rows[:, 2] / stride - yy.float()
            parts["xy"] = parts["xy"] + LAMBDA_COORD * ((torch.sigmoid(q[:, 0]) - tx) ** 2 + (torch.sigmoid(q[:, 1]) - ty) ** 2).sum()
            aw, ah = anc[aa, 0], anc[aa, 1]
            w_hat = aw * torch.exp(q[:, 2].clamp(max=6)) / width
            h_hat = ah * torch.exp(q[:, 3].clamp(max=6)) / height
            w_t, h_t = rows[:, 3].clamp(min=0) / width, rows[:, 4].clamp(min=0) / height
            parts["wh"] = parts["wh"] + LAMBDA_COORD * ((w_hat.sqrt() - w_t.sqrt()) ** 2 + (h_hat.sqrt() - h_t.sqrt()) ** 2).sum()
            parts["cls"] = parts["cls"] + (F.cross_entropy(q[:, 5:5 + classes], rows[:, 0].long(), reduction="none") * pos_weight).sum()
            if kind in ("oriented_box", "ellipse"):
                parts["extra"] = parts["extra"] + ((torch.tanh(q[:, 5 + classes]) - rows[:, 5]) ** 2).sum()
            elif kind == "polygon":
                scale = (aw * ah).sqrt()[:, None] / 2
                target_e = torch.log(rows[:, 5:5 + rays].clamp(min=0.25) / scale)
                wr = ray_weights(rays, lower_rays).to(dev)
                parts["extra"] = parts["extra"] + lambda_poly * (((q[:, 5 + classes:5 + classes + rays] - target_e) ** 2) * wr).mean(1).sum()
                if lambda_vertex > 0:
                    # L_vertex: where the decoded vertices land, in input pixels (smooth L1, 1 px
                    # knee), centre and radius together: the log-radius loss weighs a 10 % error
                    # alike on a 10 px pedestrian and a 100 px car, while the ground contact
                    # moves with the pixel error of the near, large objects.
                    k = torch.arange(rays, dtype=torch.float32, device=dev)
                    dx, dy = torch.cos(2 * torch.pi * k / rays), torch.sin(2 * torch.pi * k / rays)
                    cx = (torch.sigmoid(q[:, 0]) + xx.float()) * stride
                    cy = (torch.sigmoid(q[:, 1]) + yy.float()) * stride
                    r = torch.exp(q[:, 5 + classes:5 + classes + rays].clamp(max=6)) * scale
                    rt = rows[:, 5:5 + rays].clamp(min=0)
                    ex = cx[:, None] + r * dx - (rows[:, 1:2] + rt * dx)
                    ey = cy[:, None] + r * dy - (rows[:, 2:3] + rt * dy)
                    d = torch.sqrt(ex ** 2 + ey ** 2 + 1e-9)
                    parts["vertex"] = parts["vertex"] + lambda_vertex * (F.smooth_l1_loss(d, torch.zeros_like(d), reduction="none", beta=1.0) * wr).mean(1).sum()
        obj_bce = F.binary_cross_entropy_with_logits(p[..., 4], obj_target, reduction="none")
        if obj_focal > 0:
            p_t = torch.exp(-obj_bce)  # the probability given to the target, for a 0/1 target
            obj_bce = obj_bce * (1.0 - p_t) ** obj_focal
        parts["obj"] = parts["obj"] + (obj_bce * obj_weight).sum()
    parts = {k: v / n for k, v in parts.items()}
    return sum(parts.values()), parts

