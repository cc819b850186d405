#!/usr/bin/env bash
# Debian packages, each installed only when missing:
#   - always (run.sh, test.sh and the Docker image call this): libjpeg-turbo's TurboJPEG API
#     (libturbojpeg0-dev), which decodes JPEGs at a reduced DCT scale with its SIMD paths;
#   - with --test (test.sh): Chromium and its chromedriver, for the browser test of /ui
#     (tests/ui_browser.rs).
set -euo pipefail
sudo=""
if [ "$(id -u)" -ne 0 ]; then
  sudo="sudo"
fi
export DEBIAN_FRONTEND=noninteractive
apt_install() {
  echo "install-system-deps: installing $* (apt)" >&2
  $sudo apt-get install -y -qq --no-install-recommends "$@" >&2 \
    || { $sudo apt-get update -qq >&2 && $sudo apt-get install -y -qq --no-install-recommends "$@" >&2; }
}
if ! pkg-config --exists libturbojpeg 2>/dev/null; then
  apt_install libturbojpeg0-dev pkg-config
  pkg-config --exists libturbojpeg || { echo "install-system-deps: libturbojpeg still not found by pkg-config" >&2; exit 1; }
fi
if [ "${1:-}" = "--test" ] && ! { [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; }; then
  apt_install chromium chromium-driver
  [ -x /usr/bin/chromedriver ] || { echo "install-system-deps: /usr/bin/chromedriver still missing" >&2; exit 1; }
fi
