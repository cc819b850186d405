#!/usr/bin/env bash
# Packs what scripts/gpu-check.sh needs for a GPU machine that has no Rust toolchain and no
# network (the device machines lent to this project's sessions): into .gpu-carry/ (git-ignored)
#   bin/fisheyedet, bin/libturbojpeg.so.0   the stripped release binary and its JPEG library (~17 MB)
#   ort/part-NN, ort/SHA256SUMS             .ort-gpu/ as tar.xz cut into parts of PART_MB (default 48)
# The device tool carries at most 64 MiB of working tree per call, tracked files included, and
# the tracked tree is ~40 MiB (2026-12-18), most of it the bundled graphs (models/*.onnx,
# models/int8/), which the GPU job does not use: move them out of the checkout for the device
# calls, leaving ~3 MiB (`git checkout -- models` brings them back). Then the ONNX Runtime GPU
# build (314 MB; 195 MB as xz, four parts) travels over several calls: each carries one part and runs
# `scripts/gpu-check.sh --stash .gpu-carry/ort/part-NN` (kept on the machine while it stays
# warm, 30 s between calls), the last carries bin/ and runs scripts/gpu-check.sh
# (PROVIDER_SETS=cuda). TensorRT's own libraries (over 1 GB) cannot travel that way, and the
# device image has none: there only `cuda` can be measured.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
part_mb="${PART_MB:-48}"
./scripts/install-system-deps.sh
./scripts/install-ort.sh --gpu
cargo build --release --locked --bin fisheyedet
rm -rf .gpu-carry
mkdir -p .gpu-carry/bin .gpu-carry/ort
strip -o .gpu-carry/bin/fisheyedet target/release/fisheyedet
turbo="$(ldd target/release/fisheyedet | awk '/libturbojpeg.so.0/ {print $3}')"
cp -L "$turbo" .gpu-carry/bin/libturbojpeg.so.0
# xz: the GPU machine unpacks it with Python's lzma, which every Python has.
tar -C .ort-gpu -cf - . | xz -6 -T0 | split -b "${part_mb}M" -d - .gpu-carry/ort/part-
(cd .gpu-carry/ort && sha256sum part-* > SHA256SUMS)
du -sh .gpu-carry/bin .gpu-carry/ort/part-*
echo "gpu-pack: carry .gpu-carry/ort/part-NN one per call (gpu-check.sh --stash), then .gpu-carry/bin with .gpu-carry/ort/SHA256SUMS"
