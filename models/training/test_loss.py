#!/usr/bin/env python3
"""The loss's own tests (PyTorch only: no dataset, no fisheyedet binary), beside test_training.py:

- an ignored target is no positive and no negative; near_ignore spares the anchors around an
  object and nothing else;
- --pedestrian-weight weighs a pedestrian's positive only; --obj-focal weighs each anchor's
  objectness by its error; --multi-anchor adds the anchors that fit as positives.

Run with `models/training/test.sh` (or `python -m unittest test_loss` here).
"""

import math
import os
import sys
import unittest

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))


# YOLOv3's anchors at 416 px, and all-zero polygon24 heads (2 classes) at 256×128, for the loss tests.
YOLOV3_ANCHORS = [[[10, 13], [16, 30], [33, 23]], [[30, 61], [62, 45], [59, 119]], [[116, 90], [156, 198], [373, 326]]]


LOSS_REST = (YOLOV3_ANCHORS, [8, 16, 32], 2, (256, 128))  # anchors, strides, classes, size


def zero_heads():
    return [torch.zeros(1, 3 * (5 + 2 + 24), 128 // st, 256 // st) for st in (8, 16, 32)]


def one_pedestrian():
    """One image's targets: a 10×12 pedestrian centred at (101, 61), every ray 5 px."""
    return [np.array([[1.0, 101.0, 61.0, 10.0, 12.0] + [5.0] * 24], np.float32)]


class Loss(unittest.TestCase):
    def test_an_ignored_target_is_no_positive_and_no_negative(self):
        # Zero heads (every objectness 0.5, BCE ln 2 each) at 256×128: one ignored 3×3 target
        # removes the nine anchors of its centre cells (3 per scale) from L_obj and adds nothing
        # else; the same target as a pedestrian is a positive (L_xy, L_cls > 0).
        sys.path.insert(0, HERE)
        from data import IGNORED
        from loss import rep_loss

        anchors = YOLOV3_ANCHORS
        heads = zero_heads()
        row = [101.0, 61.0, 3.0, 3.0] + [1.5] * 24
        args = ("polygon24", heads)
        rest = (anchors, [8, 16, 32], 2, (256, 128))
        _, none = rep_loss(*args, [np.zeros((0, 29), np.float32)], *rest)
        _, ignored = rep_loss(*args, [np.array([[IGNORED] + row], np.float32)], *rest)
        _, person = rep_loss(*args, [np.array([[1.0] + row], np.float32)], *rest)
        self.assertAlmostEqual(float(none["obj"] - ignored["obj"]), 9 * math.log(2), delta=1e-3)  # float32 sums of ~2700 terms
        for k in ("xy", "wh", "cls", "extra"):
            self.assertEqual(float(ignored[k]), 0.0, k)
        self.assertGreater(float(person["cls"]), 0.0)
        self.assertGreater(float(person["xy"]), 0.0)

    def test_near_ignore_spares_the_anchors_around_an_object(self):
        # A 10×12 pedestrian at (101, 61), 256×128 input, zero heads: its shape overlaps two
        # stride-8 anchors (10×13 and 16×30) by IoU > 0.2 and none of the others, so near_ignore
        # takes at most 2 × 9 − 1 anchors (the positive stays) out of L_obj, fewer where the
        # decoded-box rule already ignores them; everything else is unchanged.
        sys.path.insert(0, HERE)
        from loss import rep_loss

        anchors = YOLOV3_ANCHORS
        heads = zero_heads()
        t = [np.array([[1.0, 101.0, 61.0, 10.0, 12.0] + [5.0] * 24], np.float32)]
        rest = (anchors, [8, 16, 32], 2, (256, 128))
        _, plain = rep_loss("polygon24", heads, t, *rest)
        _, near = rep_loss("polygon24", heads, t, *rest, near_ignore=True)
        spared = float(plain["obj"] - near["obj"]) / math.log(2)
        self.assertAlmostEqual(spared, round(spared), delta=1e-3)
        self.assertTrue(8 <= round(spared) <= 17, spared)
        for k in ("xy", "wh", "cls", "extra"):
            self.assertEqual(float(plain[k]), float(near[k]), k)

    def test_pedestrian_weight_weighs_a_pedestrians_positive_only(self):
        # Zero heads: a positive's BCE is ln 2 in L_obj, its class CE ln 2 (two classes); with
        # pedestrian_weight 3 a pedestrian's two terms count three times, a vehicle's once, and
        # the negatives and the shape terms are unchanged.
        sys.path.insert(0, HERE)
        from loss import rep_loss

        anchors = YOLOV3_ANCHORS
        heads = zero_heads()
        rest = (anchors, [8, 16, 32], 2, (256, 128))
        for cls, factor in ((1.0, 3.0), (0.0, 1.0)):
            t = [np.array([[cls, 101.0, 61.0, 10.0, 12.0] + [5.0] * 24], np.float32)]
            _, plain = rep_loss("polygon24", heads, t, *rest)
            _, heavy = rep_loss("polygon24", heads, t, *rest, pedestrian_weight=3.0)
            self.assertAlmostEqual(float(heavy["obj"] - plain["obj"]), (factor - 1) * math.log(2), delta=1e-3)
            self.assertAlmostEqual(float(heavy["cls"]), factor * math.log(2), delta=1e-5)
            for k in ("xy", "wh", "extra"):
                self.assertEqual(float(plain[k]), float(heavy[k]), k)

    def test_obj_focal_weighs_each_anchor_by_its_error(self):
        # Zero heads give every anchor p = 0.5, so focal γ = 2 multiplies each BCE by 0.25;
        # an anchor that says a confident "no object" (logit −6, p_t 0.9975) keeps 6e-6 of its
        # term, a confident wrong one (logit +6 with no object) 0.995. Nothing but L_obj moves.
        sys.path.insert(0, HERE)
        from loss import rep_loss

        heads, rest, t = zero_heads(), LOSS_REST, one_pedestrian()
        _, plain = rep_loss("polygon24", heads, t, *rest)
        _, focal = rep_loss("polygon24", heads, t, *rest, obj_focal=2.0)
        self.assertAlmostEqual(float(focal["obj"]), 0.25 * float(plain["obj"]), delta=1e-4 * float(plain["obj"]))
        for k in plain:
            if k != "obj":
                self.assertEqual(float(plain[k]), float(focal[k]), k)
        empty = [np.zeros((0, 29), np.float32)]
        for logit, share in [(-6.0, 6.1e-6), (6.0, 0.9951)]:
            h = [x.clone() for x in heads]
            for x in h:
                x.view(1, 3, 31, *x.shape[-2:])[:, :, 4] = logit
            _, b = rep_loss("polygon24", h, empty, *rest)
            _, f = rep_loss("polygon24", h, empty, *rest, obj_focal=2.0)
            self.assertAlmostEqual(float(f["obj"]) / float(b["obj"]), share, delta=share * 0.02, msg=str(logit))

    def test_multi_anchor_adds_the_anchors_that_fit_as_positives(self):
        # A 10×12 pedestrian, zero heads: its shape overlaps the 10×13 anchor by IoU 0.92 (its
        # best), the 16×30 by 0.25 and no other above 0.16; multi_anchor 0.2 makes the 16×30 at
        # its stride-8 cell a second positive (class CE ln 2 each, so L_cls doubles), 0.3 adds
        # none. An anchor that is another object's best stays that object's.
        sys.path.insert(0, HERE)
        from loss import rep_loss

        heads, rest, t = zero_heads(), LOSS_REST, one_pedestrian()
        _, one = rep_loss("polygon24", heads, t, *rest)
        _, two = rep_loss("polygon24", heads, t, *rest, multi_anchor=0.2)
        _, same = rep_loss("polygon24", heads, t, *rest, multi_anchor=0.3)
        self.assertAlmostEqual(float(one["cls"]), math.log(2), delta=1e-5)
        self.assertAlmostEqual(float(two["cls"]), 2 * math.log(2), delta=1e-5)
        self.assertGreater(float(two["wh"]), float(one["wh"]))
        for k in one:
            self.assertEqual(float(one[k]), float(same[k]), k)
        # A vehicle of 16×30 in the same cell has the 16×30 anchor as its best: it stays the
        # vehicle's (whose shape it decodes exactly from zero heads, so it adds no L_wh), and
        # L_wh grows by just the vehicle's own extra positives, 33×23 (stride 8, IoU 0.42) and
        # 30×61 (stride 16, 0.26); had the pedestrian taken it, L_wh would grow by 0.17 more.
        both = [np.array([[1.0, 101.0, 61.0, 10.0, 12.0] + [5.0] * 24, [0.0, 102.0, 62.0, 16.0, 30.0] + [9.0] * 24], np.float32)]
        _, plain = rep_loss("polygon24", heads, both, *rest)
        _, multi = rep_loss("polygon24", heads, both, *rest, multi_anchor=0.2)

        def wh_term(aw, ah, w, h):
            return 5.0 * ((math.sqrt(aw / 256) - math.sqrt(w / 256)) ** 2 + (math.sqrt(ah / 128) - math.sqrt(h / 128)) ** 2)

        extra = wh_term(33, 23, 16, 30) + wh_term(30, 61, 16, 30)
        self.assertAlmostEqual(float(multi["wh"] - plain["wh"]), extra, delta=1e-5)
        self.assertAlmostEqual(float(multi["cls"]), 4 * math.log(2), delta=1e-5)


if __name__ == "__main__":
    unittest.main()
