"""``vsplant export-fmu --no-cameras``: an FMI 3.0 FMU without image outputs, for masters such as
OMSimulator that cannot read UInt8 arrays or Binary values."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from plant.errors import FmuError
from plant.fmu.cosim import FmuPlant

VSPLANT = "import sys; from plant.cli import main; sys.exit(main())"
SIMULATE = """
import sys
from fmpy import simulate_fmu
result = simulate_fmu(sys.argv[1], stop_time=0.05, output_interval=0.01)
print(",".join(result.dtype.names), len(result))
"""


@pytest.fixture(scope="module")
def fmu3_nc(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The LED card's FMI 3.0 FMU exported by the CLI with --no-cameras (world none)."""
    out = tmp_path_factory.mktemp("nocam") / "LED3nc.fmu"
    args = ["export-fmu", "--card", "LED", "--fmi", "3", "--seeds", "20", "--no-cameras"]
    args += ["--conditions", "none"]  # the clean world, as the fixture fmu3 it is held to
    res = subprocess.run(
        [sys.executable, "-c", VSPLANT, *args, "--out", str(out), "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["cameras"] is False and summary["fmi_version"] == 3
    return out


def test_declares_no_image_variables_and_validates(fmu3: Path, fmu3_nc: Path) -> None:
    assert validate_fmu(str(fmu3_nc)) == []
    md, md_cam = read_model_description(str(fmu3_nc)), read_model_description(str(fmu3))
    types = {v.type for v in md.modelVariables}
    assert "UInt8" not in types and "Binary" not in types
    assert not any(v.dimensions for v in md.modelVariables)
    names = [v.name for v in md.modelVariables]
    cam_names = [v.name for v in md_cam.modelVariables]
    assert names == [n for n in cam_names if not n.startswith("camera.")]
    assert any(n.startswith("camera.") for n in cam_names)
    assert md.guid != md_cam.guid
    assert "without camera outputs" in md.description


def test_a_master_reading_every_output_needs_no_gl(fmu3: Path, fmu3_nc: Path) -> None:
    """fmpy's simulate_fmu records every output by default; here no GL backend may open."""
    env = dict(os.environ, PEGVS_FMU_GL="none")  # neither EGL nor OSMesa may be opened
    runs = {
        f: subprocess.run(
            [sys.executable, "-c", SIMULATE, str(f)],
            capture_output=True,
            text=True,
            env=env,
            timeout=300,
        )
        for f in (fmu3_nc, fmu3)
    }
    ok = runs[fmu3_nc]
    assert ok.returncode == 0, ok.stderr
    columns, rows = ok.stdout.split()
    assert "tcp.x" in columns.split(",") and "camera" not in columns and int(rows) == 6
    # the same master on the FMU with cameras reads the crops, and so needs GL
    assert runs[fmu3].returncode != 0 and "no offscreen OpenGL" in runs[fmu3].stdout


def test_same_physics_and_crops_refused(
    fmu3: Path, fmu3_nc: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    tcp = []
    for fmu in (fmu3, fmu3_nc):
        with FmuPlant(fmu, seed=3) as p:
            start = p.start_position
            for i in range(300):
                p.set_target(start + (i + 1) / 300 * (np.array([2e-4, -1e-4, -1.2e-3]) - start))
                p.step(1)
            tcp.append(p.tcp_position.copy())
            assert p.has_cameras is (fmu == fmu3)
            if fmu == fmu3_nc:
                with pytest.raises(FmuError, match="exported without camera outputs"):
                    p.crops()
                with pytest.raises(Exception, match="status 3"):
                    p._fmu.getUInt8([1000], nValues=64 * 64 * 3)  # the core refuses it too
                assert "this FMU was exported without camera outputs" in capfd.readouterr().out
    assert np.array_equal(tcp[0], tcp[1])  # bit-identical: same binary, same calls
