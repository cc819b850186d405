"""Zoom augmentation (issue 23): a frame now and then shows a window of itself, cut from the
source image and scaled up to the input, so the network sees more large, near objects than the
scenes hold. On the street world (seed 4243, 1280×966) a pedestrian 96–256 pixels tall (25–68
input pixels) was found by the street polygon graph 0.35–0.51 of the time, against 0.59–0.79
for vehicles of those heights; the 4000 street training frames hold 2288 pedestrians at least
24 input pixels tall.

The window is placed around one of the frame's pedestrians (one of its objects where it shows no
pedestrian) at a random place in the window, so that it holds what the zoom is for rather than
the road or the ego car's bonnet; a frame with no objects gets a window anywhere.

The window keeps the input's aspect, so every length scales by one factor z and every angle
stays: a target's centre moves to (c − o)·z, its sizes (w, h, sides, axes, radii) are times z.
The window is cut from the source JPEG (640×483 in the training sets), not the cached input
frame, so a zoom up to 640 / 352 ≈ 1.8 adds no upsampling blur. Objects are judged by their
bounding boxes: one cut by the window's edge (its box more than SLACK input pixels past it, once
zoomed) would have a target shape that is not what the pixels show, so it becomes an ignored
target (neither positive nor negative, data.IGNORED); one wholly outside is dropped.
"""

import numpy as np
from PIL import Image

from reps import rep_kind

SLACK = 1.0  # input pixels a zoomed object's box may pass the frame's edge by and stay a target


def draw(rng, p, zmax):
    """(z, u, v, pick) or None: with probability p a zoom z uniform in 1..zmax, where in the
    window its object lands (u, v in 0..1 of the window's width and height) and which object
    (pick in 0..1 over the candidates); `place` turns it into a window."""
    if p <= 0 or rng.random() >= p:
        return None
    return float(rng.uniform(1.0, zmax)), float(rng.random()), float(rng.random()), float(rng.random())


def place(zoom, boxes, classes, prefer, width, height):
    """The window (z, x0, y0) of a drawn zoom on a frame whose objects have these boxes [G, 4]
    (x1, y1, x2, y2, input pixels) and classes [G]: the box centre of the picked object of class
    `prefer` (else of any class) at (u, v) of the window, the window kept inside the frame."""
    z, u, v, pick = zoom
    w, h = width / z, height / z
    cand = np.nonzero(classes == prefer)[0]
    if len(cand) == 0:
        cand = np.nonzero(classes >= 0)[0]
    if len(cand):
        b = boxes[cand[min(int(pick * len(cand)), len(cand) - 1)]]
        x0, y0 = (b[0] + b[2]) / 2 - u * w, (b[1] + b[3]) / 2 - v * h
    else:
        x0, y0 = u * (width - w), v * (height - h)
    return z, float(np.clip(x0, 0, width - w)), float(np.clip(y0, 0, height - h))


def window(win, width, height):
    """The window (x0, y0, x1, y1) in input pixels of a placed zoom (z, x0, y0)."""
    z, x0, y0 = win
    return x0, y0, x0 + width / z, y0 + height / z


def image(path, win, width, height):
    """The window of the source image at `path`, resized to width × height (uint8 [H, W, 3]).
    The input frame is the source stretched to width × height, so the window in source pixels is
    the input window times the source's size over the input's."""
    x0, y0, x1, y1 = window(win, width, height)
    with Image.open(path) as im:
        sx, sy = im.width / width, im.height / height
        box = (x0 * sx, y0 * sy, x1 * sx, y1 * sy)
        return np.asarray(im.convert("RGB").resize((width, height), Image.BILINEAR, box=box))


def rows(rep, targets, boxes, win, width, height, ignored):
    """The targets of the zoomed frame: `targets` [G, 5 + K] rows of `rep`, `boxes` [G, 4] their
    instances' bounding boxes (x1, y1, x2, y2) in input pixels; `ignored` the class value of a
    target that is neither positive nor negative."""
    kind, _ = rep_kind(rep)
    if len(targets) == 0:
        return targets
    z, x0, y0 = win
    b = (boxes - np.array([x0, y0, x0, y0], np.float32)) * z
    overlaps = (b[:, 2] > 0) & (b[:, 0] < width) & (b[:, 3] > 0) & (b[:, 1] < height)
    inside = (b[:, 0] >= -SLACK) & (b[:, 1] >= -SLACK) & (b[:, 2] <= width + SLACK) & (b[:, 3] <= height + SLACK)
    out = targets.copy()
    out[:, 1] = (targets[:, 1] - x0) * z
    out[:, 2] = (targets[:, 2] - y0) * z
    out[:, 3:5] = targets[:, 3:5] * z
    if kind == "polygon":
        out[:, 5:] = targets[:, 5:] * z
    out[~inside, 0] = ignored
    return out[overlaps]
