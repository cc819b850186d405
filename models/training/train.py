#!/usr/bin/env python3
"""Trains FisheyeDetNet on a `fisheyedet synth` dataset (or a WoodScape import in the same format).

    .venv-train/bin/python models/training/train.py --data out/synth-train --val out/synth-val \
        --out out/train --width 0.3125 --input 272x144 --epochs 28

On GPUs and across processes and nodes (docs/training.md):

    torchrun --nproc_per_node 8 models/training/train.py --device cuda ...   # one node
    torchrun --nnodes 4 --node_rank K --master_addr HOST --nproc_per_node 8 models/training/train.py ...

Seeded and resumable: `OUT/last.pt` (model, optimiser, schedule, the place in the epoch) is
written every --checkpoint-every steps, at the end of every epoch, and when the run stops early
(--max-minutes, SIGTERM); running the same command again resumes where it stopped, and gives the
same weights as a run that was never stopped. `OUT/log.jsonl` has a line per epoch,
`OUT/steps.jsonl` one per --log-every steps; `OUT/best.pt` keeps the epoch with the lowest
validation loss (the paper's early-stopping criterion); curves in `OUT/tb/` and `OUT/curves.png`.

Optimiser as the paper: Ranger (RAdam inside Lookahead, k = 6, α = 0.5) with a one-cycle learning
rate; horizontal flips (p = ½), with --zoom windows of a frame scaled up (zoom.py), and with --augment
the photometric and sensor augmentation of augment.py.
"""

import argparse
import json
import os
import sys
import time
import warnings

import numpy as np
import torch
from torch.nn.parallel import DistributedDataParallel as DDP
from tqdm import tqdm

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from curves import Curves  # noqa: E402
from data import CLASSES, Dataset, kmeans_anchors  # noqa: E402
from loader import loader  # noqa: E402
from loss import rep_loss  # noqa: E402
from model import FisheyeDetNet, SingleRepresentation  # noqa: E402
from onnx_init import freeze_batchnorm, load_onnx, load_shape_channels, recalibrate_batchnorm, train_shape_only  # noqa: E402
from runtime import Runtime  # noqa: E402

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


def parse_zoom(s):
    p, zmax = (float(v) for v in s.split(","))
    if not (0.0 <= p <= 1.0 and zmax >= 1.0):
        raise argparse.ArgumentTypeError(f"--zoom {s}: P in 0..1 and ZMAX ≥ 1")
    return p, zmax


class Concat(Dataset):
    """Several dataset folders as one (images and targets in folder order); `batch` is
    Dataset's own."""

    def __init__(self, folders):
        self.reps, self.width, self.height = folders[0].reps, folders[0].width, folders[0].height
        self.images = [img for d in folders for img in d.images]
        self.targets = {r: [t for d in folders for t in d.targets[r]] for r in self.reps}
        self.boxes = [b for d in folders for b in d.boxes]
        self.paths = [p for d in folders for p in d.paths]
        self.pixels = np.concatenate([d.pixels for d in folders])


def set_train(net, frozen_bn):
    net.train()
    if frozen_bn:
        freeze_batchnorm(net)


def evaluate_loss(net, ds, reps, anchors, size, batch, loss_args, frozen_bn, rt):
    """Mean validation loss per image; the frames are shared among the processes."""
    net.eval()
    tot, n = 0.0, 0
    with torch.no_grad():
        for b in range(rt.rank * batch, len(ds), batch * rt.world):
            idx = np.arange(b, min(b + batch, len(ds)))
            x, t = ds.batch(idx, [False] * len(idx))
            x = torch.from_numpy(x).to(rt.device, memory_format=net_format(net))
            with rt.autocast():
                out = net(x)
            for r in reps:
                heads = [h.float() for h in out[r]]
                tot += float(rep_loss(r, heads, t[r], anchors[r], STRIDES, len(CLASSES), size, **loss_args)[0]) * len(idx)
            n += len(idx)
    tot, n = rt.sum([tot, n])
    set_train(net, frozen_bn)
    return tot / max(n, 1)


def net_format(net):
    return getattr(net, "memory_format", torch.contiguous_format)


