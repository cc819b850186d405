#!/usr/bin/env bash
# Redoes the bundled graphs end to end: data, training, export, evaluation (Table II).
# About 1.5 h on the 2-core CPU machine this was made on (see models/README.md).
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build --release --locked
BIN=target/release/fisheyedet
[ -x .venv-train/bin/python ] || { python3 -m venv .venv-train && .venv-train/bin/pip install -q -r models/training/requirements.txt; }
[ -f out/synth-train/annotations.json ] || $BIN synth --out out/synth-train --scenes 750 --seed 1
[ -f out/synth-val/annotations.json ] || $BIN synth --out out/synth-val --scenes 100 --seed 9001
[ -f out/synth-test/annotations.json ] || $BIN synth --out out/synth-test --scenes 100 --seed 4242
(cd models/training && ../../.venv-train/bin/python train.py --data ../../out/synth-train --val ../../out/synth-val \
    --out ../../out/train --width 0.3125 --input 272x144 --epochs 28 --batch 16)
.venv-train/bin/python models/training/export.py --checkpoint out/train/best.pt --out models/ --frames out/synth-test/images
for m in box oriented_box ellipse polygon24; do
  $BIN eval detections --data out/synth-test --model models/$m.onnx --json > out/table2-$m.json
done
python3 models/training/table2.py out/table2-{box,oriented_box,ellipse,polygon24}.json
