#!/usr/bin/env python3
"""The trainer's own tests (PyTorch is a 2.9 GB download, so these are not in CI): run them with
`models/training/test.sh`, which builds fisheyedet and installs .venv-train first.

- two processes (torchrun, gloo) give the weights of one process with the same global batch;
- a run killed (SIGKILL) mid-epoch and resumed gives the weights of one never killed, and one
  stopped by SIGTERM saves, exits 143 and resumes the same way;
- bf16 autocast runs on the CPU; CUDA is used only when PyTorch sees it, and asking for it
  without one is refused with a message;
- --train-only shape trains only the rays: the rest still gives the box graph it came from;
  --train-only head leaves the encoder and decoder as loaded;
- an int8 graph dequantised (dequantize.py) is a graph training can start from;
- --min-area ignores the smallest instances (the loss's own tests are test_loss.py);
- a zoomed frame's targets are where its instance masks, cut by the same window, draw the objects;
- hard-negative mining keeps exactly the frames a graph fires on, as a dataset train.py reads;
- the curves are drawn (a PNG that opens and is not blank) and TensorBoard events written;
- scripts/train-woodscape.sh runs end to end on a small WoodScape-layout set and the graph it
  serves answers /v1 and /v2.
"""

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import unittest

import numpy as np
import torch
from PIL import Image

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.normpath(os.path.join(HERE, "..", ".."))
PY = sys.executable
TORCHRUN = os.path.join(os.path.dirname(PY), "torchrun")
BIN = os.environ.get("FISHEYEDET_BIN", os.path.join(ROOT, "target", "debug", "fisheyedet"))
TMP = tempfile.mkdtemp(prefix="fisheyedet-train-")
DATA = os.path.join(TMP, "data")
# Two weights are "the same" within this: float sums in another order (measured 3e-8 after
# three steps; weights are up to ~5).
TOLERANCE = 1e-5


def setUpModule():
    subprocess.run([BIN, "synth", "--out", DATA, "--scenes", "4", "--seed", "11", "--width", "320", "--height", "241"],
                   check=True, capture_output=True)


def train(out, *extra, env=None, torchrun=0, check=True):
    args = ["--data", DATA, "--out", out, "--reps", "polygon24", "--batch", "4", "--seed", "5", "--log-every", "1", *extra]
    cmd = ([TORCHRUN, "--standalone", f"--nproc_per_node={torchrun}"] if torchrun else [PY]) + [os.path.join(HERE, "train.py"), *args]
    p = subprocess.run(cmd, cwd=HERE, capture_output=True, text=True, env={**os.environ, **(env or {})}, timeout=900)
    if check and p.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)}: exit {p.returncode}\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    return p


def weights(out, key="fast_model"):
    return torch.load(os.path.join(out, "last.pt"), weights_only=False)[key]


def max_diff(a, b):
    return max(float((a[k].float() - b[k].float()).abs().max()) for k in a)


def count_lines(path):
    with open(path) as f:
        return sum(1 for _ in f)


def epochs(out):
    with open(os.path.join(out, "log.jsonl")) as f:
        rows = [json.loads(line) for line in f]
    for r in rows:
        r.pop("seconds")
        r.pop("step_s_median")
    return rows


class Distributed(unittest.TestCase):
    def test_two_processes_give_the_weights_of_one(self):
        # Fine-tuned from the bundled graph with its BatchNorm statistics frozen (on the CPU each
        # process would otherwise keep its own): the only difference left is the order of float sums.
        common = ["--init-onnx", os.path.join(ROOT, "models", "polygon24.onnx"), "--init-bn", "frozen", "--epochs", "1",
                  "--max-steps", "3", "--augment", "--checkpoint-every", "0"]
        one, two = os.path.join(TMP, "one"), os.path.join(TMP, "two")
        train(one, *common, "--threads", "2")
        p = train(two, *common, "--threads", "1", torchrun=2)
        self.assertIn("2 process(es)", p.stdout)
        a, b = weights(one), weights(two)
        self.assertLessEqual(max_diff(a, b), TOLERANCE)
        # And training moved the weights far more than that.
        start = torch.load(os.path.join(one, "last.pt"), weights_only=False)["model"]
        self.assertGreater(max_diff(a, start), 100 * TOLERANCE)
        self.assertEqual(epochs(one), epochs(two))
        # Only rank 0 wrote: one line per epoch.
        self.assertEqual(len(epochs(two)), 1)


