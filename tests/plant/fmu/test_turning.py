"""The turning eye-in-hand export (``--eye-in-hand``): the model of the Python ``EyePlant``,
its rotation inputs, start rotation and outputs, its eye-in-hand image, its state; the
default export without any of it."""

from __future__ import annotations

import io
import json
import math
import re
import subprocess
import sys
import warnings
import zipfile
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest
from fmpy import dump, read_model_description
from fmpy.validation import validate_fmu

from plant.errors import FmuBuildError, FmuError
from plant.fmu import export_fmu
from plant.fmu._turning import compile_files, model_differences, turning_mjcf
from plant.fmu._variables import (
    ROTATION_LIMIT,
    VR_EYE,
    VR_EYE_BINARY,
    VR_EYE_COVERED,
    VR_ROT_TARGET,
    VR_START_ROT,
    VR_TCP_ROT,
)
from plant.fmu.cosim import FmuPlant
from plant.sim.eye_in_hand import card_seed
from plant.sim.eye_plant import EyePlant, rotation_xyz, turning_spec
from plant.sim.mjcf import build_mjcf
from plant.sim.variation import sample_variation
from vsdata.cards import Card, load_card

pytestmark = pytest.mark.slow

SEED = 3
# (position target, hinge angles in degrees, MuJoCo steps): a turn and a move, then another
MOVES = [
    ((0.002, -0.001, 0.095), (5.0, -3.0, 10.0), 40),
    ((0.002, -0.001, 0.095), (5.0, -3.0, 10.0), 160),
    ((-0.003, 0.004, 0.11), (-8.0, 6.0, -20.0), 250),
]


@pytest.fixture(scope="module")
def eye3(card: Card, fmu_dir: Path) -> Path:
    return export_fmu(card, 3, fmu_dir / "LED3-eye.fmu", n_seeds=8, world="none", eye_in_hand=True)


@pytest.fixture(scope="module")
def eye2(card: Card, fmu_dir: Path) -> Path:
    return export_fmu(card, 2, fmu_dir / "LED2-eye.fmu", n_seeds=8, world="none", eye_in_hand=True)


def _drive(p: EyePlant | FmuPlant, moves: list) -> list[np.ndarray]:
    """Per move: time, TCP position, hinge angles after its steps."""
    out = []
    for target, degrees, n in moves:
        p.set_pose_target(np.array(target), rotation_xyz(np.radians(degrees)))
        p.step(n)
        angles = p.tcp_angles if isinstance(p, FmuPlant) else p.data.qpos[3:6].copy()
        out.append(np.array([p.time, *p.tcp_position, *angles]))
    return out


def test_the_text_compiles_to_eye_plants_model(card: Card) -> None:
    xml, png = turning_mjcf(card)
    got = compile_files(xml, png)
    assert model_differences(got, turning_spec(card, card_seed(card)).compile()) == []
    with pytest.raises(FmuBuildError, match="no \\[eye_in_hand\\] section"):
        turning_mjcf(load_card("PH"))


