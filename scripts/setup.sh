#!/usr/bin/env bash
# One-time (and idempotent) set-up: Debian packages open3d needs, .venv, torch (pinned CPU build), the project.
set -euo pipefail
cd "$(dirname "$0")/.."

need=()
# chromium: the report test renders the HTML page in headless Chromium; xvfb (and xauth for
# xvfb-run): the Open3D window's test runs it on a virtual display.
for pkg in libusb-1.0-0 libvulkan1 mesa-vulkan-drivers chromium xvfb xauth; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || need+=("$pkg")
done
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "setup: installing Debian packages: ${need[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq >/dev/null
    apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
  else
    echo "setup: missing Debian packages; run: sudo apt-get install -y ${need[*]}" >&2
  fi
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv"
  "$PY" -m venv .venv
fi
stamp=.venv/.ssda-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  # Pinned torch first: an unpinned one would pull a multi-GB CUDA build.
  .venv/bin/python -m pip install -q --disable-pip-version-check "torch==2.13.0"
  .venv/bin/python -m pip install -q --disable-pip-version-check -e ".[dev,eval,scale]"
  touch "$stamp"
fi
