#!/usr/bin/env bash
# The checks CI runs (after scripts/setup.sh): lint, format, types, the wheel as a new
# user installs it, then the test suite.  Stops at the first that fails.
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL="${MUJOCO_GL:-egl}"

step() { printf '== %s\n' "$*" >&2; }
step "ruff check";          .venv/bin/ruff check .
step "ruff format --check"; .venv/bin/ruff format --check .
step "mypy";                .venv/bin/mypy
step "wheel";               bash scripts/check_wheel.sh
step "pytest";              .venv/bin/python -m pytest -q