class RecalibratedBatchNorm(unittest.TestCase):
    def test_eval_mode_keeps_the_graph_and_train_mode_normalises(self):
        sys.path.insert(0, HERE)
        from model import FisheyeDetNet, SingleRepresentation
        from onnx_init import load_onnx, recalibrate_batchnorm, runtime_diff

        graph = os.path.join(ROOT, "models", "polygon24.onnx")
        net = FisheyeDetNet(["polygon24"], classes=2, width=0.3125)
        single = SingleRepresentation(net, "polygon24")
        meta = load_onnx(single, graph)
        rng = np.random.default_rng(5)
        h, w = meta["input"]["height"], meta["input"]["width"]
        # Frames unlike the seeded noise load_onnx checks with: smooth, offset images.
        frames = [(rng.standard_normal((8, 3, 1, 1)) + 0.3 * rng.standard_normal((8, 3, h, w))).astype(np.float32)
                  for _ in range(2)]
        self.assertEqual(recalibrate_batchnorm(single, graph, meta, frames), 40)
        bn = [m for m in single.modules() if isinstance(m, torch.nn.BatchNorm2d)]
        # The statistics moved away from load_onnx's identity map (μ = 0, σ² = 1 − ε) ...
        self.assertGreater(max(float(m.running_mean.abs().max()) for m in bn), 0.1)
        self.assertGreater(max(float((m.running_var - 1).abs().max()) for m in bn), 0.1)
        # ... and eval mode still gives ONNX Runtime's heads on other frames.
        self.assertLess(runtime_diff(single, graph, frames[1][:2] * 0.5), 1e-4)
        # In train mode a BatchNorm normalises by its batch: its output has the channel mean β
        # (cloned in the hook: the ReLU after it works in place).
        single.train()
        seen = {}
        hook = bn[0].register_forward_hook(lambda m, i, o: seen.update(out=o.detach().clone()))
        with torch.no_grad():
            single(torch.from_numpy(frames[0]))
        hook.remove()
        means = seen["out"].mean((0, 2, 3))
        self.assertLess(float((means - bn[0].bias.detach()).abs().max()), 1e-3)

    def test_a_polygon_network_starts_from_a_box_graph_detection_channels(self):
        # models/box.onnx into a polygon24 network: encoder, decoder and each anchor's xy, wh,
        # objectness and class channels give ONNX Runtime's; the 24 ray channels keep their
        # initialisation (normal, std 0.01; bias 0).
        sys.path.insert(0, HERE)
        from model import FisheyeDetNet, SingleRepresentation
        from onnx_init import load_onnx, runtime_diff

        graph = os.path.join(ROOT, "models", "box.onnx")
        single = SingleRepresentation(FisheyeDetNet(["polygon24"], classes=2, width=0.3125), "polygon24")
        meta = load_onnx(single, graph)
        self.assertEqual(meta["representation"], "box")
        x = np.random.default_rng(7).standard_normal((2, 3, meta["input"]["height"], meta["input"]["width"])).astype(np.float32)
        self.assertLess(runtime_diff(single, graph, x, (31, 7, 7)), 1e-4)
        for head in single.block.heads:
            out = head[-1]
            rays = out.bias.detach().view(3, 31)[:, 7:]
            self.assertEqual(float(rays.abs().max()), 0.0)
            self.assertLess(float(out.weight.detach().view(3, 31, -1)[:, 7:].std()), 0.02)
        # The same network from a polygon graph is refused nothing and loads every channel.
        load_onnx(single, os.path.join(ROOT, "models", "polygon24.onnx"))

    def test_a_larger_training_input_recalibrates(self):
        # --input 544x384 from the 352×256 graph: statistics from frames at the training size, the
        # check against ONNX Runtime at the graph's size (its input is fixed at 352×256).
        sys.path.insert(0, HERE)
        from model import FisheyeDetNet, SingleRepresentation
        from onnx_init import load_onnx, recalibrate_batchnorm

        graph = os.path.join(ROOT, "models", "polygon24.onnx")
        single = SingleRepresentation(FisheyeDetNet(["polygon24"], classes=2, width=0.3125), "polygon24")
        meta = load_onnx(single, graph)
        self.assertEqual((meta["input"]["width"], meta["input"]["height"]), (352, 256))
        frames = [np.random.default_rng(6).standard_normal((4, 3, 384, 544)).astype(np.float32)]
        self.assertEqual(recalibrate_batchnorm(single, graph, meta, frames), 40)

    def test_another_aspect_trains_with_anchors_stretched_per_axis(self):
        # --input 544x288 (the paper's) from the 352×256 graph: two steps run and the anchors
        # grow by 544/352 across and 288/256 down, as the frames are stretched.
        import onnx

        graph = os.path.join(ROOT, "models", "polygon24.onnx")
        out = os.path.join(TMP, "aspect")
        train(out, "--init-onnx", graph, "--input", "544x288", "--epochs", "1", "--max-steps", "2")
        meta = json.loads(next(p.value for p in onnx.load(graph).metadata_props if p.key == "fisheyedet"))
        with open(os.path.join(out, "anchors.json")) as f:
            got = json.load(f)["polygon24"]
        want = [[[round(a * 544 / 352, 2), round(b * 288 / 256, 2)] for a, b in s] for s in meta["anchors"]]
        self.assertEqual(got, want)
        self.assertNotEqual(got, meta["anchors"])
        self.assertEqual(torch.load(os.path.join(out, "last.pt"), weights_only=False)["input"], [544, 288])


