"""Random tracking sequences scored by motmetrics, the reference CLEAR MOT / IDF1 code.

`motmetrics_check.py [N]`: N cases, each truth objects walking on the ground, and "tracks" made
from them with position noise, misses, false positives and identity changes (some at a camera
hand-over). Prints JSON: a list of {truth, tracks, max_distance_m, expected} for
tests/tracks_eval.rs to score again.

`motmetrics_check.py score TRUTH.json TRACKS.json MAX_DISTANCE_M`: scores two files of track
points (e.g. `eval tracks --data --save-tracks`) and prints the metrics as JSON.
"""

import json
import sys

import motmetrics as mm
import numpy as np


def case(seed, frames=40, objects=6):
    rng = np.random.default_rng(seed)
    max_d = 1.0
    start = rng.uniform(-10, 10, (objects, 2))
    vel = rng.uniform(-1.5, 1.5, (objects, 2))
    track_of = {o: 100 + o for o in range(objects)}
    next_id = 1000
    truth, tracks = [], []
    acc = mm.MOTAccumulator(auto_id=False)
    for f in range(frames):
        pos = start + vel * f * 0.1
        present = [o for o in range(objects) if rng.random() > 0.1]
        objs = []
        for o in present:
            cam = "FV" if pos[o][0] > 0 else "RV"
            objs.append({"frame": f, "id": o, "x": float(pos[o][0]), "y": float(pos[o][1]), "camera": cam})
        hyps = []
        for o in present:
            if rng.random() < 0.15:
                continue  # missed
            if rng.random() < 0.05:
                track_of[o] = next_id  # the tracker changes its identity
                next_id += 1
            n = rng.normal(0, 0.3, 2)
            hyps.append({"frame": f, "id": track_of[o], "x": float(pos[o][0] + n[0]), "y": float(pos[o][1] + n[1])})
        for _ in range(rng.integers(0, 3)):
            hyps.append({"frame": f, "id": int(rng.integers(5000, 5010)), "x": float(rng.uniform(-10, 10)),
                         "y": float(rng.uniform(-10, 10))})
        # A track id appears at most once a frame.
        seen, uniq = set(), []
        for h in hyps:
            if h["id"] not in seen:
                seen.add(h["id"])
                uniq.append(h)
        hyps = uniq
        acc.update(*distances(objs, hyps, max_d), frameid=f)
        truth += objs
        tracks += hyps
    return {"truth": truth, "tracks": tracks, "max_distance_m": max_d, "expected": summary(acc)}


def distances(objs, hyps, max_d):
    """motmetrics' update arguments for one frame: ids and the distances within reach."""
    d = np.full((len(objs), len(hyps)), np.nan)
    for i, o in enumerate(objs):
        for j, h in enumerate(hyps):
            dist = float(np.hypot(o["x"] - h["x"], o["y"] - h["y"]))
            if dist <= max_d:
                d[i, j] = dist
    return [o["id"] for o in objs], [h["id"] for h in hyps], d


def summary(acc):
    names = ["num_frames", "num_objects", "num_predictions", "num_matches", "num_switches",
             "num_false_positives", "num_misses", "mota", "motp", "idtp", "idfp", "idfn", "idf1"]
    s = mm.metrics.create().compute(acc, metrics=names, name="c")
    return {k: float(s[k].iloc[0]) for k in names}


def score(truth_file, tracks_file, max_d):
    truth = json.load(open(truth_file))
    tracks = json.load(open(tracks_file))
    frames = sorted({p["frame"] for p in truth} | {p["frame"] for p in tracks})
    by = lambda pts, f: [p for p in pts if p["frame"] == f]
    acc = mm.MOTAccumulator(auto_id=False)
    for f in frames:
        acc.update(*distances(by(truth, f), by(tracks, f), max_d), frameid=f)
    return summary(acc)


if len(sys.argv) > 1 and sys.argv[1] == "score":
    json.dump(score(sys.argv[2], sys.argv[3], float(sys.argv[4])), sys.stdout)
else:
    json.dump([case(seed) for seed in range(int(sys.argv[1]) if len(sys.argv) > 1 else 20)], sys.stdout)
