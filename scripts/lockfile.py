"""The set-up's lock, ``requirements.lock``: write it from pip's installation report, check
it against ``pyproject.toml`` and against an installed environment.

The lock is a pip requirements file with one line per package (``name==version
--hash=sha256:...``, then a comment naming its set: ``runtime``, what the wheel needs;
``build``, pip and the build backend; ``dev``, the tools and the extras), so that
``pip install --require-hashes --no-deps -r requirements.lock`` installs exactly it.  Its
header holds a fingerprint of ``pyproject.toml``'s dependency tables: a change to them
without a refreshed lock fails :func:`check` with one line that names the command to run.

    python scripts/lockfile.py write REPORT     # scripts/lock.sh: REPORT from pip --report
    python scripts/lockfile.py check [--environment PYTHON]
    python scripts/lockfile.py moved --environment PYTHON
    python scripts/lockfile.py extraneous --environment PYTHON
    python scripts/lockfile.py held         # newest releases pyproject's bounds keep out
    PYTHON scripts/lockfile.py target           # is PYTHON the lock's target?

Exit codes: 0 ok, 1 the lock or the environment does not match, 2 bad usage or input.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import tomllib
from dataclasses import dataclass
from pathlib import Path

try:
    from packaging.markers import Marker
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name
    from packaging.version import Version
except ImportError:  # a bare venv: pip's own copy of packaging
    from pip._vendor.packaging.markers import Marker  # type: ignore[no-redef]
    from pip._vendor.packaging.requirements import Requirement  # type: ignore[no-redef]
    from pip._vendor.packaging.utils import canonicalize_name  # type: ignore[no-redef]
    from pip._vendor.packaging.version import Version  # type: ignore[no-redef]

ROOT = Path(__file__).resolve().parent.parent
LOCK = ROOT / "requirements.lock"
PYPROJECT = ROOT / "pyproject.toml"
REFRESH = "bash scripts/lock.sh"
RESYNC = "bash scripts/setup.sh"
TOOLING = ("pip", "setuptools")
"""Locked beside the project's own requirements: the installer and the build backend."""
TARGET = "CPython 3.11 on x86_64 Linux"
TARGET_ENV = {
    "implementation_name": "cpython",
    "platform_python_implementation": "CPython",
    "python_version": "3.11",
    "python_full_version": "3.11.7",
    "implementation_version": "3.11.7",
    "platform_machine": "x86_64",
    "platform_system": "Linux",
    "sys_platform": "linux",
    "os_name": "posix",
    "platform_release": "",
    "platform_version": "",
}
"""The marker environment of the lock's target (what its requirements' markers see)."""
IDENTITY = ("implementation_name", "python_version", "platform_machine", "sys_platform")
"""The keys of :data:`TARGET_ENV` that a resolution must share to be the target's."""
FINGERPRINT = re.compile(r"^# pyproject-dependencies: sha256:([0-9a-f]{64})$", re.M)
LINE = re.compile(
    r"^(?P<name>[A-Za-z0-9._-]+)==(?P<version>\S+) --hash=sha256:(?P<sha>[0-9a-f]{64})"
    r" +# (?P<set>runtime|build|dev)$"
)


class LockError(Exception):
    """The lock, ``pyproject.toml`` or an environment does not match (exit 1)."""


class UsageError(Exception):
    """Bad input: a missing or malformed file (exit 2)."""


@dataclass(frozen=True)
class Pin:
    """One locked package: its canonical name, exact version, sha256 and set."""

    name: str
    version: str
    sha256: str
    set: str


# --- pyproject.toml -------------------------------------------------------------------------


def _pyproject(path: Path) -> dict:
    try:
        return tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise UsageError(f"cannot read {path}: {exc}") from None


def fingerprint(pyproject: dict) -> str:
    """sha256 of what the lock is resolved from: the dependency tables and :data:`TOOLING`."""
    project = pyproject.get("project", {})
    spec = {
        "dependencies": project.get("dependencies", []),
        "optional-dependencies": project.get("optional-dependencies", {}),
        "build-system": pyproject.get("build-system", {}).get("requires", []),
        "requires-python": project.get("requires-python", ""),
        "tooling": list(TOOLING),
    }
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()


def requirements(pyproject: dict) -> list[Requirement]:
    """Every requirement the set-up installs: the dependencies, every extra (a self-reference
    such as ``pegvs[fleet]`` expanded) and the build backend."""
    project = pyproject["project"]
    own = canonicalize_name(project["name"])
    extras = project.get("optional-dependencies", {})
    out = [Requirement(r) for r in project.get("dependencies", [])]
    out += [Requirement(r) for r in pyproject.get("build-system", {}).get("requires", [])]
    for name in sorted(extras):
        out += [Requirement(r) for r in extras[name]]
    return [r for r in out if canonicalize_name(r.name) != own]


# --- the lock file --------------------------------------------------------------------------


