"""FMI 3.0 camera crops rendered inside the FMU equal the Python plant's crops."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from plant import Plant
from plant.errors import FmuError
from plant.fmu.cosim import FmuPlant
from plant.variation import sample_variation
from vsdata.cards import Card

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("seed", [0, 5])
def test_crops_match_python_plant(card: Card, fmu3: Path, seed: int) -> None:
    plant = Plant(card, sample_variation(card, seed))
    poses = [
        ((0.0, 0.0, 1.5e-3), 1),
        ((4e-4, -3e-4, 6e-4), 120),  # off the hole, low
        ((2e-4, 1e-4, -5e-4), 150),  # pressing on the board
    ]
    with FmuPlant(fmu3, seed=seed) as fmu:
        for target, n in poses:
            plant.set_target(np.array(target))
            fmu.set_target(np.array(target))
            plant.step(n)
            fmu.step(n)
            ref = plant.crops()
            got = fmu.crops()
            assert got.shape == ref.shape == (card.cameras.count, 64, 64, 3)
            diff = np.abs(got.astype(int) - ref.astype(int))
            assert diff.max() <= 2, f"max abs pixel difference {diff.max()} at {target}"
            assert (diff > 0).mean() < 0.01
            # the UInt8 array output carries the same bytes as the Binary one
            np.testing.assert_array_equal(fmu.crops(via="array"), got)
    plant.close()


def test_fmi2_has_no_cameras(fmu2: Path) -> None:
    with FmuPlant(fmu2) as fmu, pytest.raises(FmuError, match="without cameras"):
        fmu.crops()
