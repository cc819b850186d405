"""Hard-negative mining: the frames of an object-free dataset on which a graph fires.

    fisheyedet eval detections --data out/neg3 --model G.onnx --save-predictions preds.json
    python models/training/mine_negatives.py --data out/neg3 --predictions preds.json \\
        --score 0.3 --out out/hardneg

writes OUT/annotations.json naming only the frames with a detection at score >= --score, and
links OUT/images, OUT/masks and OUT/calibration to the source folder's, so `train.py --data`
reads OUT as one more (small) dataset: listing it beside the full sets puts those frames in
every epoch's mix more often than their share of the source. The source must have no objects:
a detection on a frame with objects may be right, and mining those would teach the network to
miss them.

With `--windows Z` the mined frames are windows instead: for each frame, up to `--per-frame`
of its detections at >= --score (best first, one per window: a detection whose centre falls in
a window already cut is covered by it), a window of 1/Z of the frame's width and height (the
frame's aspect) centred on the detection and kept inside the frame, scaled back up to the
frame's size and written as a new JPEG in OUT/images. This is for the false alarms of tiled
detection (`eval detections --tiles 2x2` zooms 1.75x): the network fires on zoomed views of
street furniture that the whole frame does not show it, and a whole-frame hard negative never
puts those views in front of it.
"""

import argparse
import collections
import json
import os

from PIL import Image


def require_object_free(coco):
    if coco["annotations"]:
        raise ValueError(f"the source has {len(coco['annotations'])} objects: mine only object-free sets")


def mine(coco, predictions, score):
    """The frames with a detection at >= score, sorted by id."""
    require_object_free(coco)
    hot = {p["image_id"] for p in predictions if p["score"] >= score}
    return sorted((img for img in coco["images"] if img["id"] in hot), key=lambda i: i["id"])


def windows(coco, predictions, score, zoom, per_frame):
    """[(image, (x0, y0, x1, y1))]: the windows to cut, in source pixels, frame by frame."""
    require_object_free(coco)
    if not zoom > 1.0:
        raise ValueError(f"--windows {zoom}: the zoom must be over 1")
    by_image = collections.defaultdict(list)
    for p in predictions:
        if p["score"] >= score:
            by_image[p["image_id"]].append(p)
    out = []
    for img in sorted(coco["images"], key=lambda i: i["id"]):
        fw, fh = img["width"], img["height"]
        ww, wh = fw / zoom, fh / zoom
        cut = []
        for p in sorted(by_image.get(img["id"], []), key=lambda p: -p["score"]):
            if len(cut) == per_frame:
                break
            x, y, w, h = p["bbox"]
            cx, cy = x + w / 2, y + h / 2
            if any(a <= cx < c and b <= cy < d for a, b, c, d in cut):
                continue
            x0 = min(max(cx - ww / 2, 0.0), fw - ww)
            y0 = min(max(cy - wh / 2, 0.0), fh - wh)
            cut.append((x0, y0, x0 + ww, y0 + wh))
        out.extend((img, c) for c in cut)
    return out


def write_windows(data, cuts, out_dir, quality=92):
    """Writes each window scaled up to its frame's size as OUT/images/*.jpg; the COCO images."""
    os.makedirs(os.path.join(out_dir, "images"), exist_ok=True)
    images, seen = [], collections.Counter()
    for k, (img, box) in enumerate(cuts, start=1):
        stem = os.path.splitext(os.path.basename(img["file_name"]))[0]
        seen[stem] += 1
        name = f"images/{stem}_w{seen[stem]}.jpg"
        with Image.open(os.path.join(data, img["file_name"])) as im:
            win = im.convert("RGB").resize((img["width"], img["height"]), Image.BILINEAR, box=box)
        win.save(os.path.join(out_dir, name), quality=quality)
        images.append({"id": k, "file_name": name, "width": img["width"], "height": img["height"],
                       "camera": img.get("camera"), "scene": img.get("scene"),
                       "window_of": img["file_name"], "window": [round(v, 3) for v in box]})
    return images


def write_annotations(out_dir, coco, images, **mined):
    """OUT/annotations.json: the source's COCO with only `images`, no objects, and how it was mined."""
    info = dict(coco.get("info", {}), **mined)
    with open(os.path.join(out_dir, "annotations.json"), "w") as f:
        json.dump(dict(coco, info=info, images=images, annotations=[]), f)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="object-free COCO dataset folder (fisheyedet synth --scenario distractors)")
    ap.add_argument("--predictions", required=True, help="COCO results JSON of the graph on --data")
    ap.add_argument("--score", type=float, default=0.3, help="a frame is hard when a detection scores at least this")
    ap.add_argument("--out", required=True)
    ap.add_argument("--windows", type=float, metavar="Z",
                    help="write windows of 1/Z of a frame around its detections instead of whole frames")
    ap.add_argument("--per-frame", type=int, default=2, help="with --windows: at most this many windows per frame")
    a = ap.parse_args(argv)
    with open(os.path.join(a.data, "annotations.json")) as f:
        coco = json.load(f)
    with open(a.predictions) as f:
        preds = json.load(f)
    if a.windows is not None:
        cuts = windows(coco, preds, a.score, a.windows, a.per_frame)
        images = write_windows(a.data, cuts, a.out)
        write_annotations(a.out, coco, images, mined_from=os.path.abspath(a.data), mined_score=a.score,
                          mined_windows=a.windows)
        frames = len({img["window_of"] for img in images})
        print(f"{len(images)} windows (1/{a.windows:g} of a frame) from {frames} of {len(coco['images'])} "
              f"frames with a detection at >= {a.score} -> {a.out}")
        return
    frames = mine(coco, preds, a.score)
    os.makedirs(a.out, exist_ok=True)
    for sub in ("images", "masks", "calibration"):
        src, dst = os.path.abspath(os.path.join(a.data, sub)), os.path.join(a.out, sub)
        if os.path.isdir(src) and not os.path.lexists(dst):
            os.symlink(src, dst)
    write_annotations(a.out, coco, frames, mined_from=os.path.abspath(a.data), mined_score=a.score)
    cams = collections.Counter(img.get("camera", "?") for img in frames)
    print(f"{len(frames)} of {len(coco['images'])} frames have a detection at >= {a.score} "
          f"(by camera: {dict(sorted(cams.items()))}) -> {a.out}")


if __name__ == "__main__":
    main()
