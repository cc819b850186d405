#!/usr/bin/env bash
# The training pipeline's own tests (not in CI: PyTorch is a 2.9 GB download). Installs
# .venv-train from requirements.txt when it is missing and builds fisheyedet (debug), then runs
# test_loss.py, test_training.py (torchrun, resume, devices, curves, the WoodScape script) and
# test_targets.py.
#   models/training/test.sh [unittest names, e.g. test_training.Resume]
set -euo pipefail
cd "$(dirname "$0")/../.."
[ -x .venv-train/bin/python ] || python3 -m venv .venv-train
.venv-train/bin/pip install -q -r models/training/requirements.txt
cargo build --locked
export FISHEYEDET_BIN=$PWD/target/debug/fisheyedet
cd models/training
../../.venv-train/bin/python test_targets.py
[ $# -gt 0 ] || set -- test_loss test_training
../../.venv-train/bin/python -m unittest -v "$@"
