"""Closed-loop load over the Open Inference Protocol with Triton's own clients, beside the
same load on /v1, against one running server (what perf_analyzer would measure; perf_analyzer
itself is not on PyPI for this platform: see the README).

    .venv/bin/python tests/load/v2_tritonclient.py HTTP_ADDR GRPC_ADDR MODEL FV.jpg MVL.jpg MVR.jpg RV.jpg \
        [--concurrency 4] [--seconds 20]

Modes, one after the other: /v1 frames (multipart, http.client), /v2 IMAGE [4] over HTTP
(tritonclient.http), /v2 IMAGE [4] over gRPC (tritonclient.grpc), and the plain-tensor path:
random FP32 [4, 3, H, W] over gRPC (perf_analyzer's way of driving a model). Prints one line
per mode: requests/s (one request = one four-camera set or one batch of 4), p50 and p99 ms.
"""

import argparse
import http.client
import threading
import time
import uuid

import numpy as np
import tritonclient.grpc as grpcclient
import tritonclient.http as httpclient


def v1_call(addr, model, images):
    host, port = addr.split(":")
    conn = http.client.HTTPConnection(host, int(port))
    boundary = uuid.uuid4().hex

    def call():
        body = b""
        for cam, data in zip(["FV", "MVL", "MVR", "RV"], images):
            body += (f"--{boundary}\r\nContent-Disposition: form-data; name=\"{cam}\"; filename=\"{cam}.jpg\"\r\n"
                     "Content-Type: image/jpeg\r\n\r\n").encode() + data + b"\r\n"
        body += f"--{boundary}--\r\n".encode()
        conn.request("POST", f"/v1/models/{model}/frames", body,
                     {"Content-Type": f"multipart/form-data; boundary={boundary}"})
        r = conn.getresponse()
        r.read()
        assert r.status == 200, r.status
    return call


def v2_image_call(module, addr, model, images):
    client = module.InferenceServerClient(addr)
    inp = module.InferInput("IMAGE", [4], "BYTES")
    inp.set_data_from_numpy(np.array(images, dtype=np.object_))
    out = [module.InferRequestedOutput("DETECTIONS")]
    return lambda: client.infer(model, [inp], outputs=out)


def v2_tensor_call(addr, model):
    client = grpcclient.InferenceServerClient(addr)
    meta = client.get_model_metadata(model)
    shape = [4] + [int(d) for d in meta.inputs[2].shape[1:]]
    inp = grpcclient.InferInput("images", shape, "FP32")
    inp.set_data_from_numpy(np.random.default_rng(1).standard_normal(shape).astype(np.float32))
    return lambda: client.infer(model, [inp])


def measure(make_call, concurrency, seconds):
    calls = [make_call() for _ in range(concurrency)]
    lat, lock = [], threading.Lock()
    stop = time.monotonic() + seconds

    def loop(call):
        mine = []
        while time.monotonic() < stop:
            t0 = time.monotonic()
            call()
            mine.append(time.monotonic() - t0)
        with lock:
            lat.extend(mine)

    threads = [threading.Thread(target=loop, args=(c,)) for c in calls]
    t0 = time.monotonic()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.monotonic() - t0
    lat.sort()
    return len(lat) / wall, 1000 * lat[len(lat) // 2], 1000 * lat[min(len(lat) - 1, int(len(lat) * 0.99))]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("http")
    p.add_argument("grpc")
    p.add_argument("model")
    p.add_argument("images", nargs=4)
    p.add_argument("--concurrency", type=int, default=4)
    p.add_argument("--seconds", type=float, default=20)
    a = p.parse_args()
    images = [open(f, "rb").read() for f in a.images]
    modes = [
        ("/v1 frames, HTTP multipart", lambda: v1_call(a.http, a.model, images)),
        ("/v2 IMAGE [4], tritonclient.http", lambda: v2_image_call(httpclient, a.http, a.model, images)),
        ("/v2 IMAGE [4], tritonclient.grpc", lambda: v2_image_call(grpcclient, a.grpc, a.model, images)),
        ("/v2 images FP32 [4,3,H,W], tritonclient.grpc", lambda: v2_tensor_call(a.grpc, a.model)),
    ]
    print(f"concurrency {a.concurrency}, {a.seconds:.0f} s per mode")
    for name, make in modes:
        rps, p50, p99 = measure(make, a.concurrency, a.seconds)
        print(f"{name:<48} {rps:7.2f} req/s   p50 {p50:7.1f} ms   p99 {p99:7.1f} ms")


if __name__ == "__main__":
    main()
