"""FMI 3.0 camera crops rendered inside the FMU equal the Python plant's crops."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plant import Plant
from plant.errors import FmuError
from plant.fmu.cosim import FmuPlant
from plant.sim.variation import sample_variation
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


def _osmesa_available() -> bool:
    import ctypes.util

    return ctypes.util.find_library("OSMesa") is not None


@pytest.mark.skipif(not _osmesa_available(), reason="libOSMesa (Debian libosmesa6) not installed")
def test_osmesa_fallback_renders_the_same_crops(card: Card, fmu3: Path, tmp_path: Path) -> None:
    """In a process of its own: MuJoCo binds its GL functions once per process.  A second
    instance, made after the first is freed, renders on the first one's OSMesa context
    (kept idle, see pegvs_render.c) and must give the same bytes."""
    out = tmp_path / "crops.npy"
    script = (
        "import sys, numpy as np\n"
        "from plant.fmu.cosim import FmuPlant\n"
        "crops = []\n"
        "for _ in range(2):\n"
        "    with FmuPlant(sys.argv[1], seed=2, logging=True) as fmu:\n"
        "        fmu.set_target(np.array([3e-4, 2e-4, 4e-4]))\n"
        "        fmu.step(100)\n"
        "        crops.append(fmu.crops())\n"
        "np.save(sys.argv[2], np.stack(crops))\n"
    )
    env = dict(os.environ, PEGVS_FMU_GL="osmesa")
    res = subprocess.run(
        [sys.executable, "-c", script, str(fmu3), str(out)],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    assert "rendering with OSMesa" in res.stdout
    plant = Plant(card, sample_variation(card, 2))
    plant.set_target(np.array([3e-4, 2e-4, 4e-4]))
    plant.step(100)
    first, second = np.load(out)
    np.testing.assert_array_equal(second, first)
    diff = np.abs(first.astype(int) - plant.crops().astype(int))
    assert diff.max() <= 2
    plant.close()


def test_a_new_instance_renders_what_a_freed_one_did(fmu3: Path) -> None:
    crops = []
    for _ in range(2):
        with FmuPlant(fmu3, seed=2) as fmu:
            fmu.set_target(np.array([3e-4, 2e-4, 4e-4]))
            fmu.step(100)
            crops.append(fmu.crops())
    np.testing.assert_array_equal(crops[1], crops[0])
