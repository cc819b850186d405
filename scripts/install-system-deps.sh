#!/usr/bin/env bash
# The C libraries the build links, from Debian's packages (run.sh, test.sh and the Docker image
# call this): libjpeg-turbo's TurboJPEG API (libturbojpeg0-dev), which decodes JPEGs at a
# reduced DCT scale with its SIMD paths. Nothing happens when pkg-config already finds it.
set -euo pipefail
if pkg-config --exists libturbojpeg 2>/dev/null; then
  exit 0
fi
sudo=""
if [ "$(id -u)" -ne 0 ]; then
  sudo="sudo"
fi
echo "install-system-deps: installing libturbojpeg0-dev (apt)" >&2
export DEBIAN_FRONTEND=noninteractive
$sudo apt-get install -y -qq --no-install-recommends libturbojpeg0-dev pkg-config >&2 \
  || { $sudo apt-get update -qq >&2 && $sudo apt-get install -y -qq --no-install-recommends libturbojpeg0-dev pkg-config >&2; }
pkg-config --exists libturbojpeg || { echo "install-system-deps: libturbojpeg still not found by pkg-config" >&2; exit 1; }
