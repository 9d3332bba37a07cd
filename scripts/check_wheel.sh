#!/usr/bin/env bash
# The wheel as a new user gets it: build it from a copy of the tree, install it with its
# dependencies in a fresh virtual environment, and from outside the checkout export the
# LED card's FMU (the built-in card and the FMU's C sources must come from the wheel)
# and co-simulate the spiral search against it.  The wheel's dependencies come from the
# lock's runtime and build sets (--require-hashes), then `pip check` proves they are all
# the wheel needs; LOCK= (empty, check.sh --latest) resolves them anew instead.
#   VENV  the environment that builds the wheel (default .venv)
#   LOCK  the lock (default requirements.lock)
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$PWD
venv=${VENV:-.venv}
lock=${LOCK-requirements.lock}
tmp=$(mktemp -d "${TMPDIR:-/tmp}/pegvs-wheel.XXXXXX")
trap 'rm -rf "$tmp"' EXIT

# A copy, so that the checkout gets no build/ (whose stale files would go into the wheel).
mkdir "$tmp/src"
tar -c --exclude=__pycache__ --exclude='*.pyc' --exclude='*.egg-info' \
  pyproject.toml README.md cards vsdata models plant | tar -x -C "$tmp/src"
quiet() { "$@" 2> >(grep -v 'is ignored: it is neither a file nor a directory' >&2); }
quiet "$venv/bin/python" -m pip wheel -q --no-deps --no-build-isolation -w "$tmp/dist" "$tmp/src"
wheel=$(ls "$tmp"/dist/pegvs-*.whl)

"$("$venv/bin/python" -c 'import sys; print(sys.base_prefix)')/bin/python3" -m venv "$tmp/venv"
if [ -n "$lock" ]; then
  grep -E ' # (runtime|build)$' "$lock" >"$tmp/wheel.lock"
  grep '^pip==' "$lock" >"$tmp/pip.lock"
  quiet "$tmp/venv/bin/python" -m pip install -q --require-hashes --no-deps -r "$tmp/pip.lock"
  quiet "$tmp/venv/bin/python" -m pip install -q --require-hashes --no-deps -r "$tmp/wheel.lock"
  quiet "$tmp/venv/bin/python" -m pip install -q --no-deps "$wheel"
  "$tmp/venv/bin/python" -m pip check >&2
else
  quiet "$tmp/venv/bin/python" -m pip install -q "torch==2.13.0"  # the CPU build on local disk
  quiet "$tmp/venv/bin/python" -m pip install -q "$wheel"
fi

mkdir "$tmp/run"
cd "$tmp/run"
unset PEGVS_CARDS PYTHONPATH
export MUJOCO_GL="${MUJOCO_GL:-egl}"
"$tmp/venv/bin/python" - "$tmp/venv" "$repo" <<'PY'
import sys
from pathlib import Path

import plant.fmu._build as build
import vsdata
from vsdata.cards import load_card

venv, repo = Path(sys.argv[1]).resolve(), Path(sys.argv[2]).resolve()
for what, path in (
    ("vsdata", Path(vsdata.__file__)),
    ("card LED", load_card("LED").path),
    ("FMU sources", build.C_DIR),
):
    path = path.resolve()
    if not path.is_relative_to(venv) or path.is_relative_to(repo):
        sys.exit(f"check_wheel: {what} comes from {path}, not from the installed wheel")
print(f"check_wheel: card LED from {load_card('LED').path}", file=sys.stderr)
PY
"$tmp/venv/bin/vsplant" export-fmu --card LED --fmi 3 --out LED.fmu
"$tmp/venv/bin/vsplant" cosim --fmu LED.fmu --controller spiral
