"""FMU state: get/set/serialize; two instances in one process stay independent."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from plant import Plant
from plant.fmu.cosim import FmuPlant
from plant.sim.variation import sample_variation
from vsdata.cards import Card


def _advance(p: Plant | FmuPlant, target: tuple[float, float, float], n: int) -> np.ndarray:
    p.set_target(np.array(target))
    out = []
    for _ in range(n):
        p.step(1)
        out.append([p.time, *p.tcp_position, p.force_along_l])
    return np.array(out)


@pytest.mark.parametrize("version", [2, 3])
def test_state_roundtrip_continues_identically(fmu2: Path, fmu3: Path, version: int) -> None:
    fmu = fmu2 if version == 2 else fmu3
    with FmuPlant(fmu, seed=4) as a:
        _advance(a, (3e-4, 1e-4, -5e-4), 120)  # in contact with the board
        state = a.get_state()
        first = _advance(a, (0.0, 0.0, -1e-3), 150)
        a.set_state(state)
        again = _advance(a, (0.0, 0.0, -1e-3), 150)
    np.testing.assert_array_equal(first, again)
    # deserialized into a fresh instance of another seed: the state carries the variation too
    with FmuPlant(fmu, seed=9) as b:
        b.set_state(state)
        moved = _advance(b, (0.0, 0.0, -1e-3), 150)
    np.testing.assert_array_equal(first, moved)


def test_corrupt_state_is_refused(fmu2: Path) -> None:
    from plant.errors import FmuError

    with FmuPlant(fmu2) as a:
        state = a.get_state()
        with pytest.raises(FmuError, match="restoring the FMU state failed"):
            a.set_state(state[:40] + state[-8:])
        _advance(a, (0.0, 0.0, 1e-3), 5)  # still usable


def test_two_instances_in_one_process_are_independent(card: Card, fmu2: Path, fmu3: Path) -> None:
    refs = {}
    for seed in (1, 2):
        plant = Plant(card, sample_variation(card, seed))
        refs[seed] = np.vstack(
            [_advance(plant, (2e-4, -1e-4, -6e-4), 200), _advance(plant, (0.0, 0.0, 5e-4), 100)]
        )
    with (
        FmuPlant(fmu2, seed=1, instance_name="a") as a,
        FmuPlant(fmu3, seed=2, instance_name="b") as b,
    ):
        got: dict[int, list[np.ndarray]] = {1: [], 2: []}
        for target, n in (((2e-4, -1e-4, -6e-4), 200), ((0.0, 0.0, 5e-4), 100)):
            a.set_target(np.array(target))
            b.set_target(np.array(target))
            for _ in range(n):  # interleaved, step by step
                a.step(1)
                b.step(1)
                got[1].append(np.array([a.time, *a.tcp_position, a.force_along_l]))
                got[2].append(np.array([b.time, *b.tcp_position, b.force_along_l]))
    for seed in (1, 2):
        np.testing.assert_array_equal(np.array(got[seed]), refs[seed])
    assert not np.array_equal(refs[1], refs[2])
