#!/usr/bin/env bash
# Set up pegvs on a fresh Debian machine: GL libraries for offscreen MuJoCo rendering and
# valgrind, a virtual environment in .venv holding exactly requirements.lock (every
# package's version and sha256, made by scripts/lock.sh from pyproject.toml), then the
# package itself, editable.  Idempotent: a second run installs nothing new, and removes
# what an older set-up installed that the lock does not name.
set -euo pipefail
cd "$(dirname "$0")/.."

python=${PYTHON:-python3}
"$python" scripts/lockfile.py target  # CPython 3.11 on x86_64, or one line and exit 2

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
# apt cannot pin them here: say which the renderer and the leak check run on
echo "setup.sh: Debian packages: $(dpkg-query -W -f='${Package} ${Version}, ' "${debs[@]}" | sed 's/, $//')" >&2

# pip, quiet but for what matters (this machine's configuration names index folders that
# do not all exist, and pip warns of each)
pip() {
  .venv/bin/python -m pip "$@" 2> >(grep -v 'is ignored: it is neither a file nor a directory' >&2)
}
[ -x .venv/bin/python ] || "$python" -m venv .venv
tmp=$(mktemp -d "${TMPDIR:-/tmp}/pegvs-setup.XXXXXX")
trap 'rm -rf "$tmp"' EXIT
grep '^pip==' requirements.lock >"$tmp/pip.txt"
pip install -q --require-hashes --no-deps -r "$tmp/pip.txt"  # the locked pip installs the rest
pip install -q --require-hashes --no-deps -r requirements.lock
extraneous=$(.venv/bin/python scripts/lockfile.py extraneous --environment .venv/bin/python | grep -vx pegvs || true)
if [ -n "$extraneous" ]; then
  echo "setup.sh: removing what requirements.lock does not name: $(echo $extraneous)" >&2
  # shellcheck disable=SC2086
  pip uninstall -q -y $extraneous
fi
pip install -q --no-deps --no-build-isolation -e .
echo "setup.sh: .venv holds requirements.lock ($(grep -c '^[a-z0-9]' requirements.lock) packages) and pegvs, editable" >&2
