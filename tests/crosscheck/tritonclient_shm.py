"""The v2 system shared-memory extension driven by tritonclient's own utilities, as a same-host
camera client would use it, for tests/raw_frames.rs:

    tritonclient_shm.py HTTP_ADDR GRPC_ADDR MODEL FRAME.nv12 WIDTH HEIGHT

Per protocol: tritonclient.utils.shared_memory makes a POSIX region holding the NV12 frame
twice; it is registered, its status read, and RAW_IMAGE [2, L] sent from it (the two frames at
offsets 0 and L of the region); the DETECTIONS must equal the same request sent inline. Then a
reference past the region's end and one to an unregistered region must fail; unregistering
leaves the status empty. Prints {"http": {...}, "grpc": {...}}.
"""

import json
import os
import sys

import numpy as np
import tritonclient.grpc as grpcclient
import tritonclient.http as httpclient
import tritonclient.utils.shared_memory as shm
from tritonclient.utils import InferenceServerException

http_addr, grpc_addr, model, nv12_path = sys.argv[1:5]
w, h = int(sys.argv[5]), int(sys.argv[6])
frame = np.fromfile(nv12_path, np.uint8)
both = np.stack([frame, frame])
PARAMS = {"pixel_format": "NV12", "width": w, "height": h}


def detections(r, module):
    return [json.loads(d) for d in r.as_numpy("DETECTIONS")]


def run(client, module, tag):
    out = {}
    key = f"/fisheyedet_test_{os.getpid()}_{tag}"
    handle = shm.create_shared_memory_region(f"frames_{tag}", key, both.nbytes)
    try:
        shm.set_shared_memory_region(handle, [both])
        client.register_system_shared_memory(f"frames_{tag}", key, both.nbytes)
        status = client.get_system_shared_memory_status()
        if module is grpcclient:
            status = [{"name": r.name, "key": r.key, "byte_size": r.byte_size} for r in status.regions.values()]
        out["status"] = [{"name": s["name"], "key": s["key"], "byte_size": int(s["byte_size"])} for s in status]
        wanted = [module.InferRequestedOutput("DETECTIONS")]
        x = module.InferInput("RAW_IMAGE", list(both.shape), "UINT8")
        x.set_data_from_numpy(both)
        out["inline"] = detections(client.infer(model, [x], outputs=wanted, parameters=PARAMS), module)
        x = module.InferInput("RAW_IMAGE", list(both.shape), "UINT8")
        x.set_shared_memory(f"frames_{tag}", both.nbytes)
        out["shm"] = detections(client.infer(model, [x], outputs=wanted, parameters=PARAMS), module)
        # The second frame alone, at an offset.
        x = module.InferInput("RAW_IMAGE", [1, frame.size], "UINT8")
        x.set_shared_memory(f"frames_{tag}", frame.nbytes, offset=frame.nbytes)
        out["offset"] = detections(client.infer(model, [x], outputs=wanted, parameters=PARAMS), module)
        errors = {}
        for name, (region, size, offset) in {
            "past_end": (f"frames_{tag}", frame.nbytes, frame.nbytes + 1),
            "unknown": ("no_such_region", frame.nbytes, 0),
        }.items():
            x = module.InferInput("RAW_IMAGE", [1, frame.size], "UINT8")
            x.set_shared_memory(region, size, offset=offset)
            try:
                client.infer(model, [x], parameters=PARAMS)
                errors[name] = None
            except InferenceServerException as e:
                errors[name] = str(e)
        out["errors"] = errors
        client.unregister_system_shared_memory(f"frames_{tag}")
        status = client.get_system_shared_memory_status()
        out["after_unregister"] = len(status.regions) if module is grpcclient else len(status)
    finally:
        shm.destroy_shared_memory_region(handle)
    return out


print(json.dumps({
    "http": run(httpclient.InferenceServerClient(http_addr), httpclient, "http"),
    "grpc": run(grpcclient.InferenceServerClient(grpc_addr), grpcclient, "grpc"),
}))
