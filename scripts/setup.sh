#!/usr/bin/env bash
# Set up everything armsight needs on a fresh Debian machine: Debian packages for offscreen rendering
# (EGL/OSMesa via Mesa) and open3d, chromium (the tests render report.html headless), a .venv with the pinned
# Python packages (the ray extra included), and armsight itself.
# Idempotent: re-running skips what is already there.
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES="libusb-1.0-0 libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 libosmesa6 chromium"
missing=""
for p in $APT_PACKAGES; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
  echo "armsight setup: installing Debian packages:$missing"
  SUDO=""; [ "$(id -u)" = 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq $missing >/dev/null
fi

stamp=.venv/.armsight-installed
want="$(cat requirements.lock requirements-ray.lock pyproject.toml scripts/setup.sh | sha256sum | cut -d' ' -f1)"
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  exit 0
fi
echo "armsight setup: creating .venv (a few minutes the first time)"
[ -x .venv/bin/python ] || python3.11 -m venv .venv 2>/dev/null || python3 -m venv .venv
PIP=".venv/bin/python -m pip --disable-pip-version-check -q"
$PIP install torch==2.13.0                       # CPU wheel from local disk: first, and pinned
$PIP install -r requirements.lock
$PIP install -r requirements-ray.lock            # the ray extra: its engine is tested too (tests/test_ray_engine.py)
$PIP install --no-deps PyOpenGL==3.1.10          # OSMesa needs it; EGL works with it too
$PIP install --no-deps --no-build-isolation -e .
echo "$want" > "$stamp"