class ShapeOnly(unittest.TestCase):
    def test_only_the_shape_channels_train(self):
        # A polygon network from the bundled box graph, its rays from the bundled polygon graph
        # (--shape-onnx), two steps of --train-only shape: the encoder, decoder, objectness and
        # classes still give the box graph's heads under ONNX Runtime (BatchNorms included),
        # while the rays moved away from the polygon graph's.
        sys.path.insert(0, HERE)
        from model import FisheyeDetNet, SingleRepresentation
        from onnx_init import _graph_convs, output_convs, runtime_diff

        box, poly = (os.path.join(ROOT, "models", f"{m}.onnx") for m in ("box", "polygon24"))
        out = os.path.join(TMP, "shape-only")
        train(out, "--init-onnx", box, "--shape-onnx", poly, "--train-only", "shape", "--input", "352x256",
              "--epochs", "1", "--max-steps", "2", "--lr", "1e-2")
        ck = torch.load(os.path.join(out, "last.pt"), weights_only=False)
        net = FisheyeDetNet(["polygon24"], classes=2, width=0.3125)
        net.load_state_dict(ck["fast_model"])
        single = SingleRepresentation(net, "polygon24")
        x = np.random.default_rng(8).standard_normal((2, 3, 256, 352)).astype(np.float32)
        self.assertLess(runtime_diff(single, box, x, (31, 7, 7)), 1e-4)
        convs, _ = _graph_convs(poly)
        moved = [float((conv.weight.detach().view(3, 31, -1)[:, 7:] - torch.from_numpy(np.array(convs[name][0])).view(3, 31, -1)[:, 7:])
                       .abs().max()) for name, conv in output_convs(single)]
        self.assertEqual(len(moved), 3)
        self.assertGreater(min(moved), 1e-4)
        # Without --train-only the same two steps move the detection channels too.
        out = os.path.join(TMP, "shape-all")
        train(out, "--init-onnx", box, "--shape-onnx", poly, "--input", "352x256", "--epochs", "1", "--max-steps", "2",
              "--lr", "1e-2")
        net.load_state_dict(torch.load(os.path.join(out, "last.pt"), weights_only=False)["fast_model"])
        self.assertGreater(runtime_diff(single, box, x, (31, 7, 7)), 1e-3)

    def test_head_only_keeps_the_encoder_and_decoder(self):
        sys.path.insert(0, HERE)
        from onnx_init import load_onnx
        from model import FisheyeDetNet, SingleRepresentation

        poly = os.path.join(ROOT, "models", "polygon24.onnx")
        out = os.path.join(TMP, "head-only")
        train(out, "--init-onnx", poly, "--train-only", "head", "--input", "352x256", "--epochs", "1", "--max-steps", "2",
              "--lr", "1e-2")
        got = weights(out)
        net = FisheyeDetNet(["polygon24"], classes=2, width=0.3125)
        load_onnx(SingleRepresentation(net, "polygon24"), poly)
        want = net.state_dict()
        # Conv weights are as loaded (the BatchNorms were recalibrated: their buffers differ from
        # load_onnx's identity, but training in eval mode did not move them either way).
        convs = [k for k in want if k.endswith(".weight") and want[k].dim() == 4]
        trunk = [k for k in convs if k.startswith(("encoder.", "decoder."))]
        head = [k for k in convs if k.startswith("blocks.")]
        self.assertGreater(len(trunk), 20)
        self.assertEqual(max_diff({k: got[k] for k in trunk}, {k: want[k] for k in trunk}), 0.0)
        self.assertGreater(min(float((got[k] - want[k]).abs().max()) for k in head), 1e-5)

    def test_shape_channels_need_the_same_representation_and_anchors(self):
        sys.path.insert(0, HERE)
        from model import FisheyeDetNet, SingleRepresentation
        from onnx_init import load_shape_channels

        single = SingleRepresentation(FisheyeDetNet(["polygon24"], classes=2, width=0.3125), "polygon24")
        poly = os.path.join(ROOT, "models", "polygon24.onnx")
        with self.assertRaisesRegex(ValueError, "own representation"):
            load_shape_channels(single, os.path.join(ROOT, "models", "box.onnx"), [])
        with self.assertRaisesRegex(ValueError, "anchors"):
            load_shape_channels(single, poly, [[[1.0, 2.0]] * 3] * 3)


