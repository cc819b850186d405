#!/usr/bin/env bash
# The run command (README): installs ONNX Runtime if needed, builds the release binary and
# serves every graph bundled in models/ (HTTP on 0.0.0.0:8080, gRPC on 0.0.0.0:50051), with
# tiled detection 2x1 for requests that do not choose, but for the ellipse graph
# (FISHEYEDET_TILES=none: untiled, about 2.8 times the frames/s; docs/tiles.md).
# Arguments go to `fisheyedet` instead, e.g. ./scripts/run.sh serve --http 127.0.0.1:9000
# or ./scripts/run.sh detect --model models/ellipse.onnx tests/fixtures/sample_1280x966.jpg
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
./scripts/install-system-deps.sh
./scripts/install-ort.sh >&2
cargo build --release --locked --bin fisheyedet >&2
if [ "$#" -eq 0 ]; then
  # The bundled graphs see a frame at 352x256 (polygon24 at 416x320): small people are found
  # more often when each frame also runs as two windows across the horizon (docs/tiles.md). Not the
  # ellipse graph's: tiled, it raises 0.125 confident false alarms per frame where there is
  # nothing to detect (untiled 0.058; the graphs are held to 0.1).
  set -- serve --models "$root/models" --tiles "${FISHEYEDET_TILES:-2x1,ellipse=none}"
fi
exec "$root/target/release/fisheyedet" "$@"
