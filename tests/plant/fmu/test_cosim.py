"""``vsplant cosim`` and the servo path through the FMU's cameras."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plant import Plant
from plant.cell.controllers import SpiralSearch
from plant.cell.controllers.servo import ServoThenSpiral, VisualServo
from plant.cell.loop import run_controller
from plant.cell.motion import MotionLimits
from plant.fmu.cosim import FmuPlant
from plant.sim.variation import sample_variation
from vsdata import DatasetInfo
from vsdata.cards import Card


def _vsplant(*args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, MUJOCO_GL="egl")
    return subprocess.run(
        [sys.executable, "-m", "plant.cli", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )


def test_cosim_cli_spiral(fmu2: Path, tmp_path: Path) -> None:
    out = tmp_path / "run.json"
    res = _vsplant(
        "cosim",
        "--fmu",
        str(fmu2),
        "--controller",
        "spiral",
        "--seed",
        "2",
        "--offset-mm",
        "0.25",
        "-0.2",
        "--out",
        str(out),
        "--json",
    )
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["outcome"]["success"] is True and summary["written"] == str(out)
    data = json.loads(out.read_text())
    traj = data["outcome"]["trajectory"]
    assert len(traj["t"]) == len(traj["tcp"]) > 100
    assert data["outcome"]["attempts"] >= 1
    text = _vsplant(
        "cosim", "--fmu", str(fmu2), "--controller", "spiral", "--out", str(tmp_path / "b.json")
    )
    assert text.returncode == 0 and "inserted after" in text.stdout


def test_another_mujoco_is_said_in_one_line(
    fmu2: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The FMU runs the MuJoCo it carries; beside a Python of another release, opening it
    warns, and ``vsplant cosim`` says so in one line (and still runs)."""
    import warnings

    import mujoco

    from plant.fmu import MujocoVersionWarning, linked_mujoco

    assert linked_mujoco(fmu2) == mujoco.__version__
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the same release: no warning
        FmuPlant(fmu2, seed=0).close()
    monkeypatch.setattr(mujoco, "__version__", "3.2.7")
    with pytest.warns(MujocoVersionWarning, match=r"this Python has mujoco 3\.2\.7"):
        FmuPlant(fmu2, seed=0).close()
    run = (
        "import sys, mujoco; mujoco.__version__ = '3.2.7'; from plant.cli import main; "
        f"sys.exit(main(['cosim', '--fmu', {str(fmu2)!r}, '--controller', 'spiral', "
        f"'--out', {str(tmp_path / 'r.json')!r}]))"
    )
    res = subprocess.run(
        [sys.executable, "-c", run], capture_output=True, text=True, timeout=300, check=False
    )
    assert res.returncode == 0, res.stderr
    said = [line for line in res.stderr.splitlines() if "MuJoCo" in line]
    assert said == [
        f"vsplant: warning: {fmu2.name}: the FMU runs MuJoCo {linked_mujoco(fmu2)}, this Python "
        "has mujoco 3.2.7: its trajectories and images may differ from the Python plant's"
    ]


def test_cosim_cli_bad_input(fmu2: Path, tmp_path: Path) -> None:
    res = _vsplant(
        "cosim", "--fmu", str(fmu2), "--controller", "servo", "--out", str(tmp_path / "x.json")
    )
    assert res.returncode == 2 and "export with --fmi 3" in res.stderr
    assert "Traceback" not in res.stderr and not (tmp_path / "x.json").exists()
    res = _vsplant("cosim", "--fmu", str(tmp_path / "none.fmu"), "--controller", "spiral")
    assert res.returncode == 2 and res.stderr.startswith("vsplant cosim: error:")
    not_fmu = tmp_path / "bad.fmu"
    not_fmu.write_bytes(b"not a zip")
    res = _vsplant("cosim", "--fmu", str(not_fmu), "--controller", "spiral")
    assert res.returncode == 2 and "Traceback" not in res.stderr


def _brightness_regressor(crops: np.ndarray) -> np.ndarray:
    """A fixed, crop-dependent stand-in for a trained net: labels from image brightness."""
    c = crops.astype(np.float64)
    return (c[..., 0].mean(axis=(1, 2)) - c[..., 2].mean(axis=(1, 2))) * 1e-3