def arguments():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="dataset folder(s), comma-separated")
    ap.add_argument("--val")
    ap.add_argument("--out", required=True)
    ap.add_argument("--reps", default="box,oriented_box,ellipse,polygon24")
    ap.add_argument("--width", type=float, default=0.3125, help="channel width multiplier (1.0 = ResNet18)")
    ap.add_argument("--head-width", type=float, default=None, help="decoder width multiplier (default: --width)")
    ap.add_argument("--input", type=parse_size, default=(272, 144), help="WIDTHxHEIGHT")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--batch", type=int, default=16, help="global batch: the sum over all processes")
    ap.add_argument("--lr", type=float, default=2e-3, help="one-cycle peak learning rate (not scaled with the process count)")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--device", default="auto", help="auto (CUDA when PyTorch sees a GPU), cpu or cuda")
    ap.add_argument("--amp", default="auto", help="mixed precision: auto (bf16, or fp16 with a gradient scaler, on GPUs; "
                    "off on the CPU), off, bf16 or fp16")
    ap.add_argument("--channels-last", default="auto", choices=["auto", "on", "off"],
                    help="NHWC memory layout (auto: on GPUs)")
    ap.add_argument("--workers", type=int, default=-1, help="DataLoader workers per process (-1: 0 on the CPU, 6 on a GPU)")
    ap.add_argument("--threads", type=int, default=2, help="CPU threads per process")
    ap.add_argument("--checkpoint-every", type=int, default=200, help="also write last.pt every this many steps (0: per epoch)")
    ap.add_argument("--log-every", type=int, default=20, help="a steps.jsonl line and curve point every this many steps")
    ap.add_argument("--init-onnx", help="start from this exported graph's weights (one representation; "
                    "its BatchNorms are folded into the convolutions: see --init-bn and onnx_init.py). A graph "
                    "of another representation gives its encoder, decoder and detection channels; the shape "
                    "channels start fresh (e.g. a polygon network from a box graph)")
    ap.add_argument("--init-bn", default="recalibrate", choices=["recalibrate", "frozen"],
                    help="with --init-onnx: recalibrate = BatchNorm statistics measured on 128 training frames, "
                    "then trained as usual; frozen = identity BatchNorms, statistics frozen (how the graphs of "
                    "2026-12-15 to 12-20 were fine-tuned)")
    ap.add_argument("--shape-onnx", help="with --init-onnx of another representation: the shape channels of the "
                    "output convolutions from this graph of the network's own (onnx_init.load_shape_channels)")
    ap.add_argument("--train-only", default="all", choices=["all", "head", "shape"],
                    help="head = only the representation block trains (the encoder and decoder stay as loaded); "
                    "shape = only the shape channels of its output convolutions train, the objectness and "
                    "classes stay as loaded too (onnx_init.train_shape_only). BatchNorms stay in eval mode")
    ap.add_argument("--poly-weight", type=float, default=5.0, help="L_poly's weight (the paper's λ)")
    ap.add_argument("--lower-rays", type=float, default=0.0, help="extra L_poly weight of the downward rays (loss.ray_weights)")
    ap.add_argument("--vertex-weight", type=float, default=0.0, help="weight of L_vertex, the polygon vertices in pixels (loss.py)")
    ap.add_argument("--warmup", type=float, default=0.2, help="share of the one-cycle schedule spent warming up")
    ap.add_argument("--max-steps", type=int, default=0, help="end the run's last epoch after this many steps in all")
    ap.add_argument("--augment", action="store_true", help="photometric and sensor augmentation (augment.py)")
    ap.add_argument("--zoom", type=parse_zoom, default=(0.0, 1.0),
                    help="P,ZMAX: with probability P a frame is a window of itself scaled up by 1..ZMAX (zoom.py); 0,1 = off")
    ap.add_argument("--near-ignore", action="store_true",
                    help="anchors of the cells around an object that fit its shape are not negatives (loss.rep_loss)")
    ap.add_argument("--pedestrian-weight", type=float, default=1.0,
                    help="weight of a pedestrian's positive anchor in L_obj and L_cls (loss.rep_loss)")
    ap.add_argument("--multi-anchor", type=float, default=0.0,
                    help="every anchor fitting an object's shape by IoU above this is a positive too (loss.rep_loss; 0 = one)")
    ap.add_argument("--obj-focal", type=float, default=0.0,
                    help="focal L_obj with this γ (loss.rep_loss obj_focal; 0: plain BCE, 1.5: YOLOv5's fl_gamma)")
    ap.add_argument("--min-area", type=float, default=0.0,
                    help="instances with fewer mask pixels than this at the input size are ignored (data.Dataset)")
    ap.add_argument("--max-minutes", type=float, default=0, help="stop cleanly (last.pt written) after the step that passes this wall time")
    return ap.parse_args()


