"""The FMU under a plain C host with an empty environment: same outputs, no memory growth."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from plant.fmu.cosim import FmuPlant
from tests.plant.fmu.conftest import unpack

RAMP = (2e-4, -1e-4, -1.2e-3)


def _host(host: Path, fmu_dir: Path, *args: str, timeout: float = 300) -> dict[str, object]:
    res = subprocess.run(
        ["env", "-i", str(host), str(fmu_dir), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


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
    out = _host(host, d, "--steps", "1500", "--seed", "3", "--ramp", *map(str, RAMP))
    ref = _fmpy_ramp(fmu, 1500, 3)
    assert out["fmi"] == version and out["mujoco_steps"] == 1500
    assert out["tcp"] == ref["tcp"]  # bit-identical: same binary, same calls
    assert out["force"] == ref["force"] and out["depth"] == ref["depth"]
    assert out["inserted"] == ref["inserted"]


def test_c_host_reads_crops(host: Path, fmu3: Path, tmp_path: Path) -> None:
    d = unpack(fmu3, tmp_path / "fmu")
    out = _host(host, d, "--steps", "10", "--crops", "3")
    assert float(out["crop_ms"]) > 0  # type: ignore[arg-type]


@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
def test_no_rss_growth_over_1000_cycles_and_1e5_steps(
    host: Path, fmu2: Path, fmu3: Path, tmp_path: Path, version: int
) -> None:
    d = unpack(fmu2 if version == 2 else fmu3, tmp_path / "fmu")
    few = _host(host, d, "--cycles", "100")
    many = _host(host, d, "--cycles", "1000")
    grow_few = int(few["rss_after_kib"]) - int(few["rss_before_kib"])  # type: ignore[call-overload]
    grow_many = int(many["rss_after_kib"]) - int(many["rss_before_kib"])  # type: ignore[call-overload]
    # The allocator's high-water mark settles within the first cycles; a leak would grow 10x.
    assert grow_many < grow_few + 2048, (few, many)
    assert grow_many < 8 * 1024
    run = _host(host, d, "--steps", "100000", "--ramp", *map(str, RAMP))
    assert int(run["mujoco_steps"]) == 100000  # type: ignore[call-overload]
    assert int(run["rss_end_kib"]) - int(run["rss_start_kib"]) < 1024  # type: ignore[call-overload]
