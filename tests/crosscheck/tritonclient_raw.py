"""Raw frames through the Open Inference Protocol with Triton's own clients
(tritonclient.http and tritonclient.grpc), for tests/raw_frames.rs:

    tritonclient_raw.py HTTP_ADDR GRPC_ADDR MODEL FRAME.rgb FRAME.nv12 WIDTH HEIGHT

Per protocol: RAW_IMAGE UINT8 [1, H, W, 3] (the RGB8 frame); RAW_IMAGE UINT8 [2, L] of the
NV12 frame twice with the request parameters pixel_format, width, height; and a short NV12
buffer, which must fail with the protocol's error naming the sizes. Prints one JSON object:
{"http": {"rgb": DETECTIONS, "nv12": [DETECTIONS, DETECTIONS], "short": message}, "grpc": …}.
"""

import json
import sys

import numpy as np
import tritonclient.grpc as grpcclient
import tritonclient.http as httpclient
from tritonclient.utils import InferenceServerException

http_addr, grpc_addr, model, rgb_path, nv12_path = sys.argv[1:6]
w, h = int(sys.argv[6]), int(sys.argv[7])
rgb = np.fromfile(rgb_path, np.uint8).reshape(1, h, w, 3)
nv12 = np.fromfile(nv12_path, np.uint8)


def run(client, module):
    out = {}
    x = module.InferInput("RAW_IMAGE", list(rgb.shape), "UINT8")
    x.set_data_from_numpy(rgb)
    r = client.infer(model, [x], outputs=[module.InferRequestedOutput("DETECTIONS")])
    out["rgb"] = json.loads(r.as_numpy("DETECTIONS")[0])
    both = np.stack([nv12, nv12])
    x = module.InferInput("RAW_IMAGE", list(both.shape), "UINT8")
    x.set_data_from_numpy(both)
    params = {"pixel_format": "NV12", "width": w, "height": h}
    r = client.infer(model, [x], outputs=[module.InferRequestedOutput("DETECTIONS")], parameters=params)
    out["nv12"] = [json.loads(d) for d in r.as_numpy("DETECTIONS")]
    short = nv12[:-2].reshape(1, -1)
    x = module.InferInput("RAW_IMAGE", list(short.shape), "UINT8")
    x.set_data_from_numpy(short)
    try:
        client.infer(model, [x], parameters=params)
        out["short"] = None
    except InferenceServerException as e:
        out["short"] = str(e)
    return out


print(json.dumps({
    "http": run(httpclient.InferenceServerClient(http_addr), httpclient),
    "grpc": run(grpcclient.InferenceServerClient(grpc_addr), grpcclient),
}))
