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
"""

import argparse
import collections
import json
import os


def mine(coco, predictions, score):
    """The frames with a detection at >= score, sorted by id."""
    if coco["annotations"]:
        raise ValueError(f"the source has {len(coco['annotations'])} objects: mine only object-free sets")
    hot = {p["image_id"] for p in predictions if p["score"] >= score}
    return sorted((img for img in coco["images"] if img["id"] in hot), key=lambda i: i["id"])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="object-free COCO dataset folder (fisheyedet synth --scenario distractors)")
    ap.add_argument("--predictions", required=True, help="COCO results JSON of the graph on --data")
    ap.add_argument("--score", type=float, default=0.3, help="a frame is hard when a detection scores at least this")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    with open(os.path.join(a.data, "annotations.json")) as f:
        coco = json.load(f)
    with open(a.predictions) as f:
        preds = json.load(f)
    frames = mine(coco, preds, a.score)
    os.makedirs(a.out, exist_ok=True)
    for sub in ("images", "masks", "calibration"):
        src, dst = os.path.abspath(os.path.join(a.data, sub)), os.path.join(a.out, sub)
        if os.path.isdir(src) and not os.path.lexists(dst):
            os.symlink(src, dst)
    info = dict(coco.get("info", {}), mined_from=os.path.abspath(a.data), mined_score=a.score)
    out = dict(coco, info=info, images=frames, annotations=[])
    with open(os.path.join(a.out, "annotations.json"), "w") as f:
        json.dump(out, f)
    cams = collections.Counter(img.get("camera", "?") for img in frames)
    print(f"{len(frames)} of {len(coco['images'])} frames have a detection at >= {a.score} "
          f"(by camera: {dict(sorted(cams.items()))}) -> {a.out}")


if __name__ == "__main__":
    main()
