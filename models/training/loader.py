"""Batches for training: which frames each process takes at each step, and the workers that
make them.

The order of an epoch is a seeded permutation; global batch b is its frames b·B … b·B + B − 1,
and process r of N takes the r-th N-th of it (B must divide by N). Every frame's flip and
augmentation are drawn from a generator seeded by (seed, epoch, place in the epoch), never by
which process or worker makes it, so:
- one process and N processes see the same global batches, with the same pixels;
- a run resumed at step k of an epoch makes steps k, k+1, … exactly as an unbroken run does.
With one process per GPU and a global batch fixed by --batch, the learning rate needs no
scaling when the number of processes changes (the rule: keep --batch and --lr as they are).
"""

import numpy as np
import torch
from torch.utils.data import DataLoader, Sampler

import zoom as zoom_aug



def epoch_order(seed, epoch, n):
    return np.random.default_rng(seed * 1000 + epoch).permutation(n)


class GlobalBatchSampler(Sampler):
    """Yields this process's share of each global batch of one epoch, from step `start`: lists
    of (place in the epoch, frame index)."""

    def __init__(self, n, batch, seed, epoch, rank=0, world=1, start=0, steps=None):
        if batch % world:
            raise SystemExit(f"--batch {batch} does not divide among {world} processes")
        self.order, self.batch, self.rank, self.world = epoch_order(seed, epoch, n), batch, rank, world
        self.steps = n // batch if steps is None else steps
        self.start = start

    def __len__(self):
        return max(self.steps - self.start, 0)

    def __iter__(self):
        local = self.batch // self.world
        for b in range(self.start, self.steps):
            first = b * self.batch + self.rank * local
            yield [(p, int(self.order[p])) for p in range(first, first + local)]


class Frames(torch.utils.data.Dataset):
    """One training frame: flipped with p = ½, zoomed with p = zoom[0] up to zoom[1] (zoom.py)
    and (with `augment`) augmented, from the generator of its place in the epoch."""

    def __init__(self, ds, seed, epoch, augment, zoom=(0.0, 1.0)):
        self.ds, self.seed, self.epoch, self.augment, self.zoom = ds, seed, epoch, augment, zoom

    def __len__(self):
        return len(self.ds)

    def __getitem__(self, key):
        place, i = key
        rng = np.random.default_rng([self.seed, self.epoch, place])
        flip = bool(rng.random() < 0.5)
        zm = zoom_aug.draw(rng, *self.zoom)
        x, t = self.ds.batch(np.array([i]), [flip], rng if self.augment else None, [zm])
        return x[0], {r: v[0] for r, v in t.items()}


def collate(items):
    x = torch.from_numpy(np.stack([x for x, _ in items]))
    reps = items[0][1].keys()
    return x, {r: [t[r] for _, t in items] for r in reps}


def loader(ds, batch, seed, epoch, augment, rank, world, start, workers, steps=None, pin=False, zoom=(0.0, 1.0)):
    sampler = GlobalBatchSampler(len(ds), batch, seed, epoch, rank, world, start, steps)
    return DataLoader(Frames(ds, seed, epoch, augment, zoom), batch_sampler=sampler, collate_fn=collate,
                      num_workers=workers, pin_memory=pin, persistent_workers=False,
                      prefetch_factor=4 if workers else None)
