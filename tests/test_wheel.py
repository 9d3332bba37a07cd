"""The wheel carries what an install outside the checkout needs: the cards, the FMU's C
sources, the bag topic layout and every module of the tree.

The wheel is built (``pip wheel --no-deps --no-build-isolation``, no network) from a copy
of the tree in a temporary folder, so the checkout gets no ``build/`` or ``egg-info``.
``scripts/check.sh`` goes further: it installs the wheel with its dependencies in a fresh
virtual environment and runs ``vsplant`` from outside the checkout.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("vsdata", "models", "plant")
DATA_SUFFIXES = {".toml", ".c", ".h", ".md", ".xml"}


def _tree_files() -> list[Path]:
    """The files of the three packages that the wheel must carry (relative to the repo)."""
    files = []
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*")):
            if "__pycache__" in path.parts or not path.is_file():
                continue
            if path.suffix == ".py" or path.suffix in DATA_SUFFIXES:
                files.append(path.relative_to(REPO))
    return files


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The wheel of a copy of the tree."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build")
    for name in (*PACKAGES, "cards"):
        shutil.copytree(REPO / name, src / name, ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    out = tmp / "dist"
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q"]
    proc = subprocess.run([*cmd, "-w", str(out), str(src)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (whl,) = out.glob("pegvs-*.whl")
    return whl


def test_wheel_carries_the_cards_fmu_sources_and_topics(wheel: Path) -> None:
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        cards = sorted((REPO / "cards").glob("*.toml"))
        assert {c.stem for c in cards} >= {"PH", "LED", "C1", "DSUB", "C2"}
        for card in cards:
            assert z.read(f"vsdata/_cards/{card.name}") == card.read_bytes(), card.name
        c_sources = sorted((REPO / "plant" / "fmu" / "c").glob("*.[ch]"))
        assert any(p.suffix == ".h" for p in c_sources)
        for path in c_sources:
            assert z.read(f"plant/fmu/c/{path.name}") == path.read_bytes(), path.name
        topics = REPO / "plant" / "bags" / "TOPICS.md"
        assert z.read("plant/bags/TOPICS.md") == topics.read_bytes()
        missing = [str(p) for p in _tree_files() if p.as_posix() not in names]
        assert not missing, f"the wheel lacks {missing} (a new subpackage: pyproject.toml)"
        (entry_points,) = (n for n in names if n.endswith(".dist-info/entry_points.txt"))
        text = z.read(entry_points).decode()
    for line in (
        "vsplant = plant.cli:main",
        "vsdata = vsdata.cli:main",
        "vszoo = models.cli:main",
        "sim = plant.workflows.sim_source:SimSource",
        "bag = plant.bags.source:BagSource",
    ):
        assert line in text


def test_unpacked_wheel_finds_its_cards_and_fmu_sources(wheel: Path, tmp_path: Path) -> None:
    """Imported from the unpacked wheel, outside the checkout, the built-in cards and the C
    sources come from the wheel's own files."""
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as z:
        z.extractall(site)
    probe = (
        "import vsdata, plant.fmu._build as b; from vsdata.cards import load_card;"
        "print(vsdata.__file__); print(load_card('LED').path); print(b.C_DIR);"
        "print(sorted(p.name for p in b.C_DIR.glob('*.c')))"
    )
    env = {k: v for k, v in os.environ.items() if k != "PEGVS_CARDS"}
    env["PYTHONPATH"] = str(site)
    proc = subprocess.run(
        [sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    module, card, c_dir, c_files = proc.stdout.splitlines()
    assert Path(module).is_relative_to(site)
    assert Path(card) == site / "vsdata" / "_cards" / "LED.toml"
    assert Path(c_dir) == site / "plant" / "fmu" / "c"
    assert "pegvs_fmu.c" in c_files
