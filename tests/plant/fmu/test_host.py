"""The FMU under a plain C host with an empty environment: same outputs as under fmpy."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from plant.fmu.cosim import FmuPlant
from tests.plant.fmu.conftest import run_host, unpack

RAMP = (2e-4, -1e-4, -1.2e-3)


def _fmpy_ramp(fmu: Path, steps: int, seed: int) -> dict[str, object]:
    with FmuPlant(fmu, seed=seed) as p:
        start = p.start_position
        ramp = np.array(RAMP)
        for i in range(steps):
            a = (i + 1) / steps
            p.set_target(start + a * (ramp - start))
            p.step(1)
        return {
            "tcp": list(p.tcp_position),
            "force": p.force_along_l,
            "depth": p.insertion_depth,
            "inserted": p.inserted,
        }


@pytest.mark.parametrize("version", [2, 3])
def test_c_host_with_empty_environment_matches_fmpy(
    host: Path, fmu2: Path, fmu3: Path, tmp_path: Path, version: int
) -> None:
    fmu = fmu2 if version == 2 else fmu3
    d = unpack(fmu, tmp_path / "fmu")
    out = run_host(host, d, "--steps", "1500", "--seed", "3", "--ramp", *map(str, RAMP))
    ref = _fmpy_ramp(fmu, 1500, 3)
    assert out["fmi"] == version and out["mujoco_steps"] == 1500
    assert out["tcp"] == ref["tcp"]  # bit-identical: same binary, same calls
    assert out["force"] == ref["force"] and out["depth"] == ref["depth"]
    assert out["inserted"] == ref["inserted"]


def test_c_host_reads_crops(host: Path, fmu3: Path, tmp_path: Path) -> None:
    d = unpack(fmu3, tmp_path / "fmu")
    out = run_host(host, d, "--steps", "10", "--crops", "3")
    assert float(out["crop_ms"]) > 0


@pytest.mark.parametrize("version", [2, 3])
def test_two_instances_on_two_threads(
    host: Path, fmu2: Path, fmu3: Path, tmp_path: Path, version: int
) -> None:
    """One instance steps while another, on a second thread, fails in MuJoCo again and again.

    MuJoCo's log handler is process-wide.  Each error must reach the instance that caused it
    (logged under its name, fmiError from its doStep), the other instance's trajectory must
    stay bit-identical to a run alone, and when both are done the host's handler must be
    back.  The FMU once saved and restored the handler in every call: two overlapping calls
    then left its handler installed for good (this test failed 19 times in 20 that way).
    """
    fmu = fmu2 if version == 2 else fmu3
    good = unpack(fmu, tmp_path / "fmu")
    bad = unpack(fmu, tmp_path / "bad")
    xml = bad / "resources" / "model.xml"
    xml.write_text(re.sub(r'<size memory="[^"]*"/>', '<size memory="20K"/>', xml.read_text()))
    ramp = ("--steps", "1500", "--seed", "3", "--ramp", *map(str, RAMP))
    alone = run_host(host, good, *ramp)
    out = run_host(host, good, *ramp, "--threads", str(bad))
    assert out["mujoco_steps"] == 1500
    for key in ("tcp", "force", "depth", "inserted"):
        assert out[key] == alone[key], key
    assert out["bad_episodes"] >= 1
    assert out["bad_errors"] == out["bad_episodes"]  # every episode ended in fmiError ...
    assert out["mj_errors_bad"] == out["bad_errors"]  # ... logged once, for "bad"
    assert out["mj_errors_good"] == 0 and out["mj_errors_other"] == 0
    assert out["handler_restored"] is True
