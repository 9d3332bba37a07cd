"""The set-up's lock (``requirements.lock``, ``scripts/lockfile.py``): it is fresh and
satisfies ``pyproject.toml``; a dependency changed without a refreshed lock, a pin outside
its range and an environment other than the lock each fail with one line that names the
command to run."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "lockfile.py"


def _lockfile(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True, timeout=120
    )


@pytest.fixture
def copies(tmp_path: Path) -> tuple[Path, Path]:
    """Copies of pyproject.toml and requirements.lock to change."""
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    shutil.copy(REPO / "requirements.lock", tmp_path / "requirements.lock")
    return tmp_path / "pyproject.toml", tmp_path / "requirements.lock"


def _check(pyproject: Path, lock: Path) -> subprocess.CompletedProcess[str]:
    return _lockfile("--pyproject", pyproject, "--lock", lock, "check")


def test_the_committed_lock_holds() -> None:
    res = _lockfile("check")
    assert res.returncode == 0, res.stderr


def test_every_line_is_pinned_and_hashed_and_torch_is_the_cpu_pin() -> None:
    lines = [
        line
        for line in (REPO / "requirements.lock").read_text().splitlines()
        if line and not line.startswith("#")
    ]
    pattern = re.compile(r"^[a-z0-9.-]+==[^ +]+ --hash=sha256:[0-9a-f]{64} # (runtime|build|dev)$")
    assert all(pattern.match(line) for line in lines), [x for x in lines if not pattern.match(x)]
    names = {line.split("==")[0] for line in lines}
    assert {"pip", "setuptools", "mypy", "ruff", "pytest", "ray", "mujoco"} <= names
    assert not any(n.startswith("nvidia-") for n in names)
    assert any(line.startswith("torch==2.13.0 ") for line in lines)


def test_a_dependency_changed_without_a_new_lock_fails_naming_the_command(
    copies: tuple[Path, Path],
) -> None:
    pyproject, lock = copies
    text = pyproject.read_text()
    pyproject.write_text(text.replace('"rosbags>=0.10"', '"rosbags>=0.10", "tqdm>=4"'))
    res = _check(pyproject, lock)
    assert res.returncode == 1
    assert res.stderr.count("\n") == 1
    assert "out of date" in res.stderr and "run bash scripts/lock.sh" in res.stderr


def test_a_pin_outside_its_range_fails(copies: tuple[Path, Path]) -> None:
    """The fingerprint still matches (the lock edited by hand): the ranges are checked too."""
    pyproject, lock = copies
    text = lock.read_text()
    assert re.search(r"^mujoco==4\.1\.\d+ ", text, re.M)
    lock.write_text(re.sub(r"^mujoco==4\.1\.\d+ ", "mujoco==4.2.0 ", text, flags=re.M))
    res = _check(pyproject, lock)
    assert res.returncode == 1
    assert "mujoco==4.2.0, outside pyproject's mujoco" in res.stderr
    assert "run bash scripts/lock.sh" in res.stderr


def test_a_missing_package_and_a_malformed_line(copies: tuple[Path, Path]) -> None:
    pyproject, lock = copies
    text = lock.read_text()
    lock.write_text(re.sub(r"^rosbags==.*\n", "", text, flags=re.M))
    res = _check(pyproject, lock)
    assert res.returncode == 1 and "lacks rosbags" in res.stderr
    lock.write_text(text + "numpy>=2\n")
    res = _check(pyproject, lock)
    assert res.returncode == 2
    assert re.search(r"requirements\.lock:\d+: not a lock line", res.stderr)


def test_moved_lists_what_an_environment_has_other_than_the_lock(
    copies: tuple[Path, Path],
) -> None:
    """This test environment against a lock with numpy at another version and a package
    this environment lacks."""
    _, lock = copies
    text = lock.read_text()
    numpy = re.search(r"^numpy==(\S+) ", text, re.M)
    assert numpy
    fake = "not-a-package==1.0 --hash=sha256:" + "0" * 64 + " # dev\n"
    lock.write_text(text.replace(f"numpy=={numpy.group(1)} ", "numpy==0.0.1 ") + fake)
    res = _lockfile("--lock", lock, "moved", "--environment", sys.executable)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert f"numpy 0.0.1 -> {np.__version__}" in lines
    assert "not-a-package 1.0 -> (not installed)" in lines
