"""Same seed, same commands: the FMU and the Python plant give the same trajectories."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from plant import Plant
from plant.cell.loop import spiral_insert
from plant.fmu.cosim import FmuPlant, run_cosim
from plant.sim.variation import sample_variation
from vsdata.cards import Card

TOL = 1e-9  # metres; the runs are in fact bit-identical


def _script(success: np.ndarray) -> list[tuple[np.ndarray, int]]:
    """TCP targets (world, m): free motion, contact on the board, pressing, into the holes."""
    return [
        (np.array([0.0, 0.0, 1.5e-3]), 50),
        (np.array([3e-4, -2e-4, 2e-4]), 150),
        (np.array([3e-4, -2e-4, -8e-4]), 200),
        (success + np.array([0.0, 0.0, 2e-4]), 200),
        (success + np.array([0.0, 0.0, -1.2e-3]), 250),
    ]


def _run(
    plant: Plant | FmuPlant, script: list[tuple[np.ndarray, int]], chunk: int = 1
) -> np.ndarray:
    rows = []
    for target, steps in script:
        plant.set_target(np.array(target))
        for _ in range(steps // chunk):
            plant.step(chunk)
            rows.append(
                [
                    plant.time,
                    *plant.tcp_position,
                    plant.force_along_l,
                    plant.insertion_depth,
                    float(plant.inserted),
                ]
            )
    return np.array(rows)


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("seed", [0, 7])
def test_scripted_trajectories_match(
    card: Card, fmu2: Path, fmu3: Path, version: int, seed: int
) -> None:
    plant = Plant(card, sample_variation(card, seed))
    script = _script(plant.true_success_tcp)
    ref = _run(plant, script)
    with FmuPlant(fmu2 if version == 2 else fmu3, seed=seed) as fmu:
        got = _run(fmu, script)
    assert got.shape == ref.shape
    assert np.abs(got[:, 1:4] - ref[:, 1:4]).max() <= TOL
    assert np.abs(got[:, 0] - ref[:, 0]).max() == 0.0  # the same number of mj_step calls
    np.testing.assert_allclose(got[:, 4:6], ref[:, 4:6], rtol=0, atol=1e-9)
    assert (got[:, 6] == ref[:, 6]).all()
    assert ref[-1, 6] == 1.0 and ref[:, 4].max() > 1.0  # the script did press and insert


def test_explicit_variation_parameters_match(card: Card, fmu2: Path) -> None:
    variation = sample_variation(card, 12345)  # not in the seed table: set value by value
    plant = Plant(card, variation)
    script = _script(plant.true_success_tcp)
    ref = _run(plant, script, chunk=5)
    with FmuPlant(fmu2, variation=variation) as fmu:
        got = _run(fmu, script, chunk=5)
        hole = fmu.true_hole
    assert np.abs(got[:, 1:4] - ref[:, 1:4]).max() <= TOL
    np.testing.assert_array_equal(hole, Plant(card, variation).true_hole)


def test_spiral_cosimulation_matches_python_plant(card: Card, fmu2: Path) -> None:
    offset = (3e-4, 2e-4)
    result = run_cosim(fmu2, "spiral", seed=3, offset=offset)
    plant = Plant(card, sample_variation(card, 3))
    start = result.start
    plant.reset(start)
    ref = spiral_insert(plant, card, start, record=True)
    got = result.outcome
    assert got.success == ref.success and got.attempts == ref.attempts
    assert got.trajectory is not None and ref.trajectory is not None
    assert len(got.trajectory) == len(ref.trajectory)
    assert np.abs(got.trajectory.tcp - ref.trajectory.tcp).max() <= TOL
    assert np.abs(got.trajectory.target - ref.trajectory.target).max() <= TOL
    assert got.time.total == pytest.approx(ref.time.total, abs=1e-12)
    np.testing.assert_array_equal(result.true_hole_offset, plant.true_hole)


def test_step_size_not_a_multiple_of_the_timestep(card: Card, fmu2: Path) -> None:
    """Rule: after a communication step ending at t the FMU has taken round(t / dt) steps."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(fmu2))
    d = extract(str(fmu2))
    f = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier="pegvs_plant")
    f.instantiate()
    f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    f.exitInitializationMode()
    f.setReal([1, 2, 3], [2e-4, 0.0, 5e-4])
    plant = Plant(card, sample_variation(card, 0))
    plant.set_target(np.array([2e-4, 0.0, 5e-4]))
    dt = plant.timestep
    h = 2.6e-3  # 2.6 timesteps
    t = 0.0
    done = 0
    for _ in range(40):
        f.doStep(t, h)
        t += h
        want = round(t / dt)
        plant.step(want - done)
        done = want
        (steps,) = f.getInteger([21])
        assert steps == done
        got = np.array(f.getReal([11, 12, 13, 20]))
        assert abs(got[3] - t) <= dt / 2 + 1e-12  # never more than half a step apart
        np.testing.assert_array_equal(got[:3], plant.tcp_position)
    f.terminate()
    f.freeInstance()
