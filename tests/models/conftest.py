"""Fixtures of the zoo's tests: a drawn dataset, a quickly trained model, a rendered sim dataset."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from models import TrainResult, train
from tests.models.synth import write_dataset
from vsdata import Dataset

REPO = Path(__file__).resolve().parents[2]
LED_CARD = REPO / "cards" / "LED.toml"

SIM_INSERTIONS = 12  # the LED card's default collection: 8 train / 2 val / 2 test
SIM_SAMPLES = 100


@pytest.fixture(autouse=True, scope="session")
def _two_threads() -> None:
    """The machine has 2 cores shared with others: never use more."""
    torch.set_num_threads(min(2, os.cpu_count() or 1))


@pytest.fixture(scope="session")
def synth_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """6 insertions x 40 drawn samples at 32 px, with a stored 5/1 insertion split."""
    return write_dataset(tmp_path_factory.mktemp("synth") / "LED", insertions=6, samples=40)


@pytest.fixture(scope="session")
def trained(synth_root: Path) -> TrainResult:
    """A compact model trained for two epochs on the drawn dataset (registry tests)."""
    return train(synth_root, card="LED", max_epochs=2, leaky_contrast=False, progress=False)


def write_card(folder: Path, name: str, hole_mm: float, gate_fraction: float) -> Path:
    """A copy of the LED card under another name with another hole and gate."""
    text = LED_CARD.read_text()
    text = re.sub(r'(?m)^name = "LED"', f'name = "{name}"', text)
    text = re.sub(r'(?m)^diameter = "0.8 mm".*$', f'diameter = "{hole_mm} mm"', text)
    text = re.sub(r'(?m)^pad_diameter = "1.6 mm"', f'pad_diameter = "{hole_mm + 0.5} mm"', text)
    text = re.sub(r"(?m)^gate_fraction = .*$", f"gate_fraction = {gate_fraction}", text)
    path = folder / f"{name}.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="session")
def wide(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, TrainResult]:
    """A card WIDE (2 mm clearance, gate 1.8 mm) and a model of its drawn data: passes the gate."""
    folder = tmp_path_factory.mktemp("wide")
    card = write_card(folder, "WIDE", 2.5, 0.9)
    root = write_dataset(folder / "WIDE", insertions=6, samples=40, component="WIDE", seed=3)
    result = train(root, card=card, max_epochs=2, leaky_contrast=False, progress=False)
    return card, result


def _build_sim_with_source(out: Path) -> None:
    """``vsdata build --source sim``: the collector runs the spiral search and labels from it."""
    cmd = [
        sys.executable,
        "-m",
        "vsdata.cli",
        "build",
        "--source",
        "sim",
        "--card",
        "LED",
        "--insertions",
        str(SIM_INSERTIONS),
        "--samples",
        str(SIM_SAMPLES),
        "--out",
        str(out),
        "--quiet",
        # the learning tests hold the model to fixed figures of the clean world
        "--conditions",
        "none",
    ]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    if proc.returncode != 0:
        raise RuntimeError(f"vsdata build --source sim failed: {proc.stderr.strip()[-2000:]}")


@pytest.fixture(scope="session")
def sim_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The LED card's rendered dataset (12 x 100, built once per session by the sim source)."""
    out = tmp_path_factory.mktemp("sim") / "LED"
    _build_sim_with_source(out)
    ds = Dataset.open(out)
    assert len(ds) == SIM_INSERTIONS
    return out
