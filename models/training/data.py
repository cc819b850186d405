"""The training data: a dataset folder as `fisheyedet synth` writes it (annotations.json, COCO with
RLE masks; images/) plus the fits that `fisheyedet eval fits --input WxH` makes from its masks.

Targets come from the instance masks through the same Rust fitting code that the evaluation
scores against (src/eval/fit.rs), in the model's stretched input frame:

| representation | centre | w, h | extra |
|---|---|---|---|
| box | bounding-box centre | box w, h | – |
| oriented_box | rectangle centre | side along θ, side across | θ/π (θ in [−π/2, π/2)) |
| ellipse | centroid | 2a, 2b | θ/π |
| polygonR | centroid (the rays' origin) | bounding-box w, h | R radii |

Images are stretched to the input size with Pillow's BILINEAR filter, as the ONNX contract says the
service does (models/README.md), and cached as uint8 next to the data.
"""

import json
import math
import os
import subprocess

import numpy as np
from PIL import Image

import zoom as zoom_aug
from augment import augment
from reps import extra_channels, rep_kind

MEAN = np.array([0.485, 0.456, 0.406], np.float32)
STD = np.array([0.229, 0.224, 0.225], np.float32)
CLASSES = ["vehicle", "pedestrian"]
PEDESTRIAN = CLASSES.index("pedestrian")  # the class a zoom is placed around (zoom.place)


def fisheyedet_binary():
    here = os.path.dirname(os.path.abspath(__file__))
    for kind in ("release", "debug"):
        p = os.path.join(here, "..", "..", "target", kind, "fisheyedet")
        if os.path.exists(p):
            return p
    return "fisheyedet"


def ensure_fits(data_dir, w, h, rays):
    path = os.path.join(data_dir, f"fits_{w}x{h}.json")
    if not os.path.exists(path):
        subprocess.run([fisheyedet_binary(), "eval", "fits", "--data", data_dir, "--input", f"{w}x{h}",
                        "--rays", ",".join(str(r) for r in sorted(set(rays))), "--out", path], check=True)
    with open(path) as f:
        return json.load(f)


