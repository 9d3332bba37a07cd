"""The exported FMU: layout, validation by fmpy, build errors, the export CLI."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import warnings
import zipfile
from contextlib import redirect_stdout
from pathlib import Path

import mujoco
import pytest
from fmpy import dump, read_model_description
from fmpy.validation import validate_fmu

from plant.errors import FmuBuildError
from plant.fmu import export_fmu
from plant.sim.mjcf import build_mjcf
from vsdata.cards import Card


@pytest.mark.parametrize("version", [2, 3])
def test_fmpy_validation_passes_without_warnings(version: int, fmu2: Path, fmu3: Path) -> None:
    fmu = fmu2 if version == 2 else fmu3
    assert validate_fmu(str(fmu)) == []
    out = io.StringIO()
    with warnings.catch_warnings(record=True) as caught, redirect_stdout(out):
        warnings.simplefilter("always")
        dump(str(fmu))
    assert caught == []
    text = out.getvalue()
    assert "pegvs_LED" in text and "target.x" in text and "tcp.z" in text
    assert "warning" not in text.lower()


def test_layout_and_resources(card: Card, fmu2: Path, fmu3: Path) -> None:
    for fmu, platform in ((fmu2, "linux64"), (fmu3, "x86_64-linux")):
        with zipfile.ZipFile(fmu) as zf:
            names = set(zf.namelist())
            assert f"binaries/{platform}/pegvs_plant.so" in names
            assert any(n.startswith(f"binaries/{platform}/libmujoco.so.") for n in names)
            assert zf.read("resources/model.xml").decode() == build_mjcf(card)
            assert zf.read("resources/card.toml") == card.path.read_bytes()
            assert {"sources/pegvs_fmu.c", "sources/pegvs_fmu.h"} <= names
            so = zf.read(f"binaries/{platform}/pegvs_plant.so")
            assert b"$ORIGIN" in so  # rpath: libmujoco beside it
    with zipfile.ZipFile(fmu3) as zf:
        assert "sources/buildDescription.xml" in zf.namelist()


def test_variables_and_evaluation_marking(fmu2: Path, fmu3: Path) -> None:
    md2 = read_model_description(str(fmu2))
    md3 = read_model_description(str(fmu3))
    names2 = {v.name: v for v in md2.modelVariables}
    names3 = {v.name: v for v in md3.modelVariables}
    for name in (
        "target.x",
        "tcp.y",
        "force",
        "depth",
        "inserted",
        "seed",
        "variation.grasp_offset.x",
        "variation.cam1.rotation_error.z",
        "true_hole_offset.x",
    ):
        assert name in names2 and name in names3
    assert names2["target.z"].causality == "input"
    assert names2["seed"].causality == "parameter"
    assert names2["true_hole_offset.y"].causality == "output"
    assert "EVALUATION ONLY" in names2["true_hole_offset.y"].description
    crop = names3["camera.cam0.crop"]
    assert crop.type == "UInt8" and [int(d.start) for d in crop.dimensions] == [64, 64, 3]
    assert names3["camera.cam1.crop_bytes"].type == "Binary"
    covered = names3["camera.cam1.covered"]  # the covered fractions of occluders
    assert covered.type == "Float64" and covered.causality == "output"
    assert covered.valueReference == 3001 and "EVALUATION ONLY" in covered.description
    assert not any(n.startswith("camera.") for n in names2)
    xml2 = zipfile.ZipFile(fmu2).read("modelDescription.xml").decode()
    assert "<EvaluationOnly" in xml2 and "InitialUnknowns" in xml2


def test_bad_output_path_leaves_nothing(card: Card, tmp_path: Path) -> None:
    with pytest.raises(FmuBuildError, match="does not exist"):
        export_fmu(card, 2, tmp_path / "missing" / "x.fmu")
    with pytest.raises(FmuBuildError, match=r"\.fmu"):
        export_fmu(card, 2, tmp_path / "x.zip")
    with pytest.raises(FmuBuildError, match="2 or 3"):
        export_fmu(card, 4, tmp_path / "x.fmu")
    assert list(tmp_path.iterdir()) == []


def test_missing_compiler_is_one_clear_error(
    card: Card, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    with pytest.raises(FmuBuildError, match="no C compiler found"):
        export_fmu(card, 2, tmp_path / "x.fmu")
    monkeypatch.setenv("CC", "false")  # runs, fails: a compile error
    with pytest.raises(FmuBuildError, match="compiling the FMU failed"):
        export_fmu(card, 2, tmp_path / "x.fmu")
    assert not (tmp_path / "x.fmu").exists()


def _vsplant(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, MUJOCO_GL="egl")
    return subprocess.run(
        [sys.executable, "-m", "plant.cli", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=300,
    )


def test_export_cli(tmp_path: Path) -> None:
    out = tmp_path / "LED.fmu"
    res = _vsplant("export-fmu", "--card", "LED", "--fmi", "2", "--out", str(out), "--json")
    assert res.returncode == 0, res.stderr
    assert '"fmi_version": 2' in res.stdout and out.is_file()
    assert validate_fmu(str(out)) == []
    summary = json.loads(res.stdout)
    # the MuJoCo it links: the release that exported it, the library it carries
    assert summary["mujoco"] == mujoco.__version__
    with zipfile.ZipFile(out) as z:
        assert f"binaries/linux64/libmujoco.so.{mujoco.__version__}" in z.namelist()
    bad = _vsplant("export-fmu", "--card", "NOPE", "--out", str(tmp_path / "n.fmu"))
    assert bad.returncode == 2
    assert bad.stderr.startswith("vsplant export-fmu: error:") and "Traceback" not in bad.stderr
    bad = _vsplant("export-fmu", "--card", "LED", "--out", str(tmp_path / "nodir" / "n.fmu"))
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert _vsplant("export-fmu", "--card", "LED", "--fmi", "4", "--out", "x.fmu").returncode == 2