class Dequantized(unittest.TestCase):
    def test_the_int8_street_graph_becomes_an_fp32_graph_training_starts_from(self):
        # dequantize.py on the committed int8 graph: no quantisation left, and load_onnx's
        # check (PyTorch against ONNX Runtime within 1e-4) passes; without the ReLUs the
        # quantiser folded into uint8 clipping it fails by orders of magnitude.
        sys.path.insert(0, HERE)
        import onnx
        import onnxruntime as ort
        from dequantize import dequantize
        from model import FisheyeDetNet, SingleRepresentation
        from onnx_init import load_onnx

        int8 = os.path.join(ROOT, "models", "int8", "polygon24-int8.onnx")
        fp32 = os.path.join(TMP, "polygon24-dequantized.onnx")
        model = dequantize(onnx.load(int8))
        self.assertFalse({"QuantizeLinear", "DequantizeLinear"} & {n.op_type for n in model.graph.node})
        onnx.save(model, fp32)
        single = SingleRepresentation(FisheyeDetNet(["polygon24"], classes=2, width=0.3125), "polygon24")
        meta = load_onnx(single, fp32)
        self.assertEqual((meta["name"], meta["input"]["width"], meta["input"]["height"]), ("polygon24", 352, 256))
        # Its heads are the int8 graph's but for the activations' rounding: on a real frame,
        # normalised as the service does, they correlate (measured 0.9997 or more per scale).
        img = Image.open(os.path.join(ROOT, "tests", "fixtures", "synth_fv_1280x966.jpg")).convert("RGB")
        x = np.asarray(img.resize((352, 256), Image.BILINEAR), np.float32) / 255.0
        mean, std = np.array(meta["input"]["mean"], np.float32), np.array(meta["input"]["std"], np.float32)
        x = ((x - mean) / std).transpose(2, 0, 1)[None].astype(np.float32).copy()
        got = ort.InferenceSession(fp32, providers=["CPUExecutionProvider"]).run(None, {"images": x})
        want = ort.InferenceSession(int8, providers=["CPUExecutionProvider"]).run(None, {"images": x})
        for a, b in zip(got, want):
            self.assertGreater(float(np.corrcoef(a.ravel(), b.ravel())[0, 1]), 0.995)