def target_row(rep, cls, fits, rays_list):
    """[cls, cx, cy, w, h, extra...] in input pixels for one instance."""
    kind, rays = rep_kind(rep)
    x1, y1, x2, y2 = fits["bbox"]
    if kind == "box":
        return [cls, (x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1]
    if kind == "oriented_box":
        o = fits["oriented_box"]
        return [cls, o["cx"], o["cy"], o["along"], o["across"], o["angle"] / math.pi]
    if kind == "ellipse":
        o = fits["ellipse"]
        return [cls, o["cx"], o["cy"], 2 * o["along"], 2 * o["across"], o["angle"] / math.pi]
    p = fits["polygons"][rays_list.index(rays)]
    return [cls, p["cx"], p["cy"], x2 - x1, y2 - y1, *p["radii"]]


def axis_angle_over_pi(t):
    """An undirected axis angle θ/π wrapped into [−½, ½)."""
    return (t + 0.5) % 1.0 - 0.5


def flip_rows(rep, rows, width):
    """Targets of the horizontally mirrored image (x → width − x)."""
    kind, rays = rep_kind(rep)
    out = rows.copy()
    out[:, 1] = width - rows[:, 1]
    if kind in ("oriented_box", "ellipse"):
        # Direction (cos θ, sin θ) mirrors to (−cos θ, sin θ) = π − θ, the same axis as −θ.
        out[:, 5] = axis_angle_over_pi(-rows[:, 5])
    elif kind == "polygon":
        # Ray k at 2πk/R mirrors to π − 2πk/R = 2π(R/2 − k)/R: ray (R/2 − k) mod R.
        k = np.arange(rays)
        out[:, 5 + (rays // 2 - k) % rays] = rows[:, 5 + k]
    return out


IGNORED = -1.0  # the class column of a target the loss neither rewards nor punishes (loss.py)


class Dataset:
    """min_area: instances whose visible mask covers fewer input pixels than this (a head over a
    car's roof, a sliver at the image circle) become ignored targets: class IGNORED, no
    positive, and no penalty for firing on them (loss.py); 0 keeps every instance."""

    def __init__(self, data_dir, reps, width, height, min_area=0.0):
        self.dir, self.reps, self.width, self.height = data_dir, list(reps), width, height
        with open(os.path.join(data_dir, "annotations.json")) as f:
            coco = json.load(f)
        names = {c["id"]: c["name"] for c in coco["categories"]}
        sizes = {img["id"]: (img["width"], img["height"]) for img in coco["images"]}
        # Mask area in input pixels: the frame is stretched to width × height.
        area = {a["id"]: a["area"] * width * height / (sizes[a["image_id"]][0] * sizes[a["image_id"]][1])
                for a in coco["annotations"] if a["image_id"] in sizes} if min_area > 0 else {}
        self.images = sorted(coco["images"], key=lambda i: i["id"])
        rays_list = sorted({rep_kind(r)[1] for r in reps if rep_kind(r)[0] == "polygon"}) or [24]
        fits = ensure_fits(data_dir, width, height, rays_list)
        if fits["input"] != [width, height]:
            raise ValueError(f"fits are for {fits['input']}, not {width}x{height}")
        index = {img["id"]: k for k, img in enumerate(self.images)}
        per_image = [[] for _ in self.images]
        for a in fits["annotations"]:
            name = names.get(a["category_id"])
            if name in CLASSES and a["image_id"] in index:
                small = area.get(a["id"], float("inf")) < min_area
                per_image[index[a["image_id"]]].append((IGNORED if small else CLASSES.index(name), a["fits"]))
        self.targets = {
            rep: [np.array([target_row(rep, c, f, rays_list) for c, f in anns], np.float32).reshape(len(anns), 5 + extra_channels(rep))
                  for anns in per_image]
            for rep in reps
        }
        # Each target's instance box (x1, y1, x2, y2), in the targets' order: what zoom.rows
        # judges a cut object by; and where each image is, to cut a zoom from.
        self.boxes = [np.array([f["bbox"] for _, f in anns], np.float32).reshape(len(anns), 4) for anns in per_image]
        self.paths = [os.path.join(data_dir, img["file_name"]) for img in self.images]
        self.pixels = self._cache()

    def _cache(self):
        path = os.path.join(self.dir, f"cache_{self.width}x{self.height}.npy")
        if os.path.exists(path):
            arr = np.load(path, mmap_mode="r")
            if arr.shape[0] == len(self.images):
                return np.asarray(arr)
        arr = np.empty((len(self.images), self.height, self.width, 3), np.uint8)
        for k, img in enumerate(self.images):
            with Image.open(os.path.join(self.dir, img["file_name"])) as im:
                arr[k] = np.asarray(im.convert("RGB").resize((self.width, self.height), Image.BILINEAR))
        np.save(path, arr)
        return arr

    def __len__(self):
        return len(self.images)

    def batch(self, idx, flips, rng=None, zooms=None):
        """(images [B, 3, H, W] float32 normalised, {rep: [rows per image]}); with `rng`, each
        image is augmented (augment.py); `zooms`, one per image, a zoom.draw or None: a window
        of the image placed by zoom.place, scaled up (zoom.py), before the flip."""
        rep0 = self.reps[0]
        wins = [None if zm is None else zoom_aug.place(zm, self.boxes[i], self.targets[rep0][i][:, 0], PEDESTRIAN,
                                                      self.width, self.height)
                for i, zm in zip(idx, zooms or [None] * len(idx))]
        x = self.pixels[idx].astype(np.float32) / 255.0
        for j, (i, win) in enumerate(zip(idx, wins)):
            if win is not None:
                x[j] = zoom_aug.image(self.paths[i], win, self.width, self.height).astype(np.float32) / 255.0
        for j, f in enumerate(flips):
            if f:
                x[j] = x[j, :, ::-1].copy()
        if rng is not None:
            x = augment(x, rng)
        x = ((x - MEAN) / STD).transpose(0, 3, 1, 2)
        t = {rep: [self.rows(rep, i, win, f) for i, f, win in zip(idx, flips, wins)] for rep in self.reps}
        return np.ascontiguousarray(x), t

    def rows(self, rep, i, win, flip):
        r = self.targets[rep][i]
        if win is not None:
            r = zoom_aug.rows(rep, r, self.boxes[i], win, self.width, self.height, IGNORED)
        return flip_rows(rep, r, self.width) if flip else r


def kmeans_anchors(wh, k=9, seed=0, iters=100):
    """YOLO's anchors: k-means on (w, h) with 1 − IoU (boxes sharing a corner) as the distance;
    sorted by area, three per stride 8, 16, 32."""
    rng = np.random.default_rng(seed)
    wh = wh[(wh[:, 0] > 0) & (wh[:, 1] > 0)]
    centres = wh[rng.choice(len(wh), k, replace=False)]
    for _ in range(iters):
        inter = np.minimum(wh[:, None, 0], centres[None, :, 0]) * np.minimum(wh[:, None, 1], centres[None, :, 1])
        iou = inter / (wh[:, None].prod(2) + centres[None].prod(2) - inter)
        assign = iou.argmax(1)
        new = np.array([np.median(wh[assign == j], 0) if (assign == j).any() else centres[j] for j in range(k)])
        if np.allclose(new, centres):
            break
        centres = new
    centres = centres[np.argsort(centres.prod(1))]
    return [[[round(float(w), 2), round(float(h), 2)] for w, h in centres[s * 3:(s + 1) * 3]] for s in range(3)]
