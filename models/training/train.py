#!/usr/bin/env python3
"""Trains FisheyeDetNet on a `fisheyedet synth` dataset (or a WoodScape import in the same format).

    .venv-train/bin/python models/training/train.py --data out/synth-train --val out/synth-val \
        --out out/train --width 0.3125 --input 272x144 --epochs 28

Seeded and resumable: every epoch writes `OUT/last.pt` (model, optimiser, schedule, RNG, epoch)
and appends a line of losses to `OUT/log.jsonl`; `OUT/best.pt` keeps the epoch with the lowest
validation loss (the paper's early-stopping criterion). Running the same command again resumes.

Optimiser as the paper: Ranger (RAdam inside Lookahead, k = 6, α = 0.5) with a one-cycle learning
rate; horizontal flips (p = ½), and with --augment the photometric and sensor augmentation of augment.py.
"""

import argparse
import json
import os
import sys
import time
import warnings

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from data import CLASSES, Dataset, kmeans_anchors  # noqa: E402
from loss import rep_loss  # noqa: E402
from model import FisheyeDetNet, SingleRepresentation  # noqa: E402
from onnx_init import freeze_batchnorm, load_onnx  # noqa: E402

STRIDES = [8, 16, 32]


class Lookahead:
    """Lookahead (Zhang et al. 2019) around an inner optimiser: every k steps the slow weights move
    α of the way to the fast ones and the fast weights restart from them. With RAdam inside, this
    is the Ranger optimiser the paper uses (torch has RAdam; Lookahead is these few lines)."""

    def __init__(self, inner, k=6, alpha=0.5):
        self.inner, self.k, self.alpha, self.steps = inner, k, alpha, 0
        self.params = [p for g in inner.param_groups for p in g["params"]]
        self.slow = [p.detach().clone() for p in self.params]

    @property
    def param_groups(self):
        return self.inner.param_groups

    def zero_grad(self):
        self.inner.zero_grad(set_to_none=True)

    @torch.no_grad()
    def step(self):
        self.inner.step()
        self.steps += 1
        if self.steps % self.k == 0:
            for p, s in zip(self.params, self.slow):
                s.add_(p - s, alpha=self.alpha)
                p.copy_(s)

    def state_dict(self):
        return {"inner": self.inner.state_dict(), "slow": self.slow, "steps": self.steps}

    def load_state_dict(self, d):
        self.inner.load_state_dict(d["inner"])
        self.steps = d["steps"]
        for s, v in zip(self.slow, d["slow"]):
            s.copy_(v)


def parse_size(s):
    w, h = s.split("x")
    return int(w), int(h)


class Concat(Dataset):
    """Several dataset folders as one (images and targets in folder order); `batch` is
    Dataset's own."""

    def __init__(self, folders):
        self.reps, self.width, self.height = folders[0].reps, folders[0].width, folders[0].height
        self.images = [img for d in folders for img in d.images]
        self.targets = {r: [t for d in folders for t in d.targets[r]] for r in self.reps}
        self.pixels = np.concatenate([d.pixels for d in folders])


def set_train(net, frozen_bn):
    net.train()
    if frozen_bn:
        freeze_batchnorm(net)


