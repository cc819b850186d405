#!/usr/bin/env bash
# The run command (README): installs ONNX Runtime if needed, builds the release binary and
# serves every graph bundled in models/ (HTTP on 0.0.0.0:8080, gRPC on 0.0.0.0:50051).
# Arguments go to `fisheyedet` instead, e.g. ./scripts/run.sh serve --http 127.0.0.1:9000
# or ./scripts/run.sh detect --model models/ellipse.onnx tests/fixtures/sample_1280x966.jpg
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
./scripts/install-system-deps.sh
./scripts/install-ort.sh >&2
cargo build --release --locked --bin fisheyedet >&2
if [ "$#" -eq 0 ]; then
  set -- serve --models "$root/models"
fi
exec "$root/target/release/fisheyedet" "$@"