class MinArea(unittest.TestCase):
    def test_min_area_ignores_the_smallest_instances(self):
        sys.path.insert(0, HERE)
        from data import IGNORED, Dataset

        every = np.concatenate([t for t in Dataset(DATA, ["box"], 272, 144).targets["box"] if len(t)])
        some = np.concatenate([t for t in Dataset(DATA, ["box"], 272, 144, min_area=12).targets["box"] if len(t)])
        self.assertEqual(len(every), len(some))
        self.assertFalse((every[:, 0] == IGNORED).any())
        small = some[:, 0] == IGNORED
        self.assertTrue(0 < small.sum() < len(some), f"{small.sum()} of {len(some)} ignored")
        # As many as the masks under 12 pixels once the 320×241 frames are stretched to 272×144.
        with open(os.path.join(DATA, "annotations.json")) as f:
            coco = json.load(f)
        scale = 272 * 144 / (320 * 241)
        self.assertEqual(int(small.sum()), sum(a["area"] * scale < 12 for a in coco["annotations"]))


class Zoom(unittest.TestCase):
    def test_a_zoomed_frame_has_the_targets_its_masks_draw(self):
        """The targets of a zoomed frame (zoom.py) are where the instance masks, cut and scaled
        by the same window, put the objects; objects the window cuts are ignored."""
        sys.path.insert(0, HERE)
        import zoom
        from data import IGNORED, PEDESTRIAN, Dataset

        ds = Dataset(DATA, ["box", "polygon24"], 272, 144)
        with open(os.path.join(DATA, "annotations.json")) as f:
            masks = {img["file_name"]: img["mask_file"] for img in json.load(f)["images"]}
        zm = (1.6, 0.3, 0.7, 0.5)
        tol = 1.5 * zm[0] + 1  # input pixels: nearest-neighbour resampling of the masks, zoomed
        kept = cut = 0
        for i, img in enumerate(ds.images):
            x, t = ds.batch(np.array([i]), [False], None, [zm])
            win = zoom.place(zm, ds.boxes[i], ds.targets["box"][i][:, 0], PEDESTRIAN, 272, 144)
            plain, _ = ds.batch(np.array([i]), [False])
            self.assertGreater(float(np.abs(x - plain).mean()), 0.01, "the zoomed frame differs")
            with Image.open(os.path.join(DATA, masks[img["file_name"]])) as m:
                x0, y0, x1, y1 = zoom.window(win, 272, 144)
                sx, sy = m.width / 272, m.height / 144
                ids = np.asarray(m.resize((272, 144), Image.NEAREST, box=(x0 * sx, y0 * sy, x1 * sx, y1 * sy)))
            drawn = []
            for k in np.unique(ids[ids > 0]):
                ys, xs = np.nonzero(ids == k)
                drawn.append((xs.min(), ys.min(), xs.max() + 1, ys.max() + 1))
            drawn = np.array(drawn, np.float32).reshape(-1, 4)
            box, poly = t["box"][0], t["polygon24"][0]
            self.assertEqual(len(box), len(poly))
            for b, p in zip(box, poly):
                if b[0] == IGNORED:
                    cut += 1
                    continue
                kept += 1
                edges = np.array([b[1] - b[3] / 2, b[2] - b[4] / 2, b[1] + b[3] / 2, b[2] + b[4] / 2])
                err = np.abs(drawn - edges).max(1).min() if len(drawn) else np.inf
                self.assertLess(err, tol, f"image {i}: target box {edges} not drawn by the masks {drawn}")
                k = np.arange(24)
                vx = p[1] + p[5:] * np.cos(2 * np.pi * k / 24)
                vy = p[2] + p[5:] * np.sin(2 * np.pi * k / 24)
                self.assertTrue((vx >= edges[0] - tol).all() and (vx <= edges[2] + tol).all()
                                and (vy >= edges[1] - tol).all() and (vy <= edges[3] + tol).all(), f"image {i}: polygon off its box")
        self.assertGreater(kept, 5)
        self.assertGreater(cut, 0)

    def test_without_zoom_the_batches_are_unchanged(self):
        # A frame made as Frames made it before --zoom existed (flip, then augmentation, from
        # the generator of its place): with the zoom off, drawing it consumes nothing, so the
        # pixels and targets are the same as then.
        sys.path.insert(0, HERE)
        from loader import Frames
        from data import Dataset

        ds = Dataset(DATA, ["polygon24"], 272, 144)
        rng = np.random.default_rng([3, 0, 5])
        flip = bool(rng.random() < 0.5)
        before, t = ds.batch(np.array([2]), [flip], rng)
        a = Frames(ds, 3, 0, True, (0.0, 1.8))[(5, 2)]
        c = Frames(ds, 3, 0, True, (1.0, 1.8))[(5, 2)]
        self.assertTrue(np.array_equal(a[0], before[0]))
        self.assertTrue(np.array_equal(a[1]["polygon24"], t["polygon24"][0]))
        self.assertFalse(np.array_equal(a[0], c[0]))