def main():
    args = arguments()
    rt = Runtime(args.device, args.amp, args.threads)
    warnings.filterwarnings("ignore", message="Detected call of `lr_scheduler.step()` before `optimizer.step()`")
    torch.manual_seed(args.seed)
    reps = args.reps.split(",")
    os.makedirs(args.out, exist_ok=True)
    w, h = args.input
    # Targets and the pixel cache are made once, by rank 0, then read by all.
    if not rt.main:
        rt.barrier()
    folders = [Dataset(d, reps, w, h, args.min_area) for d in args.data.split(",")]
    ds = folders[0] if len(folders) == 1 else Concat(folders)
    val = Dataset(args.val, reps, w, h, args.min_area) if args.val else None
    if rt.main:
        rt.barrier()
    anchors_path = os.path.join(args.out, "anchors.json")
    net = FisheyeDetNet(reps, classes=len(CLASSES), width=args.width, head_width=args.head_width)
    frozen_bn = bool(args.init_onnx) and args.init_bn == "frozen"
    if args.train_only != "all" and not args.init_onnx:
        raise SystemExit(f"--train-only {args.train_only} trains part of a loaded graph: it needs --init-onnx")
    # BatchNorms in eval mode while training: frozen ones, and all when only the shapes train.
    bn_eval = frozen_bn or args.train_only != "all"
    if args.init_onnx:
        if len(reps) != 1:
            raise SystemExit("--init-onnx takes one representation (--reps)")
        meta = load_onnx(SingleRepresentation(net, reps[0]), args.init_onnx)
        w0, h0 = meta["input"]["width"], meta["input"]["height"]
        if meta["classes"] != CLASSES:
            raise SystemExit(f"{args.init_onnx}: classes {meta['classes']} differ from {CLASSES}")
        # A resumed run loads its BatchNorm statistics from last.pt: measuring them is for a start.
        if not frozen_bn and not os.path.exists(os.path.join(args.out, "last.pt")):
            pick = np.sort(np.random.default_rng(args.seed).permutation(len(ds))[:128])
            frames = [ds.batch(idx, [False] * len(idx))[0] for idx in np.array_split(pick, -(-len(pick) // 16))]
            n_bn = recalibrate_batchnorm(SingleRepresentation(net, reps[0]), args.init_onnx, meta, frames)
            print(f"{n_bn} BatchNorms recalibrated on {len(pick)} training frames", flush=True)
        # Another input size (the network is fully convolutional): the anchors, in input
        # pixels, are stretched with it along each axis, as the frames are, so each one still
        # covers the objects it learned (a 4:3 input stretches objects less than 272x144 does).
        anchors = {reps[0]: [[[round(a * w / w0, 2), round(b * h / h0, 2)] for a, b in s] for s in meta["anchors"]]}
        if args.shape_onnx:
            load_shape_channels(SingleRepresentation(net, reps[0]), args.shape_onnx, meta["anchors"])
    elif os.path.exists(anchors_path):
        with open(anchors_path) as f:
            anchors = json.load(f)
    else:
        anchors = {r: kmeans_anchors(np.concatenate([t[:, 3:5] for t in ds.targets[r] if len(t)]), seed=args.seed) for r in reps}
    if rt.main:
        with open(anchors_path, "w") as f:
            json.dump(anchors, f)
    gpu = rt.device.type == "cuda"
    if rt.world > 1 and gpu and not frozen_bn:
        # One set of BatchNorm statistics over the global batch, as one process would have.
        # (SyncBatchNorm is CUDA only: on CPU processes each keeps its own.)
        net = torch.nn.SyncBatchNorm.convert_sync_batchnorm(net)
    channels_last = args.channels_last == "on" or (args.channels_last == "auto" and gpu)
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    net = net.to(rt.device, memory_format=fmt)
    loss_args = {"lambda_poly": args.poly_weight, "lower_rays": args.lower_rays, "lambda_vertex": args.vertex_weight,
                 "near_ignore": args.near_ignore, "pedestrian_weight": args.pedestrian_weight,
                 "multi_anchor": args.multi_anchor, "obj_focal": args.obj_focal}
    params, decay = net.parameters(), 1e-4
    if args.train_only == "shape":
        # No weight decay: it would shrink the frozen detection rows of the same tensors.
        params, decay = train_shape_only(SingleRepresentation(net, reps[0]), len(CLASSES)), 0.0
    elif args.train_only == "head":
        for p in [*net.encoder.parameters(), *net.decoder.parameters()]:
            p.requires_grad_(False)
        params = [p for p in net.parameters() if p.requires_grad]
    opt = Lookahead(torch.optim.RAdam(params, lr=args.lr, weight_decay=decay, decoupled_weight_decay=True))
    steps_per_epoch = len(ds) // args.batch
    if steps_per_epoch == 0:
        raise SystemExit(f"{len(ds)} training frames make no global batch of {args.batch}")
    sched = torch.optim.lr_scheduler.OneCycleLR(opt.inner, max_lr=args.lr, epochs=args.epochs, steps_per_epoch=steps_per_epoch, pct_start=args.warmup)
    start_epoch, start_step, best, sums = 0, 0, float("inf"), {}
    last = os.path.join(args.out, "last.pt")
    if os.path.exists(last):
        ck = torch.load(last, weights_only=False, map_location=rt.device)
        net.load_state_dict(ck.get("fast_model", ck["model"]))
        opt.load_state_dict(ck["opt"])
        best = ck["best"]
        # A mid-epoch checkpoint says where in its epoch it stopped; an epoch-end one has none.
        start_epoch, start_step = (ck["epoch"], ck["next_step"]) if "next_step" in ck else (ck["epoch"] + 1, 0)
        sums = ck.get("sums", {}) if start_step else {}
        if ck["sched"]["total_steps"] == sched.total_steps:
            sched.load_state_dict(ck["sched"])
        else:
            # Resumed with another --epochs: the one-cycle curve for the new length, at this step.
            print(f"one-cycle schedule re-planned for {args.epochs} epochs", flush=True)
            for _ in range(start_epoch * steps_per_epoch + start_step):
                sched.step()
        torch.set_rng_state(ck["torch_rng"])
        if rt.main:
            print(f"resumed at epoch {start_epoch}, step {start_step}", flush=True)
    model = DDP(net, device_ids=[rt.local_rank] if gpu else None) if rt.world > 1 else net
    net.memory_format = fmt
    workers = args.workers if args.workers >= 0 else (6 if gpu else 0)
    config = dict(vars(args))
    config.update(params=sum(p.numel() for p in net.parameters()), world=rt.world, runtime=rt.describe())
    curves = None
    if rt.main:
        with open(os.path.join(args.out, "config.json"), "w") as f:
            json.dump(config, f, indent=1)
        print(rt.describe(), flush=True)
        curves = Curves(args.out)
    step = start_epoch * steps_per_epoch + start_step

    def sync(sums):
        """The loss sums of every process so far, as their mean over the processes (each took
        a share of the same global batches)."""
        keys = sorted(sums)
        return dict(zip(keys, [v / rt.world for v in rt.sum([sums[k] for k in keys])]))

    def checkpoint(epoch, next_step, sums, path=last):
        """Rank 0 writes; the model is Lookahead's slow weights (what is evaluated and exported),
        `fast_model` the weights training goes on from."""
        with torch.no_grad():
            fast = {k: v.detach().clone() for k, v in net.state_dict().items()}
            for p, s in zip(opt.params, opt.slow):
                p.copy_(s)
            slow = {k: v.detach().clone() for k, v in net.state_dict().items()}
            net.load_state_dict(fast)
        ck = {"model": slow, "fast_model": fast, "opt": opt.state_dict(), "sched": sched.state_dict(), "epoch": epoch,
              "best": best, "torch_rng": torch.get_rng_state(), "anchors": anchors, "reps": reps,
              "width": args.width, "head_width": args.head_width, "input": [w, h], "classes": CLASSES}
        if next_step is not None:
            ck.update(next_step=next_step, sums=sums)
        if rt.main:
            torch.save(ck, path + ".tmp")
            os.replace(path + ".tmp", path)
        return ck

    stopped = False
    kill_at = int(os.environ.get("FISHEYEDET_TRAIN_KILL_AT_STEP", "0"))  # tests/resume: SIGKILL here
    for epoch in range(start_epoch, args.epochs):
        t0 = time.time()
        first = start_step if epoch == start_epoch else 0
        steps = steps_per_epoch
        if args.max_steps:
            steps = min(steps, args.max_steps - epoch * steps_per_epoch)
        if steps <= first:
            break
        if epoch != start_epoch:
            sums = {}
        set_train(net, bn_eval)
        batches = loader(ds, args.batch, args.seed, epoch, args.augment, rt.rank, rt.world, first, workers, steps, gpu, args.zoom)
        bar = tqdm(total=steps, initial=first, desc=f"epoch {epoch}", unit="step", dynamic_ncols=True,
                   disable=None if rt.main else True)
        step_times = []
        b = first
        for x, t in batches:
            ts = time.time()
            x = x.to(rt.device, non_blocking=True, memory_format=fmt)
            with rt.autocast():
                out = model(x)
            loss = 0.0
            parts_now = {}
            for r in reps:
                heads = [hh.float() for hh in out[r]]
                lr_, parts = rep_loss(r, heads, t[r], anchors[r], STRIDES, len(CLASSES), (w, h), **loss_args)
                loss = loss + lr_
                for k, v in parts.items():
                    parts_now[f"{r}.{k}"] = float(v.detach())
            for k, v in parts_now.items():
                sums[k] = sums.get(k, 0.0) + v  # this process's share, made global by sync()
            opt.zero_grad()
            if rt.scaler:
                rt.scaler.scale(loss).backward()
                rt.scaler.unscale_(opt)
            else:
                loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
            if rt.scaler:
                rt.scaler.step(opt)
                rt.scaler.update()
            else:
                opt.step()
            sched.step()
            step += 1
            b += 1
            step_times.append(time.time() - ts)
            logged = step % args.log_every == 0
            if logged and rt.world > 1:
                parts_now = sync(parts_now)
            if rt.main:
                bar.update(1)
                bar.set_postfix(loss=f"{float(loss.detach()):.3f}")
                if logged:
                    curves.step(step, sched.get_last_lr()[0], parts_now, sum(parts_now.values()))
                    if bar.disable:
                        print(f"epoch {epoch} step {b}/{steps} loss {float(loss.detach()):.3f} ({time.time() - t0:.0f} s)", flush=True)
            if kill_at and step == kill_at:
                os.kill(os.getpid(), 9)
            if rt.should_stop(args.max_minutes):
                stopped = True
                break
            if args.checkpoint_every and step % args.checkpoint_every == 0 and b < steps:
                sums = sync(sums)
                checkpoint(epoch, b, sums)
        bar.close()
        sums = sync(sums)
        if stopped and b < steps:
            checkpoint(epoch, b, sums)
            if rt.main:
                print(f"stopped at epoch {epoch}, step {b} of {steps}: last.pt resumes from here", flush=True)
                curves.draw()
            break
        row = {"epoch": epoch, "seconds": round(time.time() - t0, 1), "lr": sched.get_last_lr()[0],
               "step_s_median": round(float(np.median(step_times)), 4) if step_times else None,
               "train": {k: round(v / max(b, 1), 4) for k, v in sums.items()}}
        if val is not None:
            row["val_loss"] = round(evaluate_loss(net, val, reps, anchors, (w, h), args.batch, loss_args, bn_eval, rt), 4)
        with torch.no_grad():
            fast = [p.detach().clone() for p in opt.params]
            for p, s in zip(opt.params, opt.slow):
                p.copy_(s)
            if val is not None:
                row["val_loss_slow"] = round(evaluate_loss(net, val, reps, anchors, (w, h), args.batch, loss_args, bn_eval, rt), 4)
            for p, f in zip(opt.params, fast):
                p.copy_(f)
        score = row.get("val_loss_slow", row.get("val_loss", 0.0))
        if score < best:
            best = score
            row["best"] = True
            checkpoint(epoch, None, None, os.path.join(args.out, "best.pt"))
        checkpoint(epoch, None, None)
        if rt.main:
            with open(os.path.join(args.out, "log.jsonl"), "a") as f:
                f.write(json.dumps(row) + "\n")
            print(json.dumps(row), flush=True)
            curves.epoch(step, row)
        if stopped:
            if rt.main:
                print(f"stopped after epoch {epoch} (last.pt resumes)", flush=True)
            break
    if curves:
        curves.close()
    rt.barrier()
    rt.close()
    if stopped and rt.stop_requested:
        sys.exit(143)  # stopped by SIGTERM: not a finished run (a Job restarts it; it resumes)


if __name__ == "__main__":
    main()
