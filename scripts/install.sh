#!/usr/bin/env bash
# One command installs everything on a fresh Debian machine:
#   Debian packages for headless rendering (EGL/OSMesa via Mesa llvmpipe) and chromium for the browser tests,
#   then this project with its pinned Python dependencies (editable, with the test extras).
set -euo pipefail
cd "$(dirname "$0")/.."
APT_PKGS="libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libosmesa6 chromium"
missing=""
for p in $APT_PKGS; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
if [ -n "$missing" ]; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends $missing
fi
python3 -m pip install --quiet --disable-pip-version-check -e ".[test]"
