#!/usr/bin/env bash
# The checks CI runs (after scripts/setup.sh): the lock, lint, format, types, the wheel as a
# new user installs it, then the test suite.  Stops at the first that fails.
#
#   bash scripts/check.sh            # in .venv, which holds requirements.lock
#   bash scripts/check.sh --latest   # in .venv-latest: today's newest releases within
#                                    # pyproject's ranges, no lock; runs every check, prints
#                                    # which packages moved from the lock, which newer
#                                    # releases its bounds keep out, and what broke
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL="${MUJOCO_GL:-egl}"
# torch's OpenMP threads wait passively: on a busy machine they sleep instead of spinning
# (read when torch loads, so set before any test imports it; tests/conftest.py too)
export OMP_WAIT_POLICY="${OMP_WAIT_POLICY:-PASSIVE}"

step() { printf '== %s\n' "$*" >&2; }

latest=""; [ "${1:-}" = "--latest" ] && { latest=1; shift; }
[ $# -eq 0 ] || { echo "usage: bash scripts/check.sh [--latest]" >&2; exit 2; }
venv=.venv; [ -z "$latest" ] || venv=.venv-latest
broke=()

run() {  # NAME COMMAND...: stop at a failure, or under --latest note what broke and go on
  local name=$1; shift
  step "$name"
  if [ -z "$latest" ]; then "$@"; return; fi
  local log; log=$(mktemp)
  if ! "$@" 2>&1 | tee "$log"; then
    if [ "$name" = pytest ]; then
      broke+=("pytest: $(grep -E '^(FAILED|ERROR) ' "$log" | cut -d' ' -f2 | paste -sd' ' -)")
    else
      broke+=("$name: $(grep -m1 -E 'error|Error|would reformat|Found' "$log" || tail -1 "$log")")
    fi
  fi
  rm -f "$log"
}

if [ -z "$latest" ]; then
  step "lock"
  .venv/bin/python scripts/lockfile.py check --environment .venv/bin/python
else
  step "set-up without the lock ($venv)"
  rm -rf "$venv"
  python3 -m venv "$venv"
  quiet() { "$@" 2> >(grep -v 'is ignored: it is neither a file nor a directory' >&2); }
  quiet "$venv/bin/python" -m pip install -q --upgrade pip setuptools
  quiet "$venv/bin/python" -m pip install -q "torch==2.13.0"  # the CPU file on this disk
  quiet "$venv/bin/python" -m pip install -q -e ".[dev]"
  moved=$("$venv/bin/python" scripts/lockfile.py moved --environment "$venv/bin/python")
  held=$("$venv/bin/python" scripts/lockfile.py held 2> >(grep -v 'is ignored' >&2))
  export LOCK=  # check_wheel.sh: the wheel's dependencies resolved anew, as without a lock
fi
run "ruff check"          "$venv/bin/ruff" check .
run "ruff format --check" "$venv/bin/ruff" format --check .
run "mypy"                "$venv/bin/mypy"
run "wheel"               env VENV="$venv" bash scripts/check_wheel.sh
run "pytest"              "$venv/bin/python" -m pytest -q
[ -n "$latest" ] || exit 0

printf '\n== --latest: what moved from requirements.lock (locked -> newest)\n%s\n' "${moved:-nothing}"
printf "== --latest: newer releases that pyproject's bounds keep out\n%s\n" "${held:-none}"
if [ ${#broke[@]} -eq 0 ]; then
  echo "== --latest: nothing broke; bash scripts/lock.sh takes these releases into the lock"
  exit 0
fi
echo "== --latest: what broke"
printf '  %s\n' "${broke[@]}"
exit 1