@pytest.mark.slow
def test_servo_through_fmu_cameras_matches_python_plant(card: Card, fmu3: Path) -> None:
    def controller(plant: Plant) -> ServoThenSpiral:
        info = DatasetInfo(
            component=card.name,
            cameras=plant.nominal_cameras,
            l=plant.l,
            h=plant.nominal_hole,
            resolution=card.cameras.resolution,
            crop_side=card.cameras.crop_side,
            source="sim",
        )
        servo = VisualServo(
            _brightness_regressor,
            info.U,
            info.f,
            info.z,
            info.resolution,
            plant.l,
            plant.nominal_hole,
            MotionLimits.from_card(card),
            inference_time=0.005,
        )
        return ServoThenSpiral(servo, lambda c: SpiralSearch.from_card(card, c, plant.l))

    ref_plant = Plant(card, sample_variation(card, 1))
    start = ref_plant.start_position + np.array([3e-4, 2e-4, 0.0])
    ref_plant.reset(start)
    ref = run_controller(ref_plant, controller(ref_plant), start=start)
    with FmuPlant(fmu3, seed=1, start=start) as fmu:
        got = run_controller(fmu, controller(ref_plant), start=start)  # type: ignore[arg-type]
    assert got.captures == ref.captures == 3
    assert got.success == ref.success
    assert got.trajectory is not None and ref.trajectory is not None
    servo_got = np.array(got.info["servo"]["predictions"])
    servo_ref = np.array(ref.info["servo"]["predictions"])
    np.testing.assert_allclose(servo_got, servo_ref, atol=2e-5)  # crops agree to a grey level
    n = min(len(got.trajectory), len(ref.trajectory))
    assert np.abs(got.trajectory.tcp[:n] - ref.trajectory.tcp[:n]).max() < 1e-5


@pytest.mark.slow
def test_continuous_servo_through_fmu_cameras_matches_python_plant(card: Card, fmu3: Path) -> None:
    """Captures while moving: the FMU renders the card's sub-frames along the moving TCP
    and averages them as the Python plant does (motion blur), and outputs the
    mid-exposure time; so the two runs agree."""
    from plant.cell.controllers.chain import Chain
    from plant.cell.controllers.continuous import ContinuousServo

    assert card.cameras.subframes > 1

    def controller(plant: Plant) -> Chain:
        info = DatasetInfo(
            component=card.name,
            cameras=plant.nominal_cameras,
            l=plant.l,
            h=plant.nominal_hole,
            resolution=card.cameras.resolution,
            crop_side=card.cameras.crop_side,
            source="sim",
        )
        servo = ContinuousServo(
            _brightness_regressor,
            info.U,
            info.f,
            info.z,
            info.resolution,
            plant.l,
            plant.nominal_hole,
            MotionLimits.from_card(card),
            inference_time=0.005,
            max_captures=3,
        )
        return Chain(
            [("continuous", servo)],
            lambda c: SpiralSearch.from_card(card, c, plant.l),
            plant.l,
            plant.nominal_hole,
        )

    ref_plant = Plant(card, sample_variation(card, 1))
    start = ref_plant.start_position + np.array([3e-4, 2e-4, 0.0])
    ref_plant.reset(start)
    ref = run_controller(ref_plant, controller(ref_plant), start=start)
    with FmuPlant(fmu3, seed=1, start=start) as fmu:
        got = run_controller(fmu, controller(ref_plant), start=start)  # type: ignore[arg-type]
        fmu_capture_time = fmu.capture_time
    assert got.captures == ref.captures >= 2
    assert got.time.capture == ref.time.capture == 0.0  # nothing held the robot
    assert got.success == ref.success
    got_info, ref_info = got.info["continuous"], ref.info["continuous"]
    np.testing.assert_allclose(got_info["capture_times"], ref_info["capture_times"], atol=1e-12)
    assert fmu_capture_time == pytest.approx(ref_info["capture_times"][-1], abs=1e-12)
    np.testing.assert_allclose(
        np.array(got_info["predictions"]), np.array(ref_info["predictions"]), atol=2e-5
    )
    assert got.trajectory is not None and ref.trajectory is not None
    n = min(len(got.trajectory), len(ref.trajectory))
    assert np.abs(got.trajectory.tcp[:n] - ref.trajectory.tcp[:n]).max() < 1e-5


def test_the_fmu_blurs_a_moving_exposure_as_the_python_plant(card: Card, fmu3: Path) -> None:
    """One exposure while the TCP sweeps 0.3 mm: the FMU's blurred crops equal the Python
    plant's within a grey level, and differ from a still crop."""
    from plant.cell.loop import _Exposure

    ref = Plant(card, sample_variation(card, 1))
    start = ref.start_position + np.array([0.0, 0.0, -1.0e-3])
    ref.reset(start)
    n = round(card.robot.exposure_time / ref.timestep)
    with FmuPlant(fmu3, seed=1, start=start) as fmu:
        out = []
        for plant in (ref, fmu):
            plant.step(20)
            plant.set_target(start + np.array([0.3e-3, 0.0, 0.0]))
            exposure = _Exposure(plant, n, card.cameras.subframes)  # type: ignore[arg-type]
            exposure.run(n + 5)
            assert exposure.done
            crops, t_mid = exposure.finish()
            out.append((crops.astype(np.int16), t_mid))
        fmu_time = fmu.capture_time
        still = fmu.end_exposure()  # the last exposure's, not re-rendered
    (a, ta), (b, tb) = out
    assert ta == tb == pytest.approx(fmu_time, abs=1e-12)
    assert np.abs(a - b).max() <= 1
    np.testing.assert_array_equal(still, b.astype(np.uint8))
    ref.set_target(start + np.array([0.3e-3, 0.0, 0.0]))
    assert np.abs(ref.crops().astype(np.int16) - a).max() > 10  # blurred, not the still
