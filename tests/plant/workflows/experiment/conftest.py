"""A registry with a tiny deployed model of LED and of C1, trained on a few rendered insertions.

The models are barely trained (one epoch on 4 insertions x 6 samples): good enough to drive
the servo of the experiment's runner through the real registry, loader and network, not to
servo well.  The runner's tests use small initial errors, so the spiral ends quickly anyway.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from plant.cell.servo_model import ServoModel, load_servo
from plant.workflows.collect import collect
from vsdata.cards import load_card

CARDS = ("LED", "C1")


@pytest.fixture(autouse=True, scope="session")
def _two_threads() -> None:
    """The machine has 2 cores shared with others: never use more."""
    torch.set_num_threads(min(2, os.cpu_count() or 1))


@pytest.fixture(scope="session")
def registry(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``LED/1`` and ``C1/1``, each aliased ``deployed`` (forced: they are not trained)."""
    from models import Registry, train

    root = tmp_path_factory.mktemp("experiment")
    reg = Registry(root / "registry")
    for name in CARDS:
        data = root / name
        collect(load_card(name), data, insertions=4, samples=6, seed=11, progress=False)
        result = train(data, max_epochs=1, leaky_contrast=False, progress=False)
        reg.publish(result, alias="candidate")
        reg.promote(f"{name}@candidate", "deployed", force=True, reason="experiment tests")
    return root / "registry"


@pytest.fixture(scope="session")
def led_model(registry: Path) -> ServoModel:
    """``LED@deployed`` as the servo loads it."""
    return load_servo("LED@deployed", registry)