@pytest.mark.parametrize("version", [2, 3])
def test_validates_and_declares_the_turning_variables(
    version: int, card: Card, eye2: Path, eye3: Path
) -> None:
    fmu = eye2 if version == 2 else eye3
    assert validate_fmu(str(fmu)) == []
    out = io.StringIO()
    with warnings.catch_warnings(record=True) as caught, redirect_stdout(out):
        warnings.simplefilter("always")
        dump(str(fmu))
    assert caught == [] and "warning" not in out.getvalue().lower()
    md = read_model_description(str(fmu))
    v = {x.name: x for x in md.modelVariables}
    for k, axis in enumerate(("rx", "ry", "rz")):
        target, measured = v[f"tcp.target.{axis}"], v[f"tcp.{axis}"]
        assert target.valueReference == VR_ROT_TARGET[k] and target.causality == "input"
        assert float(target.min) == -ROTATION_LIMIT and float(target.max) == ROTATION_LIMIT
        assert "Rx(rx) Ry(ry) Rz(rz)" in target.description and target.unit == "rad"
        assert measured.valueReference == VR_TCP_ROT[k] and measured.causality == "output"
        start = v[f"start.{axis}"]
        assert start.valueReference == VR_START_ROT[k] and start.causality == "parameter"
        assert start.variability == "fixed" and float(start.start) == 0.0
        assert float(start.min) == -ROTATION_LIMIT and float(start.max) == ROTATION_LIMIT
    # the old variables keep their names and value references
    assert v["target.x"].valueReference == 1 and v["tcp.z"].valueReference == 13
    assert v["seed"].valueReference == 100 and float(v["target.z"].max) == 0.2
    with zipfile.ZipFile(fmu) as zf:
        assert "resources/pcb.png" in zf.namelist()
        assert 'file="pcb.png"' in zf.read("resources/model.xml").decode()
        assert "hinges tcp_rx tcp_ry tcp_rz" in zf.read("resources/pegvs.cfg").decode()
    if version == 3:
        w, h = card.eye_in_hand.image_size  # type: ignore[union-attr]
        image = v["camera.eye.image"]
        assert image.type == "UInt8" and image.valueReference == VR_EYE
        assert [int(d.start) for d in image.dimensions] == [h, w, 3]
        assert v["camera.eye.image_bytes"].type == "Binary"
        assert v["camera.eye.image_bytes"].valueReference == VR_EYE_BINARY
        covered = v["camera.eye.covered"]
        assert covered.type == "Float64" and covered.valueReference == VR_EYE_COVERED
        assert covered.causality == "output" and "EVALUATION ONLY" in covered.description
        assert "camera.cam0.crop" in v  # the fixed cameras' crops are still there
    else:
        assert not any(name.startswith("camera.") for name in v)


def test_the_default_export_has_no_rotational_variables(card: Card, fmu2: Path, fmu3: Path) -> None:
    for fmu in (fmu2, fmu3):
        md = read_model_description(str(fmu))
        names = {x.name for x in md.modelVariables}
        assert not {
            n for n in names if n.startswith(("tcp.target", "tcp.r", "start.r", "camera.eye"))
        }
        assert all(x.valueReference < 5000 for x in md.modelVariables)
        with zipfile.ZipFile(fmu) as zf:
            assert "resources/pcb.png" not in zf.namelist()
            assert zf.read("resources/model.xml").decode() == build_mjcf(card)
            assert "hinges" not in zf.read("resources/pegvs.cfg").decode()
    with FmuPlant(fmu3) as f:
        assert not f.has_hinges and not f.has_eye
        with pytest.raises(FmuError, match="--eye-in-hand"):
            f.set_rotation_target([0.0, 0.0, 0.1])
        with pytest.raises(FmuError, match="--eye-in-hand"):
            f.render_eye()
        with pytest.raises(Exception, match="status 3"):  # the C core: no such variable
            f._fmu.setFloat64([VR_ROT_TARGET[0]], [0.1])


@pytest.mark.parametrize("version", [2, 3])
def test_turns_as_the_python_eye_plant(version: int, card: Card, eye2: Path, eye3: Path) -> None:
    """Same moves, same steps: the same time, TCP position and hinge angles bit for bit."""
    plant = EyePlant(card, sample_variation(card, SEED))
    try:
        ref = _drive(plant, MOVES)
    finally:
        plant.close()
    with FmuPlant(eye2 if version == 2 else eye3, seed=SEED) as fmu:
        np.testing.assert_array_equal(fmu.start_position, plant.start_position)
        got = _drive(fmu, MOVES)
        np.testing.assert_allclose(fmu.rotation_target, np.radians(MOVES[-1][1]), atol=1e-15)
    np.testing.assert_array_equal(np.array(got), np.array(ref))
    # it turned: within 1e-4 rad of the first target after 200 ms
    assert np.abs(got[1][4:] - np.radians(MOVES[1][1])).max() < 1e-4