def read_lock(path: Path) -> tuple[str | None, dict[str, Pin]]:
    """The lock's fingerprint and its pins by canonical name."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise UsageError(f"cannot read {path}: {exc} (make it with {REFRESH})") from None
    m = FINGERPRINT.search(text)
    pins: dict[str, Pin] = {}
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        p = LINE.match(line)
        if p is None:
            raise UsageError(f"{path}:{n}: not a lock line (regenerate it with {REFRESH})")
        name = canonicalize_name(p["name"])
        pins[name] = Pin(name, p["version"], p["sha"], p["set"])
    return (m.group(1) if m else None), pins


def _holds(marker: Marker | None, env: dict[str, str], extra: str = "") -> bool:
    return marker is None or marker.evaluate({**env, "extra": extra})


def _closure(report: dict, roots: list[Requirement], env: dict[str, str]) -> set[str]:
    """The canonical names ``roots`` need, following each item's ``Requires-Dist`` (with the
    extras asked of it)."""
    meta = {canonicalize_name(i["metadata"]["name"]): i["metadata"] for i in report["install"]}
    taken: dict[str, set[str]] = {}  # name -> the extras followed
    todo = list(roots)
    while todo:
        req = todo.pop()
        name = canonicalize_name(req.name)
        scopes = ([] if name in taken else [""]) + sorted(set(req.extras) - taken.get(name, set()))
        if not scopes:
            continue
        taken.setdefault(name, set()).update(req.extras)
        for dep in meta.get(name, {}).get("requires_dist") or []:
            d = Requirement(dep)
            if any(_holds(d.marker, env, e) for e in scopes):
                todo.append(d)
    return set(taken)


def write(report_path: Path, lock_path: Path, pyproject_path: Path) -> int:
    """Write the lock from a ``pip install --dry-run --report`` of the set-up."""
    try:
        report = json.loads(report_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise UsageError(f"cannot read the pip report {report_path}: {exc}") from None
    pyproject = _pyproject(pyproject_path)
    own = canonicalize_name(pyproject["project"]["name"])
    env = report["environment"]
    if any(env.get(k) != TARGET_ENV[k] for k in IDENTITY):
        raise UsageError(f"the lock is for {TARGET}; the report is of {env}")
    items = [i for i in report["install"] if canonicalize_name(i["metadata"]["name"]) != own]
    cuda = sorted(n for i in items if (n := i["metadata"]["name"]).startswith("nvidia-"))
    if cuda:
        raise LockError(
            f"the resolution took a CUDA build of torch ({', '.join(cuda[:3])}, ...): the lock "
            "wants the CPU file torch==2.13.0 of this machine's disk"
        )
    project = next(i for i in report["install"] if canonicalize_name(i["metadata"]["name"]) == own)
    base = [
        Requirement(r)
        for r in project["metadata"].get("requires_dist", [])
        if _holds(Requirement(r).marker, env)
    ]
    runtime = _closure(report, base, env)
    lines = []
    for item in sorted(items, key=lambda i: canonicalize_name(i["metadata"]["name"])):
        name = canonicalize_name(item["metadata"]["name"])
        sha = (item["download_info"].get("archive_info") or {}).get("hashes", {}).get("sha256")
        if not sha:
            raise LockError(f"{name}: pip's report gives no sha256 (a directory or VCS source?)")
        version = Version(item["metadata"]["version"]).public  # torch 2.13.0+cpu: 2.13.0
        kind = "runtime" if name in runtime else "build" if name in TOOLING else "dev"
        lines.append(f"{name}=={version} --hash=sha256:{sha} # {kind}")
    header = [
        f"# The exact packages of the set-up, for {TARGET}; {len(lines)} packages.",
        f"# Generated by {REFRESH} from pyproject.toml with pip {report['pip_version']}: do not",
        "# edit.  scripts/setup.sh installs it with --require-hashes --no-deps; each line's",
        "# comment names its set (runtime: what the wheel needs; build: pip and the build",
        "# backend; dev: the tools and the extras).",
        f"# pyproject-dependencies: sha256:{fingerprint(pyproject)}",
    ]
    text = "\n".join([*header, *lines]) + "\n"
    fd, tmp = tempfile.mkstemp(prefix=".requirements.lock.", dir=lock_path.parent)
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.replace(tmp, lock_path)
    print(f"lockfile: wrote {lock_path.name} ({len(lines)} packages)", file=sys.stderr)
    return 0


# --- checks ---------------------------------------------------------------------------------


def check_lock(lock_path: Path, pyproject_path: Path) -> dict[str, Pin]:
    """The lock is fresh (its fingerprint) and satisfies every requirement of pyproject."""
    pyproject = _pyproject(pyproject_path)
    stamp, pins = read_lock(lock_path)
    if stamp != fingerprint(pyproject):
        raise LockError(
            f"{lock_path.name} is out of date with {pyproject_path.name}'s dependencies: "
            f"run {REFRESH}"
        )
    for req in requirements(pyproject):
        if not _holds(req.marker, TARGET_ENV):
            continue
        pin = pins.get(canonicalize_name(req.name))
        if pin is None:
            raise LockError(f"{lock_path.name} lacks {req.name} ({req}): run {REFRESH}")
        if not req.specifier.contains(pin.version, prereleases=True):
            raise LockError(
                f"{lock_path.name} has {pin.name}=={pin.version}, outside pyproject's {req}: "
                f"run {REFRESH}"
            )
    return pins


def installed(python: str) -> dict[str, str]:
    """``pip freeze --all --exclude-editable`` of the environment of ``python``: name to
    public version."""
    try:
        out = subprocess.run(
            [python, "-m", "pip", "freeze", "--all", "--exclude-editable"],
            capture_output=True, text=True, check=True, timeout=120,
        ).stdout  # fmt: skip
    except (OSError, subprocess.CalledProcessError) as exc:
        raise UsageError(f"cannot list the packages of {python}: {exc}") from None
    got = {}
    for line in out.splitlines():
        name, sep, version = line.partition("==")
        if not sep:
            raise LockError(f"{python} has a package installed not from an index: {line}")
        got[canonicalize_name(name)] = Version(version).public
    return got


def differences(pins: dict[str, Pin], got: dict[str, str]) -> list[str]:
    """What the environment has other than the lock: ``name locked -> installed``."""
    out = []
    for name in sorted(set(pins) | set(got)):
        want = pins[name].version if name in pins else None
        have = got.get(name)
        if want != have:
            out.append(f"{name} {want or '(not locked)'} -> {have or '(not installed)'}")
    return out


def check_environment(pins: dict[str, Pin], python: str, lock_name: str) -> None:
    """The environment of ``python`` holds exactly the lock."""
    diff = differences(pins, installed(python))
    if diff:
        raise LockError(
            f"the environment of {python} is not {lock_name} ({'; '.join(diff)}): run {RESYNC}"
        )


def held_back(pyproject_path: Path) -> list[str]:
    """The requirements whose newest release (``pip index versions``) their own range
    excludes: ``name newest (pyproject: range)``."""
    out = []
    for req in requirements(_pyproject(pyproject_path)):
        if not _holds(req.marker, TARGET_ENV) or not str(req.specifier):
            continue
        res = subprocess.run(
            [sys.executable, "-m", "pip", "index", "versions", req.name],
            capture_output=True, text=True, timeout=120, check=False,
        )  # fmt: skip
        m = re.match(r"^\S+ \((\S+)\)", res.stdout)
        if m and not req.specifier.contains(m.group(1), prereleases=True):
            out.append(f"{canonicalize_name(req.name)} {m.group(1)} (pyproject: {req.specifier})")
    return out


# --- command line ---------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    parser = argparse.ArgumentParser(prog="lockfile", description=__doc__.split("\n\n")[0])
    parser.add_argument("--lock", type=Path, default=LOCK, help="the lock (requirements.lock)")
    parser.add_argument("--pyproject", type=Path, default=PYPROJECT, help="pyproject.toml")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("target", help=f"exit 0 if this Python is the lock's ({TARGET}), else 2")
    w = sub.add_parser("write", help="write the lock from pip's --report JSON")
    w.add_argument("report", type=Path)
    c = sub.add_parser("check", help="the lock is fresh, satisfies pyproject; an environment is it")
    c.add_argument("--environment", metavar="PYTHON", help="also check this Python's packages")
    sub.add_parser("held", help="print the newest releases that pyproject's ranges keep out")
    for name, text in (
        ("moved", "print what an environment has other than the lock (locked -> installed)"),
        ("extraneous", "print the packages an environment has that the lock does not name"),
    ):
        s = sub.add_parser(name, help=text)
        s.add_argument("--environment", metavar="PYTHON", required=True)
    args = parser.parse_args(argv)
    try:
        if args.command == "target":
            here = f"Python {platform.python_version()} on {platform.machine()}"
            if sys.version_info[:2] != (3, 11) or platform.machine() != "x86_64":
                raise UsageError(f"the lock is for {TARGET}; {sys.executable} is {here}")
            return 0
        if args.command == "write":
            return write(args.report, args.lock, args.pyproject)
        if args.command == "check":
            pins = check_lock(args.lock, args.pyproject)
            if args.environment:
                check_environment(pins, args.environment, args.lock.name)
            print(f"lockfile: {args.lock.name} holds ({len(pins)} packages)", file=sys.stderr)
            return 0
        if args.command == "held":
            print("\n".join(held_back(args.pyproject)))
            return 0
        _, pins = read_lock(args.lock)
        got = installed(args.environment)
        if args.command == "moved":
            for line in differences(pins, got):
                print(line)
        else:
            for name in sorted(set(got) - set(pins)):
                print(name)
        return 0
    except LockError as exc:
        print(f"lockfile: {exc}", file=sys.stderr)
        return 1
    except UsageError as exc:
        print(f"lockfile: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
