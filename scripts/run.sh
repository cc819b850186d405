#!/usr/bin/env bash
# The run command (README): installs ONNX Runtime if needed, builds the release binary and
# runs it on the graphs bundled in models/. Arguments go to `fisheyedet`; with none it
# detects on the sample camera frame with every bundled model and draws the results to out/.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
./scripts/install-ort.sh >&2
cargo build --release --locked --bin fisheyedet >&2
bin="$root/target/release/fisheyedet"
if [ "$#" -gt 0 ]; then
  exec "$bin" "$@"
fi
mkdir -p out
for model in models/*.onnx; do
  name="$(basename "$model" .onnx)"
  "$bin" detect --model "$model" tests/fixtures/sample_1280x966.jpg --masks rle \
    --draw "out/sample-$name.png" > "out/sample-$name.json"
  echo "$model: $(grep -o '"class_id"' "out/sample-$name.json" | wc -l) detections -> out/sample-$name.json, out/sample-$name.png" >&2
done