def distractors_and_predictions(neg, seed, preds, *eval_args):
    """Renders 3 object-free street scenes (12 frames, 320×241) into `neg` and writes the bundled
    polygon24's predictions on them to `preds` (`eval_args` go to `eval detections`)."""
    subprocess.run([BIN, "synth", "--out", neg, "--scenes", "3", "--seed", str(seed), "--width", "320", "--height", "241",
                    "--scenario", "distractors", "--style", "sunny,random"], check=True, capture_output=True)
    subprocess.run([BIN, "eval", "detections", "--data", neg, "--model", os.path.join(ROOT, "models", "polygon24.onnx"),
                    *eval_args, "--save-predictions", preds, "--json"], check=True, capture_output=True)


class HardNegatives(unittest.TestCase):
    def test_the_frames_a_graph_fires_on_become_a_dataset(self):
        sys.path.insert(0, HERE)
        from data import Dataset
        from mine_negatives import mine

        neg, preds, out = (os.path.join(TMP, n) for n in ("neg", "neg-preds.json", "hardneg"))
        # The bundled graph on street furniture: it fires at >= 0.5 on 2 of these 12 frames (seed
        # 12, where the graph bundled before 2026-12-21 night fired, now has none).
        distractors_and_predictions(neg, 14, preds)
        p = subprocess.run([PY, os.path.join(HERE, "mine_negatives.py"), "--data", neg, "--predictions", preds,
                            "--score", "0.5", "--out", out], check=True, capture_output=True, text=True)
        with open(preds) as f:
            hot = {d["image_id"] for d in json.load(f) if d["score"] >= 0.5}
        with open(os.path.join(out, "annotations.json")) as f:
            mined = json.load(f)
        self.assertEqual([i["id"] for i in mined["images"]], sorted(hot))
        self.assertTrue(0 < len(hot) <= 12, p.stdout)
        self.assertIn(f"{len(hot)} of 12 frames", p.stdout)
        ds = Dataset(out, ["polygon24"], 272, 144)
        self.assertEqual(len(ds), len(hot))
        self.assertTrue(all(len(t) == 0 for t in ds.targets["polygon24"]))
        self.assertGreater(float(ds.pixels.std()), 1.0)
        with open(os.path.join(DATA, "annotations.json")) as f:
            with self.assertRaisesRegex(ValueError, "object-free"):
                mine(json.load(f), [], 0.5)


