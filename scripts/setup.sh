#!/usr/bin/env bash
# One-time (and idempotent) set-up: Debian packages open3d needs, .venv, torch (pinned CPU build), the project,
# the nuScenes devkit beside numpy 2 without its pins, and .venv-nuscenes: the devkit's own pinned environment.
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
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ requirements.lock -nt "$stamp" ]; then
  # Exactly the files in requirements.lock (`make lock` writes it from what pyproject.toml asks
  # for): every version and hash the suite passed with, so a fresh machine next month gets the
  # same. It holds the CPU torch (an unpinned one would pull a multi-GB CUDA build) and the
  # nuScenes devkit without its numpy<2 pin (pyproject.toml says why).
  .venv/bin/python -m pip install -q --disable-pip-version-check --require-hashes --no-deps -r requirements.lock
  # The project itself, editable, built by the locked setuptools.
  .venv/bin/python -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
  touch "$stamp"
fi

# The compiled kernels (numba, cache=True) are compiled once here, by a tiny simulated world
# written, tracked and recorded, rather than by the first command a user runs (about 12 s on
# two cores); numba recompiles by itself whenever their source changes.
warm=.venv/.ssda-kernels
if [ ! -f "$warm" ] || [ -n "$(find ssda_core ssda_viz -name '*.py' -newer "$warm" -print -quit)" ]; then
  echo "setup: compiling the tracker's kernels"
  tmp=$(mktemp -d)
  .venv/bin/ssda-viz simulate --out "$tmp/world" --sequences 1 --frames 3 --actors 6 > /dev/null
  .venv/bin/ssda-viz sequence "$tmp/world" --out "$tmp/warm.rrd" > /dev/null
  rm -rf "$tmp"
  touch "$warm"
fi

# The devkit's own environment, with its pins (numpy<2, motmetrics 1.4.0, pandas<3): ssda runs its
# official tracking evaluation there as a subprocess (ssda_core/evaluation/nuscenes_eval.py), and
# tests check the reader against it. SSDA_SKIP_NUSCENES=1 leaves it out.
nstamp=.venv-nuscenes/.ssda-installed
if [ "${SSDA_SKIP_NUSCENES:-0}" != 1 ] && { [ ! -f "$nstamp" ] || [ scripts/requirements-nuscenes.lock -nt "$nstamp" ]; }; then
  echo "setup: creating .venv-nuscenes (nuscenes-devkit)"
  [ -x .venv-nuscenes/bin/python ] || "$PY" -m venv .venv-nuscenes
  .venv-nuscenes/bin/python -m pip install -q --disable-pip-version-check --require-hashes --no-deps \
    -r scripts/requirements-nuscenes.lock
  touch "$nstamp"
fi
