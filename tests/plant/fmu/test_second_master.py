"""The FMI 2.0 FMU under a second, independent master: libcosim (Open Simulation Platform)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from plant.fmu.cosim import FmuPlant

libcosimpy = pytest.importorskip("libcosimpy", reason="libcosimpy (dev extra) not installed")

SEGMENTS = [((0.0, 0.0, 1.5e-3), 1), ((3e-4, -2e-4, -6e-4), 300), ((0.0, 0.0, -1.2e-3), 400)]
OUTPUTS = [11, 12, 13, 14, 15, 20]  # tcp.x/y/z, force, depth, sim_time


def _libcosim(fmu: Path, seed: int) -> list[list[float]]:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_step_size(step_size=1_000_000)  # 1 ms, in nanoseconds
    slave = CosimLocalSlave(fmu_path=str(fmu), instance_name="plant")
    idx = ex.add_local_slave(local_slave=slave)
    observer = CosimObserver.create_last_value()
    ex.add_observer(observer=observer)
    override = CosimManipulator.create_override()
    ex.add_manipulator(manipulator=override)
    ex.integer_initial_value(idx, 100, seed)
    rows = []
    for target, steps in SEGMENTS:
        override.slave_real_values(idx, [1, 2, 3], list(target))
        assert ex.step(steps)
        rows.append(list(observer.last_real_values(idx, OUTPUTS)))
        rows[-1].append(float(observer.last_boolean_values(idx, [16])[0]))
    return rows


def _fmpy(fmu: Path, seed: int) -> list[list[float]]:
    rows = []
    with FmuPlant(fmu, seed=seed) as p:
        for target, steps in SEGMENTS:
            p.set_target(np.array(target))
            for _ in range(steps):
                p.step(1)
            rows.append(
                [*p.tcp_position, p.force_along_l, p.insertion_depth, p.time, float(p.inserted)]
            )
    return rows


def test_libcosim_gives_the_same_outputs_as_fmpy(fmu2: Path) -> None:
    got = np.array(_libcosim(fmu2, 3))
    ref = np.array(_fmpy(fmu2, 3))
    np.testing.assert_array_equal(got, ref)
    assert ref[1, 3] > 1.0  # it pressed on the board: contact physics agree too