def evaluate_loss(net, ds, reps, anchors, size, batch, loss_args, frozen_bn):
    net.eval()
    tot, n = 0.0, 0
    with torch.no_grad():
        for b in range(0, len(ds), batch):
            idx = np.arange(b, min(b + batch, len(ds)))
            x, t = ds.batch(idx, [False] * len(idx))
            out = net(torch.from_numpy(x))
            for r in reps:
                tot += float(rep_loss(r, out[r], t[r], anchors[r], STRIDES, len(CLASSES), size, **loss_args)[0]) * len(idx)
            n += len(idx)
    set_train(net, frozen_bn)
    return tot / max(n, 1)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="dataset folder(s), comma-separated")
    ap.add_argument("--val")
    ap.add_argument("--out", required=True)
    ap.add_argument("--reps", default="box,oriented_box,ellipse,polygon24")
    ap.add_argument("--width", type=float, default=0.3125, help="channel width multiplier (1.0 = ResNet18)")
    ap.add_argument("--head-width", type=float, default=None, help="decoder width multiplier (default: --width)")
    ap.add_argument("--input", type=parse_size, default=(272, 144), help="WIDTHxHEIGHT")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--lr", type=float, default=2e-3, help="one-cycle peak learning rate")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--init-onnx", help="start from this exported graph's weights (one representation; "
                    "BatchNorm folded, so its statistics stay frozen: onnx_init.py)")
    ap.add_argument("--poly-weight", type=float, default=5.0, help="L_poly's weight (the paper's λ)")
    ap.add_argument("--lower-rays", type=float, default=0.0, help="extra L_poly weight of the downward rays (loss.ray_weights)")
    ap.add_argument("--vertex-weight", type=float, default=0.0, help="weight of L_vertex, the polygon vertices in pixels (loss.py)")
    ap.add_argument("--warmup", type=float, default=0.2, help="share of the one-cycle schedule spent warming up")
    ap.add_argument("--max-steps", type=int, default=0, help="stop after this many steps (smoke runs)")
    ap.add_argument("--augment", action="store_true", help="photometric and sensor augmentation (augment.py)")
    ap.add_argument("--max-minutes", type=float, default=0, help="stop cleanly after the epoch that passes this wall time")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore", message="Detected call of `lr_scheduler.step()` before `optimizer.step()`")
    torch.manual_seed(args.seed)
    reps = args.reps.split(",")
    os.makedirs(args.out, exist_ok=True)
    w, h = args.input
    folders = [Dataset(d, reps, w, h) for d in args.data.split(",")]
    ds = folders[0] if len(folders) == 1 else Concat(folders)
    val = Dataset(args.val, reps, w, h) if args.val else None
    anchors_path = os.path.join(args.out, "anchors.json")
    net = FisheyeDetNet(reps, classes=len(CLASSES), width=args.width, head_width=args.head_width)
    frozen_bn = bool(args.init_onnx)
    if args.init_onnx:
        if len(reps) != 1:
            raise SystemExit("--init-onnx takes one representation (--reps)")
        meta = load_onnx(SingleRepresentation(net, reps[0]), args.init_onnx)
        if meta["input"]["width"] != w or meta["input"]["height"] != h or meta["classes"] != CLASSES:
            raise SystemExit(f"{args.init_onnx}: input or classes differ from --input and {CLASSES}")
        anchors = {reps[0]: meta["anchors"]}
        with open(anchors_path, "w") as f:
            json.dump(anchors, f)
    elif os.path.exists(anchors_path):
        with open(anchors_path) as f:
            anchors = json.load(f)
    else:
        anchors = {r: kmeans_anchors(np.concatenate([t[:, 3:5] for t in ds.targets[r] if len(t)]), seed=args.seed) for r in reps}
        with open(anchors_path, "w") as f:
            json.dump(anchors, f)
    loss_args = {"lambda_poly": args.poly_weight, "lower_rays": args.lower_rays, "lambda_vertex": args.vertex_weight}
    opt = Lookahead(torch.optim.RAdam(net.parameters(), lr=args.lr, weight_decay=1e-4, decoupled_weight_decay=True))
    steps_per_epoch = len(ds) // args.batch
    sched = torch.optim.lr_scheduler.OneCycleLR(opt.inner, max_lr=args.lr, epochs=args.epochs, steps_per_epoch=steps_per_epoch, pct_start=args.warmup)
    start_epoch, best = 0, float("inf")
    last = os.path.join(args.out, "last.pt")
    if os.path.exists(last):
        ck = torch.load(last, weights_only=False)
        net.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        start_epoch, best = ck["epoch"] + 1, ck["best"]
        if ck["sched"]["total_steps"] == sched.total_steps:
            sched.load_state_dict(ck["sched"])
        else:
            # Resumed with another --epochs: the one-cycle curve for the new length, at this step.
            print(f"one-cycle schedule re-planned for {args.epochs} epochs", flush=True)
            for _ in range(start_epoch * steps_per_epoch):
                sched.step()
        torch.set_rng_state(ck["torch_rng"])
        print(f"resumed after epoch {ck['epoch']}", flush=True)
    config = dict(vars(args))
    config["params"] = sum(p.numel() for p in net.parameters())
    with open(os.path.join(args.out, "config.json"), "w") as f:
        json.dump(config, f, indent=1)
    step = start_epoch * steps_per_epoch
    started = time.time()
    for epoch in range(start_epoch, args.epochs):
        t0 = time.time()
        rng = np.random.default_rng(args.seed * 1000 + epoch)
        order = rng.permutation(len(ds))
        sums = {}
        set_train(net, frozen_bn)
        for b in range(steps_per_epoch):
            idx = order[b * args.batch:(b + 1) * args.batch]
            x, t = ds.batch(idx, rng.random(len(idx)) < 0.5, rng if args.augment else None)
            out = net(torch.from_numpy(x))
            loss = 0.0
            for r in reps:
                lr_, parts = rep_loss(r, out[r], t[r], anchors[r], STRIDES, len(CLASSES), (w, h), **loss_args)
                loss = loss + lr_
                for k, v in parts.items():
                    sums[f"{r}.{k}"] = sums.get(f"{r}.{k}", 0.0) + float(v.detach())
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
            opt.step()
            sched.step()
            step += 1
            if b % 20 == 0:
                print(f"epoch {epoch} step {b}/{steps_per_epoch} loss {float(loss):.3f} ({time.time() - t0:.0f} s)", flush=True)
            if args.max_steps and step >= args.max_steps:
                break
        row = {"epoch": epoch, "seconds": round(time.time() - t0, 1), "lr": sched.get_last_lr()[0],
               "train": {k: round(v / (b + 1), 4) for k, v in sums.items()}}
        if val is not None:
            row["val_loss"] = round(evaluate_loss(net, val, reps, anchors, (w, h), args.batch, loss_args, frozen_bn), 4)
        # The checkpoint carries Lookahead's slow weights as the model (what is evaluated).
        with torch.no_grad():
            fast = [p.detach().clone() for p in opt.params]
            for p, s in zip(opt.params, opt.slow):
                p.copy_(s)
            if val is not None:
                row["val_loss_slow"] = round(evaluate_loss(net, val, reps, anchors, (w, h), args.batch, loss_args, frozen_bn), 4)
            score = row.get("val_loss_slow", row.get("val_loss", 0.0))
            model_state = {k: v.clone() for k, v in net.state_dict().items()}
            for p, f in zip(opt.params, fast):
                p.copy_(f)
        ck = {"model": model_state, "opt": opt.state_dict(), "sched": sched.state_dict(), "epoch": epoch,
              "best": min(best, score), "torch_rng": torch.get_rng_state(), "anchors": anchors, "reps": reps,
              "width": args.width, "head_width": args.head_width, "input": [w, h], "classes": CLASSES}
        if score < best:
            best = score
            torch.save(ck, os.path.join(args.out, "best.pt"))
            row["best"] = True
        torch.save(ck, last + ".tmp")
        os.replace(last + ".tmp", last)
        with open(os.path.join(args.out, "log.jsonl"), "a") as f:
            f.write(json.dumps(row) + "\n")
        print(json.dumps(row), flush=True)
        if args.max_steps and step >= args.max_steps:
            break
        if args.max_minutes and time.time() - started > 60 * args.max_minutes:
            print(f"--max-minutes {args.max_minutes} passed: stopped after epoch {epoch} (last.pt resumes)", flush=True)
            break


if __name__ == "__main__":
    main()
