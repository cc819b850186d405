"""int8 graphs from the fp32 ones: ONNX Runtime static quantisation (QDQ, int8 weights per
channel, uint8 activations), calibrated on synthetic frames that are neither the training set
(synth seed 1), the validation set (9001) nor the held-out set (4242).

    .venv/bin/python models/training/quantize.py --calib out/synth-calib --out models \
        models/box.onnx models/oriented_box.onnx models/ellipse.onnx models/polygon24.onnx

makes `models/NAME-int8.onnx` for each graph: the same inputs, outputs and `fisheyedet`
contract metadata (copied from the fp32 graph), so fisheyedet serves them as they are. The
calibration frames are resized with Pillow's BILINEAR and normalised with the contract's
mean/std, as the service does (decoding at full size: the calibration only sets value ranges).
Needs numpy, Pillow, onnx and onnxruntime (the test venv has them).
"""

import argparse
import glob
import json
import os

import numpy as np
import onnx
from onnxruntime.quantization import (
    CalibrationDataReader,
    CalibrationMethod,
    QuantFormat,
    QuantType,
    quantize_static,
)
from PIL import Image

METADATA_KEY = "fisheyedet"


def contract(model):
    for p in model.metadata_props:
        if p.key == METADATA_KEY:
            return json.loads(p.value)
    raise SystemExit(f"no '{METADATA_KEY}' metadata: not a fisheyedet graph")


def frames(calib_dir, spec, limit):
    inp = spec["input"]
    w, h = inp["width"], inp["height"]
    mean = np.array(inp["mean"], np.float32)
    std = np.array(inp["std"], np.float32)
    paths = sorted(glob.glob(os.path.join(calib_dir, "images", "*.jpg")))[:limit]
    if not paths:
        raise SystemExit(f"no calibration images in {calib_dir}/images")
    for p in paths:
        img = Image.open(p).convert("RGB").resize((w, h), Image.BILINEAR)
        x = (np.asarray(img, np.float32) / 255.0 - mean) / std
        yield x.transpose(2, 0, 1)[None].astype(np.float32)


class Frames(CalibrationDataReader):
    def __init__(self, name, calib_dir, spec, limit):
        self.it = iter({name: x} for x in frames(calib_dir, spec, limit))

    def get_next(self):
        return next(self.it, None)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--calib", required=True, help="a synth folder (images/*.jpg) for calibration")
    ap.add_argument("--frames", type=int, default=32, help="calibration frames")
    ap.add_argument("--out", required=True)
    ap.add_argument("--keep-heads-fp32", action=argparse.BooleanOptionalAction, default=True)
    # 7-bit weights: without AVX-512 VNNI, ONNX Runtime's u8s8 kernels (vpmaddubsw) saturate
    # int16 sums of full-range weights.
    ap.add_argument("--reduce-range", action=argparse.BooleanOptionalAction, default=True)
    ap.add_argument("graphs", nargs="+")
    a = ap.parse_args()
    for g in a.graphs:
        fp32 = onnx.load(g)
        spec = contract(fp32)
        name = os.path.splitext(os.path.basename(g))[0]
        out = os.path.join(a.out, f"{name}-int8.onnx")
        # The head convolutions that produce the outputs stay fp32: their outputs are decoded
        # through exp() and sigmoid(), where int8 steps become large box and ray errors.
        outputs = {o.name for o in fp32.graph.output}
        heads = [n.name for n in fp32.graph.node if outputs & set(n.output)]
        quantize_static(
            g,
            out,
            Frames(spec["input"]["name"], a.calib, spec, a.frames),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            reduce_range=a.reduce_range,
            weight_type=QuantType.QInt8,
            activation_type=QuantType.QUInt8,
            calibrate_method=CalibrationMethod.MinMax,
            nodes_to_exclude=heads if a.keep_heads_fp32 else [],
        )
        q = onnx.load(out)
        # The contract travels with the graph; the name says which build it is.
        spec["name"] = f"{spec['name']}-int8"
        del q.metadata_props[:]
        for p in fp32.metadata_props:
            q.metadata_props.add(key=p.key, value=json.dumps(spec) if p.key == METADATA_KEY else p.value)
        onnx.save(q, out)
        print(f"{out}: {os.path.getsize(out) / 1e6:.1f} MB (fp32 {os.path.getsize(g) / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
