#!/usr/bin/env bash
# The test command (README): installs what the tests need, then runs them all.
#   - libturbojpeg, Chromium and chromedriver (scripts/install-system-deps.sh --test, Debian's
#     packages) where missing
#   - ONNX Runtime 1.31.1 (scripts/install-ort.sh, pinned wheel + sha256) into .ort/, and its
#     GPU build into .ort-gpu/ (tests/providers.rs checks the provider errors against it)
#   - the independent Python checkers (scripts/setup-python.sh) into .venv/
#   - cargo test: unit tests, the fixture graphs through real ONNX Runtime, the CLI, and the
#     cross-checks against shapely, pycocotools, Python onnxruntime and Pillow, and
#     schemathesis against the OpenAPI document.
# Extra arguments go to `cargo test` (e.g. ./scripts/test.sh --test cli).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
./scripts/install-system-deps.sh --test
./scripts/install-ort.sh
./scripts/install-ort.sh --gpu
./scripts/setup-python.sh
cargo test --locked "$@"
