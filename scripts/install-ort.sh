#!/usr/bin/env bash
# Installs the official ONNX Runtime shared library that fisheyedet loads at run time
# (ort's `load-dynamic`). It comes from the pinned PyPI wheel onnxruntime==1.31.1, whose
# sha256 is checked before the one file we need is extracted into .ort/ (git-ignored).
# Idempotent: a library that is already in place and matches its pinned sha256 is kept.
set -euo pipefail

ORT_VERSION=1.31.1
WHEEL="onnxruntime-${ORT_VERSION}-cp311-cp311-manylinux_2_28_x86_64.whl"
WHEEL_SHA256=5752bd508126ae7c49894d3b9d2e83f0c3d487319246d04c444b393308d7ad7f
LIB="libonnxruntime.so.${ORT_VERSION}"
LIB_SHA256=fc44112fbe06d7d689c57e11d3862031f64711007e4ee020f8eed5185fd2c1d3

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
dest="${FISHEYEDET_ORT_DIR:-$root/.ort}"
cache="$root/.cache/wheels"
mkdir -p "$dest" "$cache"

if [ "$(uname -m)" != "x86_64" ]; then
  echo "install-ort: only x86_64 Linux is pinned here (this is $(uname -m))" >&2
  exit 1
fi

if [ -f "$dest/$LIB" ] && echo "$LIB_SHA256  $dest/$LIB" | sha256sum --status -c -; then
  echo "install-ort: $dest/$LIB already installed"
  exit 0
fi

if [ ! -f "$cache/$WHEEL" ] || ! echo "$WHEEL_SHA256  $cache/$WHEEL" | sha256sum --status -c -; then
  rm -f "$cache/$WHEEL"
  echo "install-ort: downloading $WHEEL from PyPI"
  python3 -m pip download --quiet --no-deps --only-binary=:all: \
    --python-version 3.11 --implementation cp --platform manylinux_2_28_x86_64 \
    "onnxruntime==${ORT_VERSION}" -d "$cache"
fi

if ! echo "$WHEEL_SHA256  $cache/$WHEEL" | sha256sum --status -c -; then
  echo "install-ort: sha256 mismatch for $cache/$WHEEL (expected $WHEEL_SHA256)" >&2
  exit 1
fi

python3 - "$cache/$WHEEL" "$dest" "$LIB" <<'PY'
import sys, zipfile, shutil, os
wheel, dest, lib = sys.argv[1:]
with zipfile.ZipFile(wheel) as z:
    member = f"onnxruntime/capi/{lib}"
    with z.open(member) as src, open(os.path.join(dest, lib + ".tmp"), "wb") as out:
        shutil.copyfileobj(src, out)
os.replace(os.path.join(dest, lib + ".tmp"), os.path.join(dest, lib))
PY
if ! echo "$LIB_SHA256  $dest/$LIB" | sha256sum --status -c -; then
  echo "install-ort: extracted $LIB does not match its pinned sha256 $LIB_SHA256" >&2
  rm -f "$dest/$LIB"
  exit 1
fi
echo "install-ort: installed $dest/$LIB"
