#!/usr/bin/env bash
# Set up pegvs on a fresh Debian machine: GL libraries for offscreen MuJoCo
# rendering, a virtual environment in .venv, and the package with its tools.
# Idempotent: a second run installs nothing new.
set -euo pipefail
cd "$(dirname "$0")/.."

debs=(libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libosmesa6 libtbb12 valgrind)
missing=()
for p in "${debs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq >&2
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >&2
fi

[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >&2
# torch==2.13.0 is the CPU build that lies on these machines' disk; install it
# first so nothing pulls a multi-GB CUDA build.
.venv/bin/python -m pip install -q "torch==2.13.0" >&2
# The dev extra includes the fleet extra (Ray core, for --ray and its tests).
.venv/bin/python -m pip install -q -e ".[dev]" >&2
