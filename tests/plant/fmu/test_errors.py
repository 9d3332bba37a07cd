"""Bad inputs are rejected with a logged error; MuJoCo errors become fmi2Error, never an exit."""

from __future__ import annotations

import re
from pathlib import Path

import mujoco
import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave

from plant.errors import FmuError
from plant.fmu.cosim import FmuPlant
from plant.sim.variation import sample_variation
from tests.plant.fmu.conftest import unpack
from vsdata.cards import Card


@pytest.mark.parametrize("version", [2, 3])
def test_nan_and_out_of_range_targets_are_rejected(
    fmu2: Path, fmu3: Path, version: int, capfd: pytest.CaptureFixture[str]
) -> None:
    with FmuPlant(fmu2 if version == 2 else fmu3) as p:
        before = p.tcp_position
        with pytest.raises(FmuError, match="refused target"):
            p.set_target([float("nan"), 0.0, 0.0])
        with pytest.raises(FmuError, match="refused target"):
            p.set_target([0.0, 1.0, 0.0])  # a metre away: outside the workspace
        log = capfd.readouterr().out
        assert "target.x = nan rejected" in log
        assert "target.y = 1 m rejected: outside the workspace" in log
        p.set_target([0.0, 0.0, 1e-3])  # the instance stays usable
        p.step(10)
        assert np.isfinite(p.tcp_position).all() and not np.array_equal(before, p.tcp_position)


def test_bad_parameters_are_rejected(
    card: Card, fmu2: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(FmuError, match="initialising"):
        FmuPlant(fmu2, seed=999)  # not in the exported seed table (20 seeds)
    assert "seed 999 is not in this FMU's seed table" in capfd.readouterr().out
    v = sample_variation(card, 0)
    too_big = type(v)(**{**v.__dict__, "grasp_offset": (1.0, 0.0)})
    with pytest.raises(FmuError, match="initialising"):
        FmuPlant(fmu2, variation=too_big)
    assert "variation.grasp_offset.x = 1 rejected" in capfd.readouterr().out


def test_mujoco_error_is_an_fmi_error_not_an_exit(
    fmu2: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    """A model whose arena is too small for contacts: mj_stackAlloc calls mju_error."""
    d = unpack(fmu2, tmp_path / "small")
    xml = d / "resources" / "model.xml"
    xml.write_text(re.sub(r'<size memory="[^"]*"/>', '<size memory="20K"/>', xml.read_text()))
    monkeypatch.chdir(tmp_path)
    md = read_model_description(str(fmu2))
    f = FMU2Slave(guid=md.guid, unzipDirectory=str(d), modelIdentifier="pegvs_plant")
    f.instantiate()
    f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    f.exitInitializationMode()
    f.setReal([1, 2, 3], [5e-4, 3e-4, -1e-3])  # onto the board: contacts
    t, failed = 0.0, None
    for _ in range(400):
        try:
            f.doStep(t, 1e-3)
        except Exception as exc:  # fmpy raises on fmi2Error
            failed = exc
            break
        t += 1e-3
    assert failed is not None and "status 3 (error)" in str(failed)
    assert "MuJoCo error: mj_stackAlloc: out of memory" in capfd.readouterr().out
    f.reset()  # the instance can be reset after the error
    f.freeInstance()
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    # the host's own MuJoCo (Python bindings) still reports its errors as exceptions
    model = mujoco.MjModel.from_xml_string(xml.read_text())
    data = mujoco.MjData(model)
    data.qpos[:3] = (0.0, 0.0, 1.5e-3)
    data.ctrl[:3] = (5e-4, 3e-4, -1e-3)
    with pytest.raises(mujoco.FatalError, match="stack"):
        for _ in range(400):
            mujoco.mj_step(model, data)
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
