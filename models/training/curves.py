"""What a person watches while training runs (rank 0 only):
- `OUT/tb/`: TensorBoard event files (`tensorboard --logdir OUT/tb`): every loss term, the
  total, the learning rate every --log-every steps; the validation losses every epoch;
- `OUT/curves.png`: the same curves drawn after every epoch and at a stop, from
  `OUT/steps.jsonl` and `OUT/log.jsonl` (so a resumed run draws its whole history).
"""

import json
import os

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from torch.utils.tensorboard import SummaryWriter  # noqa: E402


class Curves:
    def __init__(self, out):
        self.out = out
        self.tb = SummaryWriter(os.path.join(out, "tb"))

    def step(self, step, lr, parts, total):
        row = {"step": step, "lr": lr, "loss": round(total, 5), **{k: round(v, 5) for k, v in parts.items()}}
        with open(os.path.join(self.out, "steps.jsonl"), "a") as f:
            f.write(json.dumps(row) + "\n")
        self.tb.add_scalar("train/loss", total, step)
        self.tb.add_scalar("train/lr", lr, step)
        for k, v in parts.items():
            self.tb.add_scalar(f"train/{k}", v, step)

    def epoch(self, step, row):
        for k in ("val_loss", "val_loss_slow"):
            if k in row:
                self.tb.add_scalar(f"val/{k}", row[k], step)
        self.tb.flush()
        self.draw()

    def draw(self):
        steps = read_jsonl(os.path.join(self.out, "steps.jsonl"))
        epochs = read_jsonl(os.path.join(self.out, "log.jsonl"))
        if not steps:
            return
        # A resumed run may have logged a step twice (before and after the kill): keep the last.
        steps = list({r["step"]: r for r in steps}.values())
        terms = [k for k in steps[-1] if k not in ("step", "lr", "loss")]
        fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
        x = [r["step"] for r in steps]
        ax[0].plot(x, [r["loss"] for r in steps], color="black", lw=1.2, label="total")
        for k in terms:
            ax[0].plot(x, [r.get(k, float("nan")) for r in steps], lw=0.8, label=k)
        ax[0].set_yscale("log")
        ax[0].set_title("training loss terms (per image)")
        ax[0].set_xlabel("step")
        ax[0].legend(fontsize=7, ncol=2)
        ax[1].plot(x, [r["lr"] for r in steps], color="tab:purple")
        ax[1].set_title("learning rate")
        ax[1].set_xlabel("step")
        for k, style in (("val_loss", "o-"), ("val_loss_slow", "s--")):
            pts = [(r["epoch"], r[k]) for r in epochs if k in r]
            if pts:
                ax[2].plot(*zip(*pts), style, label=k.replace("_", " "))
        ax[2].set_title("validation loss (the checkpoint pick)")
        ax[2].set_xlabel("epoch")
        ax[2].xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
        if any("val_loss" in r for r in epochs):
            ax[2].legend(fontsize=8)
        fig.tight_layout()
        tmp = os.path.join(self.out, "curves.tmp.png")
        fig.savefig(tmp, dpi=90)
        plt.close(fig)
        os.replace(tmp, os.path.join(self.out, "curves.png"))

    def close(self):
        self.tb.close()


def read_jsonl(path):
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]