@pytest.mark.parametrize("version", [2, 3])
def test_starts_at_rest_turned_as_the_python_eye_plant(
    version: int, card: Card, eye2: Path, eye3: Path
) -> None:
    """``start.rx/ry/rz`` as ``EyePlant.reset(p, rotation)``: the hinges at rest at those
    angles, their targets there, and the same trajectory from there bit for bit."""
    p = np.array([0.001, -0.002, 0.105])
    rotation = rotation_xyz(np.radians([6.0, -4.0, 12.0]))
    plant = EyePlant(card, sample_variation(card, SEED))
    try:
        plant.reset(p, rotation)
        with FmuPlant(
            eye2 if version == 2 else eye3, seed=SEED, start=p, start_rotation=rotation
        ) as fmu:
            np.testing.assert_array_equal(fmu.tcp_angles, plant.data.qpos[3:6])
            np.testing.assert_array_equal(fmu.start_angles, plant.data.qpos[3:6])
            np.testing.assert_array_equal(fmu.rotation_target, plant.data.ctrl[3:6])
            np.testing.assert_array_equal(fmu.tcp_rotation, plant.tcp_rotation)
            for q in (plant, fmu):
                q.step(50)  # at rest: nothing moves
            assert np.abs(fmu.tcp_angles - fmu.start_angles).max() < 1e-12
            np.testing.assert_array_equal(
                np.array(_drive(fmu, MOVES)), np.array(_drive(plant, MOVES))
            )
    finally:
        plant.close()


