"""Fixtures: the LED card's FMUs (FMI 2.0 and 3.0), unpacked copies and the plain C host."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import zipfile
from pathlib import Path
from typing import Any

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from plant.fmu import export_fmu
from plant.fmu._build import C_DIR, find_toolchain
from vsdata.cards import Card, load_card


@pytest.fixture(scope="session")
def card() -> Card:
    return load_card("LED")


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fmu")


@pytest.fixture(scope="session")
def fmu2(card: Card, fmu_dir: Path) -> Path:
    """The clean world's FMI 2.0 FMU."""
    return export_fmu(card, 2, fmu_dir / "LED2.fmu", n_seeds=20, world="none")


@pytest.fixture(scope="session")
def fmu3(card: Card, fmu_dir: Path) -> Path:
    """The clean world's FMI 3.0 FMU."""
    return export_fmu(card, 3, fmu_dir / "LED3.fmu", n_seeds=20, world="none")


@pytest.fixture(scope="session")
def fmu2_all(card: Card, fmu_dir: Path) -> Path:
    """FMI 2.0, the world 'all' (every condition at the card's maximum)."""
    return export_fmu(card, 2, fmu_dir / "LED2-all.fmu", n_seeds=8, world="all")


@pytest.fixture(scope="session")
def fmu3_all(card: Card, fmu_dir: Path) -> Path:
    """FMI 3.0, the world 'all'."""
    return export_fmu(card, 3, fmu_dir / "LED3-all.fmu", n_seeds=8, world="all")


@pytest.fixture(scope="session")
def fmu3_default(card: Card, fmu_dir: Path) -> Path:
    """FMI 3.0, the world 'default' (drawn within the card's ranges)."""
    return export_fmu(card, 3, fmu_dir / "LED3-default.fmu", n_seeds=8, world="default")


def run_host(
    host: Path, fmu_dir: Path, *args: str, env: tuple[str, ...] = (), timeout: float = 300
) -> dict[str, Any]:
    """Run the C host on ``fmu_dir`` in an empty environment (plus ``env``); its JSON line."""
    res = subprocess.run(
        ["env", "-i", *env, str(host), str(fmu_dir), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert res.returncode == 0, res.stderr
    out: dict[str, Any] = json.loads(res.stdout.strip().splitlines()[-1])
    return out


def unpack(fmu: Path, dest: Path) -> Path:
    """Unzip ``fmu`` into ``dest`` (fresh)."""
    if dest.exists():
        shutil.rmtree(dest)
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(dest)
    for so in dest.glob("binaries/*/*.so*"):
        so.chmod(0o755)
    return dest


@pytest.fixture(scope="session")
def host(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The plain C host program, compiled here with the system compiler."""
    out = tmp_path_factory.mktemp("host") / "host"
    cc = find_toolchain().compiler
    subprocess.run(
        [
            cc,
            "-std=gnu11",
            "-O2",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-pthread",
            str(C_DIR / "host.c"),
            "-o",
            str(out),
            "-ldl",
        ],
        check=True,
        capture_output=True,
        text=True,
    )
    return out
