#!/usr/bin/env bash
# WoodScape end to end: import → train → export → evaluate (Table II) → serve, in one command.
#
#   scripts/train-woodscape.sh WOODSCAPE_ROOT OUT [train.py options …]
#
# WOODSCAPE_ROOT is a folder as WoodScape publishes it (rgb_images/, instance_annotations/,
# calibration/ or calibration_data/calibration/). OUT receives:
#   coco/            the import (annotations.json, calibration/), what train.py and eval read
#   train/           checkpoints, log.jsonl, steps.jsonl, curves.png, tb/
#   polygon24.onnx   the exported graph (one per --reps), checked against PyTorch
#   table2.json      `fisheyedet eval detections` on the validation import
#   served.json      the graph served by `fisheyedet serve`, asked over /v1 and /v2
# Options after OUT go to train.py (defaults below: the bundled graphs' recipe, polygon24 only;
# add --device cuda, --epochs, or run it under torchrun by setting TRAIN_LAUNCH, e.g.
# TRAIN_LAUNCH="torchrun --nproc_per_node 8"). VAL_ROOT=another WoodScape folder validates on it
# (default: the training folder itself; say so when reporting the numbers).
# FISHEYEDET_BIN and TRAIN_PYTHON pick the binary and the Python (default: a release build and
# .venv-train, both made here when missing).
set -euo pipefail
[ $# -ge 2 ] || { sed -n 2,20p "$0"; exit 2; }
WS=$(realpath "$1"); OUT=$(realpath -m "$2"); shift 2
cd "$(dirname "$0")/.."
if [ -z "${FISHEYEDET_BIN:-}" ]; then
  cargo build --release --locked
  FISHEYEDET_BIN=target/release/fisheyedet
fi
BIN=$(realpath "$FISHEYEDET_BIN")
if [ -z "${TRAIN_PYTHON:-}" ]; then
  [ -x .venv-train/bin/python ] || { python3 -m venv .venv-train && .venv-train/bin/pip install -q -r models/training/requirements.txt; }
  TRAIN_PYTHON=.venv-train/bin/python
fi
# (not realpath: a venv's python is a symlink whose target knows nothing of the venv)
PY=$(cd "$(dirname "$TRAIN_PYTHON")" && pwd)/$(basename "$TRAIN_PYTHON")
LAUNCH=${TRAIN_LAUNCH:-$PY}
mkdir -p "$OUT"

echo "== import $WS"
"$BIN" import-woodscape --root "$WS" --out "$OUT/coco"
VAL="$OUT/coco"
if [ -n "${VAL_ROOT:-}" ]; then
  "$BIN" import-woodscape --root "$(realpath "$VAL_ROOT")" --out "$OUT/coco-val"
  VAL="$OUT/coco-val"
fi

echo "== train"
(cd models/training && $LAUNCH train.py --data "$OUT/coco" --val "$VAL" --out "$OUT/train" \
  --reps polygon24 --width 0.3125 --input 272x144 --epochs 28 --batch 16 "$@")

echo "== export"
"$PY" models/training/export.py --checkpoint "$OUT/train/best.pt" --out "$OUT" --frames "$WS/rgb_images"
mkdir -p "$OUT/served"
for g in "$OUT"/*.onnx; do cp "$g" "$OUT/served/"; done

echo "== evaluate (Table II, rep vs instance)"
GRAPH=$(ls "$OUT"/served/*.onnx | head -1)
"$BIN" eval detections --data "$VAL" --model "$GRAPH" --json > "$OUT/table2.json"
"$BIN" eval detections --data "$VAL" --model "$GRAPH" | tail -8

echo "== serve and ask"
PORTS=$("$PY" -c 'import socket
s=[socket.socket() for _ in range(2)]
[x.bind(("127.0.0.1", 0)) for x in s]
print(*[x.getsockname()[1] for x in s])')
read -r HTTP GRPC <<< "$PORTS"
"$BIN" serve --models "$OUT/served" --http "127.0.0.1:$HTTP" --grpc "127.0.0.1:$GRPC" > "$OUT/serve.log" 2>&1 &
SERVER=$!
trap 'kill -TERM $SERVER 2>/dev/null || true' EXIT
for _ in $(seq 1 120); do
  curl -sf "127.0.0.1:$HTTP/health/ready" > /dev/null && break
  kill -0 $SERVER 2> /dev/null || { cat "$OUT/serve.log"; exit 1; }
  sleep 0.5
done
"$PY" - "$HTTP" "$(basename "$GRAPH" .onnx)" "$WS/rgb_images" "$OUT/served.json" <<'PY'
"""Asks the served graph about two of the folder's frames: /v1 detect, and /v2 infer with the
frames as BYTES in the binary tensor extension (standard library only)."""
import json, os, struct, sys, urllib.request

port, model, images, out = sys.argv[1:5]
base = f"http://127.0.0.1:{port}"
frames = sorted(os.listdir(images))[:2]
blobs = [open(os.path.join(images, f), "rb").read() for f in frames]
res = {"frames": frames, "v1": []}
for b in blobs:
    req = urllib.request.Request(f"{base}/v1/models/{model}/detect", data=b, headers={"content-type": "image/png"})
    with urllib.request.urlopen(req) as r:
        res["v1_status"] = r.status
        res["v1"].append(json.load(r))
data = b"".join(struct.pack("<I", len(b)) + b for b in blobs)
head = json.dumps({"inputs": [{"name": "IMAGE", "shape": [len(blobs)], "datatype": "BYTES",
                               "parameters": {"binary_data_size": len(data)}}],
                   "outputs": [{"name": "DETECTIONS", "parameters": {"binary_data": False}}]}).encode()
req = urllib.request.Request(f"{base}/v2/models/{model}/infer", data=head + data,
                             headers={"Inference-Header-Content-Length": str(len(head)),
                                      "content-type": "application/octet-stream"})
with urllib.request.urlopen(req) as r:
    res["v2_status"] = r.status
    body = r.read()
    n = int(r.headers.get("Inference-Header-Content-Length", len(body)))
    res["v2"] = json.loads(body[:n])
json.dump(res, open(out, "w"), indent=1)
found = [len(r["detections"]) for r in res["v1"]]
print(f"served {model}: /v1 {res['v1_status']} ({found} detections), /v2 {res['v2_status']}")
PY