@pytest.mark.parametrize("version", [2, 3])
def test_bad_start_rotations_are_refused_at_initialisation(
    version: int, eye2: Path, eye3: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """Beyond the hinge range, NaN, or after initialisation: a logged error, as a bad start
    position is."""
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave

    fmu = eye2 if version == 2 else eye3
    limit = math.degrees(ROTATION_LIMIT)
    with pytest.raises(FmuError, match="initialising"):
        FmuPlant(fmu, start_rotation=rotation_xyz(np.radians([0.0, limit + 1.0, 0.0])))
    assert re.search(
        rf"start\.ry = [0-9.]+ rad \({limit + 1.0:g} deg\) rejected: outside the hinge range",
        capfd.readouterr().out,
    )
    md = read_model_description(str(fmu))
    unpacked = extract(str(fmu), str(tmp_path / "raw"))
    common = {"unzipDirectory": unpacked, "modelIdentifier": "pegvs_plant"}
    raw = (
        FMU2Slave(guid=md.guid, **common)
        if version == 2
        else FMU3Slave(guid=md.instantiationToken, **common)
    )
    raw.instantiate()
    set_real = raw.setReal if version == 2 else raw.setFloat64
    with pytest.raises(Exception, match="status 3"):
        set_real([VR_START_ROT[0]], [math.nan])
    assert "start.rx = nan rejected: not a finite number" in capfd.readouterr().out
    raw.freeInstance()
    with FmuPlant(fmu) as ok:  # after initialisation a start is no longer a parameter to set
        with pytest.raises(Exception, match="status 3"):
            ok._set_real([VR_START_ROT[2]], [0.1])
        assert "start.rz can only be set before initialization ends" in capfd.readouterr().out
        np.testing.assert_array_equal(ok.start_angles, [0.0, 0.0, 0.0])


def test_the_eye_image_is_the_python_eye_plants(card: Card, eye3: Path) -> None:
    plant = EyePlant(card, sample_variation(card, SEED))
    diffs = []
    try:
        with FmuPlant(eye3, seed=SEED) as fmu:
            images = [(fmu.render_eye(), plant.render_eye())]  # at r0
            for target, degrees, n in MOVES:
                for p in (plant, fmu):
                    p.set_pose_target(np.array(target), rotation_xyz(np.radians(degrees)))
                    p.step(n)
                images.append((fmu.render_eye(), plant.render_eye()))
            np.testing.assert_array_equal(fmu.render_eye(via="array"), images[-1][0])
            crops = fmu.crops()  # the fixed cameras' crops still match too
            np.testing.assert_array_equal(crops.shape, plant.crops().shape)
    finally:
        plant.close()
    w, h = card.eye_in_hand.image_size  # type: ignore[union-attr]
    for got, want in images:
        assert got.shape == want.shape == (h, w, 3)
        diffs.append(int(np.abs(got.astype(int) - want.astype(int)).max()))
    assert diffs == [0] * len(images), f"max abs differences {diffs}"
    assert not np.array_equal(images[0][0], images[-1][0])  # the view turned


def test_out_of_range_rotation_targets_are_errors(eye2: Path) -> None:
    limit = math.degrees(ROTATION_LIMIT)
    good = [limit - 1, -(limit - 1), 0.0]
    with FmuPlant(eye2, logging=True) as fmu:
        fmu.set_rotation_target(np.radians(good))
        # each bad one differs from the good targets in one angle: that one is refused
        for bad in ([limit + 1, good[1], 0], [good[0], -(limit + 1), 0], [*good[:2], 45.0]):
            with pytest.raises(FmuError, match="refused rotation target"):
                fmu.set_rotation_target(np.radians(bad))
        with pytest.raises(FmuError, match="refused rotation target"):
            fmu.set_rotation_target(np.radians([good[0], math.nan, 0.0]))
        np.testing.assert_allclose(fmu.rotation_target, np.radians(good), atol=1e-15)
        fmu.step(10)  # still usable


def test_the_state_holds_the_hinges(eye3: Path) -> None:
    turned = np.radians([-3.0, 1.0, 5.0])
    with FmuPlant(eye3, seed=SEED, start_rotation=rotation_xyz(turned)) as a:
        a.set_pose_target(np.array([0.0, 0.0, 0.1]), rotation_xyz(np.radians([4.0, 2.0, -6.0])))
        a.step(30)  # turning
        state = a.get_state()
        first = _drive(a, MOVES[2:])
        image = a.render_eye()
        a.set_state(state)
        again = _drive(a, MOVES[2:])
        np.testing.assert_array_equal(a.render_eye(), image)
    np.testing.assert_array_equal(np.array(first), np.array(again))
    with FmuPlant(eye3, seed=0) as b:  # a fresh instance takes the rotation targets too
        b.set_state(state)
        np.testing.assert_allclose(b.rotation_target, np.radians([4.0, 2.0, -6.0]), atol=1e-15)
        np.testing.assert_allclose(b.start_angles, turned, atol=1e-15)
        b.step(MOVES[2][2])  # no new target: it goes on to the saved one
        assert np.abs(b.tcp_angles - np.radians([4.0, 2.0, -6.0])).max() < 1e-4


def _vsplant(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "plant.cli", *args], capture_output=True, text=True, timeout=300
    )


def test_export_cli_eye_in_hand(tmp_path: Path) -> None:
    out = tmp_path / "eye.fmu"
    res = _vsplant(
        "export-fmu", "--card", "LED", "--fmi", "3", "--eye-in-hand", "--out", str(out), "--json"
    )
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["eye_in_hand"] is True and summary["world"] == "none"
    assert validate_fmu(str(out)) == []
    for args, message in (
        (("--card", "PH"), "no [eye_in_hand] section"),
        (("--card", "LED", "--conditions", "default,bogus"), "unknown condition"),
    ):
        bad = tmp_path / "bad.fmu"
        res = _vsplant("export-fmu", *args, "--eye-in-hand", "--out", str(bad))
        assert res.returncode == 2, res.stderr
        lines = [line for line in res.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and message in lines[0], res.stderr
        assert not bad.exists()
