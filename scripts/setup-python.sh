#!/usr/bin/env bash
# Creates .venv (git-ignored) with the pinned independent checkers the test suite compares
# against: Python onnxruntime, shapely, pycocotools, Pillow, numpy, onnx.
# Idempotent: a venv whose installed set already matches requirements-test.txt is kept.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv"
req="$root/scripts/requirements-test.txt"
stamp="$venv/.requirements.sha256"
want="$(sha256sum "$req" | cut -d' ' -f1)"
if [ -x "$venv/bin/python" ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  echo "setup-python: $venv is up to date"
  exit 0
fi
python3 -m venv "$venv"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$req"
echo "$want" > "$stamp"
echo "setup-python: installed $(wc -l < "$req") pinned packages into $venv"
