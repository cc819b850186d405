#!/usr/bin/env python3
"""Horizontal-flip augmentation: a flipped target decodes to the mirrored shape, for every
representation (numpy only, so CI runs it without PyTorch: tests/training_targets.rs).

    .venv/bin/python models/training/test_targets.py

Each target row is decoded with the contract's rules (models/README.md: θ turns from +x toward
+y; ray k at 2πk/R), the original outline is mirrored (x → W − x), and the two outlines must be
the same set of points (the order of vertices may differ). Also: flipping twice is the identity.
"""

import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from data import axis_angle_over_pi, flip_rows  # noqa: E402

W = 272.0


def outline(rep, row):
    """Vertices of the decoded shape (ellipses sampled at 64 points)."""
    _, cx, cy, w, h = row[:5]
    if rep == "box":
        return np.array([[cx - w / 2, cy - h / 2], [cx + w / 2, cy - h / 2], [cx + w / 2, cy + h / 2], [cx - w / 2, cy + h / 2]])
    if rep in ("oriented_box", "ellipse"):
        t = math.pi * row[5]
        u, v = np.array([math.cos(t), math.sin(t)]), np.array([-math.sin(t), math.cos(t)])
        if rep == "oriented_box":
            return np.array([[cx, cy] + su * w / 2 * u + sv * h / 2 * v for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
        phi = np.linspace(0, 2 * math.pi, 64, endpoint=False)
        return np.array([cx, cy]) + np.outer(np.cos(phi) * w / 2, u) + np.outer(np.sin(phi) * h / 2, v)
    rays = len(row) - 5
    ang = 2 * math.pi * np.arange(rays) / rays
    return np.stack([cx + row[5:] * np.cos(ang), cy + row[5:] * np.sin(ang)], 1)


def same_points(a, b, tol=1e-4):
    """Every point of a has a point of b within tol, and back."""
    d = np.linalg.norm(a[:, None] - b[None], axis=2)
    return d.min(1).max() < tol and d.min(0).max() < tol


def main():
    rng = np.random.default_rng(7)
    checked = 0
    for rep in ("box", "oriented_box", "ellipse", "polygon24", "polygon12"):
        for _ in range(200):
            row = [float(rng.integers(0, 2)), rng.uniform(0, W), rng.uniform(0, 144), rng.uniform(1, 80), rng.uniform(1, 80)]
            if rep in ("oriented_box", "ellipse"):
                row.append(float(axis_angle_over_pi(rng.uniform(-1, 1))))
            elif rep.startswith("polygon"):
                row += list(rng.uniform(0.5, 40, int(rep[7:])))
            rows = np.array([row], np.float64)
            flipped = flip_rows(rep, rows, W)
            mirrored = outline(rep, rows[0]) * [-1, 1] + [W, 0]
            got = outline(rep, flipped[0])
            assert same_points(got, mirrored), f"{rep}: flipped {flipped[0]} does not decode to the mirror of {rows[0]}"
            if rep in ("oriented_box", "ellipse"):
                assert -0.5 <= flipped[0, 5] < 0.5, f"{rep}: flipped angle {flipped[0, 5]} outside [-1/2, 1/2)"
            back = flip_rows(rep, flipped, W)
            assert np.allclose(back, rows), f"{rep}: flipping twice changed {rows[0]} to {back[0]}"
            checked += 1
    # The ray permutation is not the identity: ray 0 (right) becomes ray R/2 (left).
    row = np.array([[0, 100, 50, 10, 10] + [1.0] + [2.0] * 23])
    assert flip_rows("polygon24", row, W)[0, 5 + 12] == 1.0
    print(f"{checked} flipped targets decode to their mirrored shapes")


if __name__ == "__main__":
    main()
