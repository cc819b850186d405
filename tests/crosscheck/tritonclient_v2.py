"""Drives fisheyedet's Open Inference Protocol endpoints with Triton's own Python clients
(tritonclient.http and tritonclient.grpc), as fleet tools written against Triton would.

    tritonclient_v2.py HTTP_ADDR GRPC_ADDR GRAPH.onnx FV.jpg MVL.jpg MVR.jpg RV.jpg

For each protocol: server liveness and readiness, model readiness and metadata; an infer of
the four JPEGs as IMAGE BYTES [4] (the DETECTIONS are printed for the Rust test to compare
with /v1's answer); an infer of a random FP32 [2, 3, H, W] tensor whose raw heads must equal
Python onnxruntime's on the same tensor; and a bad request that must fail with the
protocol's error. Prints one JSON object: {"http": {...}, "grpc": {...}}.
"""

import json
import sys

import numpy as np
import onnxruntime as ort
import tritonclient.grpc as grpcclient
import tritonclient.http as httpclient
from tritonclient.utils import InferenceServerException

MODEL = "polygon"


def run(client, module, graph, images):
    out = {}
    assert client.is_server_live()
    assert client.is_server_ready()
    assert client.is_model_ready(MODEL)
    meta = client.get_model_metadata(MODEL)
    if module is grpcclient:
        meta = {"inputs": [{"name": i.name, "datatype": i.datatype, "shape": list(i.shape)} for i in meta.inputs],
                "outputs": [{"name": o.name, "datatype": o.datatype, "shape": list(o.shape)} for o in meta.outputs]}
    names = [i["name"] for i in meta["inputs"]]
    assert names == ["IMAGE", "CAMERA", "RAW_IMAGE", "images"], names
    images_meta = meta["inputs"][3]
    _, c, h, w = [int(d) for d in images_meta["shape"]]
    out["metadata_outputs"] = [o["name"] for o in meta["outputs"]]

    # Four camera JPEGs as one frame set.
    inp = module.InferInput("IMAGE", [4], "BYTES")
    inp.set_data_from_numpy(np.array(images, dtype=np.object_))
    req_out = [module.InferRequestedOutput("DETECTIONS")]
    r = client.infer(MODEL, [inp], outputs=req_out)
    dets = r.as_numpy("DETECTIONS")
    out["detections"] = [json.loads(d) for d in dets]

    # MASKS: asking for it turns masks to RLE; one RLE per detection, matching DETECTIONS.
    req_out = [module.InferRequestedOutput("DETECTIONS"), module.InferRequestedOutput("MASKS")]
    r = client.infer(MODEL, [inp], outputs=req_out)
    masks = [json.loads(m) for m in r.as_numpy("MASKS")]
    with_masks = [json.loads(d) for d in r.as_numpy("DETECTIONS")]
    for cam, rles in zip(with_masks, masks):
        assert len(rles) == len(cam["detections"]), (len(rles), len(cam["detections"]))
        for rle, det in zip(rles, cam["detections"]):
            assert rle == det["segmentation"], "MASKS and DETECTIONS disagree"
            assert rle["size"] == [cam["height"], cam["width"]], rle["size"]
    out["masks"] = sum(len(m) for m in masks)

    # The plain-tensor path against Python onnxruntime.
    rng = np.random.default_rng(7)
    x = rng.standard_normal((2, c, h, w)).astype(np.float32)
    inp = module.InferInput("images", list(x.shape), "FP32")
    inp.set_data_from_numpy(x)
    r = client.infer(MODEL, [inp])
    sess = ort.InferenceSession(graph)
    want = dict(zip([o.name for o in sess.get_outputs()], sess.run(None, {sess.get_inputs()[0].name: x})))
    worst = 0.0
    for name, ref in want.items():
        got = r.as_numpy(name)
        assert got is not None, f"no output {name}"
        assert got.shape == ref.shape, (name, got.shape, ref.shape)
        worst = max(worst, float(np.abs(got - ref).max()))
    assert worst <= 1e-5, worst
    out["heads_max_abs_diff"] = worst
    out["heads"] = sorted(want)

    # Bad requests: the protocol's error, with /v1's status codes.
    errors = {}
    for case, call in [
        ("unknown_model", lambda: client.infer("no-such-model", [inp])),
        ("bad_image", lambda: bad_image(client, module)),
    ]:
        try:
            call()
            errors[case] = "no error"
        except InferenceServerException as e:
            errors[case] = {"status": str(e.status()), "message": e.message()}
    out["errors"] = errors
    return out


def bad_image(client, module):
    inp = module.InferInput("IMAGE", [1], "BYTES")
    inp.set_data_from_numpy(np.array([b"not an image"], dtype=np.object_))
    return client.infer(MODEL, [inp])


def main():
    http_addr, grpc_addr, graph = sys.argv[1:4]
    images = [open(p, "rb").read() for p in sys.argv[4:8]]
    result = {
        "http": run(httpclient.InferenceServerClient(http_addr), httpclient, graph, images),
        "grpc": run(grpcclient.InferenceServerClient(grpc_addr), grpcclient, graph, images),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