class HardWindows(unittest.TestCase):
    def test_windows_around_the_tiled_false_alarms_become_a_dataset(self):
        sys.path.insert(0, HERE)
        from data import Dataset

        neg, preds, out = (os.path.join(TMP, n) for n in ("negw", "negw-preds.json", "hardwin"))
        distractors_and_predictions(neg, 13, preds, "--tiles", "2x2")
        z, score = 1.75, 0.05
        p = subprocess.run([PY, os.path.join(HERE, "mine_negatives.py"), "--data", neg, "--predictions", preds,
                            "--score", str(score), "--windows", str(z), "--per-frame", "2", "--out", out],
                           check=True, capture_output=True, text=True)
        with open(preds) as f:
            hot = [d for d in json.load(f) if d["score"] >= score]
        with open(os.path.join(neg, "annotations.json")) as f:
            src = {img["file_name"]: img for img in json.load(f)["images"]}
        with open(os.path.join(out, "annotations.json")) as f:
            mined = json.load(f)["images"]
        self.assertTrue(hot, "the graph raised nothing at this score: the test needs a false alarm")
        self.assertIn(f"{len(mined)} windows", p.stdout)
        frames_hot = {d["image_id"] for d in hot}
        self.assertEqual(len({m["window_of"] for m in mined}), len(frames_hot))
        for m in mined:
            img = src[m["window_of"]]
            x0, y0, x1, y1 = m["window"]
            # 1/z of the frame, its aspect, inside it
            self.assertAlmostEqual(x1 - x0, img["width"] / z, places=2)
            self.assertAlmostEqual(y1 - y0, img["height"] / z, places=2)
            self.assertTrue(x0 >= 0 and y0 >= 0 and x1 <= img["width"] + 1e-3 and y1 <= img["height"] + 1e-3)
            # around a false alarm of that frame
            centres = [(d["bbox"][0] + d["bbox"][2] / 2, d["bbox"][1] + d["bbox"][3] / 2)
                       for d in hot if d["image_id"] == img["id"]]
            self.assertTrue(any(x0 <= cx <= x1 and y0 <= cy <= y1 for cx, cy in centres))
            # its pixels are the source's there: shrunk back to the window's size, the written
            # JPEG is the source cut at the window (to within JPEG and filter error), and not the
            # source cut elsewhere
            with Image.open(os.path.join(out, m["file_name"])) as im:
                self.assertEqual(im.size, (img["width"], img["height"]))
                a, b = int(round(x0)), int(round(y0))
                w, h = int(img["width"] / z), int(img["height"] / z)
                small = np.asarray(im.convert("RGB").resize((w, h), Image.BILINEAR), np.float32)
            with Image.open(os.path.join(neg, img["file_name"])) as s:
                whole = np.asarray(s.convert("RGB"), np.float32)
            here = np.abs(small - whole[b:b + h, a:a + w]).mean()
            a2 = (a + w // 2) % (img["width"] - w)
            there = np.abs(small - whole[b:b + h, a2:a2 + w]).mean()
            self.assertLess(here, 6.0)
            self.assertGreater(there, 2 * here)
        ds = Dataset(out, ["polygon24"], 272, 144)
        self.assertEqual(len(ds), len(mined))
        self.assertTrue(all(len(t) == 0 for t in ds.targets["polygon24"]))


class Resume(unittest.TestCase):
    common = ["--epochs", "2", "--checkpoint-every", "2", "--augment"]

    def test_a_run_killed_mid_epoch_resumes_to_the_same_weights(self):
        whole, broken = os.path.join(TMP, "whole"), os.path.join(TMP, "broken")
        train(whole, *self.common)
        # 4 steps an epoch: killed at step 7 (after the checkpoint of step 6, mid-epoch 1).
        p = train(broken, *self.common, env={"FISHEYEDET_TRAIN_KILL_AT_STEP": "7"}, check=False)
        self.assertEqual(p.returncode, -signal.SIGKILL, p.stderr[-2000:])
        self.assertEqual(torch.load(os.path.join(broken, "last.pt"), weights_only=False)["next_step"], 2)
        p = train(broken, *self.common)
        self.assertIn("resumed at epoch 1, step 2", p.stdout)
        for key in ("fast_model", "model"):
            a, b = weights(whole, key), weights(broken, key)
            self.assertTrue(all(torch.equal(a[k], b[k]) for k in a), key)
        self.assertEqual(epochs(whole), epochs(broken))

    def test_sigterm_saves_and_the_run_resumes(self):
        out = os.path.join(TMP, "term")
        cmd = [PY, os.path.join(HERE, "train.py"), "--data", DATA, "--out", out, "--reps", "polygon24", "--batch", "4",
               "--seed", "5", "--log-every", "1", "--epochs", "40", "--checkpoint-every", "0"]
        p = subprocess.Popen(cmd, cwd=HERE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        steps = os.path.join(out, "steps.jsonl")
        deadline = time.time() + 300
        while not (os.path.exists(steps) and count_lines(steps) >= 6) and time.time() < deadline:
            time.sleep(0.2)
        p.send_signal(signal.SIGTERM)
        text = p.communicate(timeout=120)[0]
        self.assertEqual(p.returncode, 143, text[-2000:])
        self.assertIn("last.pt resumes", text)
        ck = torch.load(os.path.join(out, "last.pt"), weights_only=False)
        done = ck["epoch"] * 4 + ck.get("next_step", 4)
        self.assertGreaterEqual(done, 6)
        p = train(out, "--epochs", "40", "--checkpoint-every", "0", "--max-steps", str(done + 2))
        self.assertIn("resumed at epoch", p.stdout)
        with open(steps) as f:
            self.assertEqual(json.loads(f.readlines()[-1])["step"], done + 2)


class Devices(unittest.TestCase):
    def test_bf16_autocast_runs_on_the_cpu(self):
        out = os.path.join(TMP, "bf16")
        p = train(out, "--device", "cpu", "--amp", "bf16", "--epochs", "1", "--max-steps", "2")
        self.assertIn("mixed precision bfloat16", p.stdout)
        row = epochs(out)[0]
        self.assertTrue(all(np.isfinite(v) for v in row["train"].values()), row)

    def test_cuda_only_when_there(self):
        out = os.path.join(TMP, "auto")
        p = train(out, "--device", "auto", "--epochs", "1", "--max-steps", "1")
        want = "device cuda" if torch.cuda.is_available() else "device cpu"
        self.assertIn(want, p.stdout)
        if not torch.cuda.is_available():
            p = train(os.path.join(TMP, "cuda"), "--device", "cuda", "--epochs", "1", check=False)
            self.assertNotEqual(p.returncode, 0)
            self.assertIn("--device cuda: no CUDA device is visible", p.stderr)
            p = train(os.path.join(TMP, "fp16"), "--device", "cpu", "--amp", "fp16", "--epochs", "1", check=False)
            self.assertIn("--amp fp16 is for GPUs", p.stderr)


class Curves(unittest.TestCase):
    def test_curves_are_drawn_and_logged(self):
        out = os.path.join(TMP, "curves")
        train(out, "--val", DATA, "--epochs", "2")
        with Image.open(os.path.join(out, "curves.png")) as im:
            px = np.asarray(im.convert("L"), np.float32)
        self.assertGreater(im.size[0], 800)
        # Lines on a white page: many pixels far from white, but most white.
        self.assertGreater((px < 128).mean(), 0.002)
        self.assertGreater((px > 240).mean(), 0.5)
        self.assertTrue(any(f.startswith("events.out.tfevents") for f in os.listdir(os.path.join(out, "tb"))))
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
        ev = EventAccumulator(os.path.join(out, "tb"))
        ev.Reload()
        tags = ev.Tags()["scalars"]
        for t in ("train/loss", "train/lr", "train/polygon24.obj", "train/polygon24.extra", "val/val_loss"):
            self.assertIn(t, tags)
        self.assertEqual(len(ev.Scalars("train/loss")), 8)


class WoodScape(unittest.TestCase):
    def test_the_script_runs_end_to_end_and_serves(self):
        ws = os.path.join(TMP, "woodscape")
        subprocess.run([BIN, "export-woodscape", "--data", DATA, "--out", ws], check=True, capture_output=True)
        out = os.path.join(TMP, "ws-run")
        p = subprocess.run([os.path.join(ROOT, "scripts", "train-woodscape.sh"), ws, out, "--epochs", "1", "--batch", "4"],
                           cwd=ROOT, capture_output=True, text=True, timeout=1200,
                           env={**os.environ, "FISHEYEDET_BIN": BIN, "TRAIN_PYTHON": PY})
        self.assertEqual(p.returncode, 0, p.stdout[-3000:] + p.stderr[-3000:])
        for f in ("coco/annotations.json", "train/best.pt", "polygon24.onnx", "table2.json", "served.json"):
            self.assertTrue(os.path.exists(os.path.join(out, f)), f)
        with open(os.path.join(out, "served.json")) as f:
            served = json.load(f)
        self.assertEqual(served["v1_status"], 200)
        self.assertEqual(served["v2_status"], 200)
        self.assertIn("detections", served["v1"][0])
        with open(os.path.join(out, "table2.json")) as f:
            t2 = json.load(f)
        self.assertEqual(t2["representation"], "polygon24")
        self.assertGreater(t2["instances"], 50)
        self.assertIn("mean", t2["ap"]["rep_vs_instance"]["voc_all_point"])


if __name__ == "__main__":
    unittest.main(verbosity=2)
