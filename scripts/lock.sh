#!/usr/bin/env bash
# Refresh requirements.lock from pyproject.toml: resolve the set-up (the project with its dev
# and fleet extras, pip and the build backend) with pip in a scratch environment, newest
# releases within pyproject's ranges, and write every package's exact version and sha256
# (scripts/lockfile.py).  The lock is for CPython 3.11 on x86_64 Linux, the machines the
# project runs on; torch is the CPU file torch==2.13.0 on their disk.  Then run
# `bash scripts/setup.sh && bash scripts/check.sh` on it before committing it.
set -euo pipefail
cd "$(dirname "$0")/.."
python=${PYTHON:-python3}
"$python" scripts/lockfile.py target  # CPython 3.11 on x86_64, or one line and exit 2
tmp=$(mktemp -d "${TMPDIR:-/tmp}/pegvs-lock.XXXXXX")
trap 'rm -rf "$tmp"' EXIT
"$python" -m venv "$tmp/venv"
# The resolver's own tools (pip, and packaging for the script): newest, not locked.
"$tmp/venv/bin/python" -m pip install -q --upgrade pip packaging >&2
# from a copy: preparing the project's metadata would leave a pegvs.egg-info in the checkout
mkdir "$tmp/src"
tar -c --exclude=__pycache__ --exclude='*.egg-info' pyproject.toml README.md cards vsdata models plant |
  tar -x -C "$tmp/src"
"$tmp/venv/bin/python" -m pip install -q --dry-run --ignore-installed --report "$tmp/report.json" \
  pip setuptools "$tmp/src[dev,fleet]" >&2
"$tmp/venv/bin/python" scripts/lockfile.py write "$tmp/report.json"
