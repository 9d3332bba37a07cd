"""PBVS in the loop on the turning eye-in-hand plant.

The estimator here is the simulator's truth (``SimulatorTruthEstimator``), which checks the
glue and the law, not a pose net: the errors must fall by ``1 - λT`` per iteration and the
camera end on ``r0``.  The pose net in the loop is the experiment's
(:mod:`plant.workflows.pbvs_alone`)."""

from __future__ import annotations

import itertools
import math

import cv2
import numpy as np
import pytest

from plant.cell.controllers.pbvs import (
    ABORTED,
    CONVERGED,
    PbvsLimits,
    PbvsSettings,
    PoseServo,
)
from plant.cell.pbvs_loop import (
    NetEstimator,
    SimulatorTruthEstimator,
    camera_truth,
    run_pbvs,
)
from plant.sim.eye_plant import EyePlant
from vsdata.cards import load_card
from vsdata.pose import inverse, pose_from_vector, thetau_from_rotation

SETTINGS = PbvsSettings(gain=5.0, period=0.1, max_steps=60)  # λT = 0.5


@pytest.fixture(scope="module")
def plant() -> EyePlant:
    return EyePlant(load_card("LED"))


def _start(plant: EyePlant, c0Tc: np.ndarray) -> np.ndarray:
    plant.reset()
    wTc0 = camera_truth(plant)
    tcp = plant.tcp_pose_of_camera(wTc0 @ c0Tc)
    plant.reset(tcp[:3, 3], tcp[:3, :3])
    return wTc0


def _servo(plant: EyePlant, settings: PbvsSettings = SETTINGS) -> PoseServo:
    return PoseServo(
        np.eye(4), PbvsLimits.from_card(plant.card), settings, hand_eye=inverse(plant.hand_eye)
    )


@pytest.mark.parametrize(
    "error",
    [
        (0.006, -0.004, 0.005, 0.0, 0.0, math.radians(10.0)),  # 4-DOF
        (0.003, 0.002, -0.002, math.radians(2.0), math.radians(-3.0), math.radians(5.0)),
    ],
    ids=["4dof", "6dof"],
)
def test_truth_in_the_loop_converges_on_r0(plant: EyePlant, error: tuple[float, ...]) -> None:
    start = pose_from_vector(error)
    wTc0 = _start(plant, start)
    before = inverse(wTc0) @ camera_truth(plant)
    assert np.allclose(before, start, atol=1e-9)
    out = run_pbvs(
        plant, _servo(plant), SimulatorTruthEstimator(plant, wTc0), wTc0, inference_time=0.005
    )
    assert out.status == CONVERGED and out.converged
    assert out.translation_error < SETTINGS.stop_translation
    assert out.rotation_error < SETTINGS.stop_rotation
    # the estimated error falls, by about 1 - λT = 0.5 an iteration once the screw is free
    errors = [t.step.error_translation for t in out.ticks]
    assert all(b < a for a, b in itertools.pairwise(errors))
    free = [t for t in out.ticks[2:] if not t.step.clamped and not t.step.done]
    assert free and all(
        b.step.error_translation / a.step.error_translation == pytest.approx(0.5, abs=0.05)
        for a, b in itertools.pairwise(free)
    )
    assert out.iterations < 20
    # each capture holds the exposure, each estimate the inference time; motion in between
    assert out.time.capture == pytest.approx(out.iterations * plant.card.robot.exposure_time)
    assert out.time.inference == pytest.approx(out.iterations * 0.005)
    assert out.time.motion > 0 and out.time.search == 0
    assert out.as_dict()["final_translation_mm"] < 0.2


def test_moves_stay_within_the_card_limits(plant: EyePlant) -> None:
    start = pose_from_vector((0.02, 0.0, 0.0, 0.0, 0.0, math.radians(25.0)))
    wTc0 = _start(plant, start)
    poses = []
    estimate = SimulatorTruthEstimator(plant, wTc0)

    def watching(view: np.ndarray) -> np.ndarray:
        poses.append((plant.time, plant.tcp_pose))
        return estimate(view)

    out = run_pbvs(plant, _servo(plant), watching, wTc0, inference_time=0.0)
    assert out.converged
    robot = plant.card.robot
    for (t0, a), (t1, b) in itertools.pairwise(poses):
        # between captures the TCP moved no faster than the limits allow on average
        assert np.linalg.norm(b[:3, 3] - a[:3, 3]) / (t1 - t0) <= robot.max_speed
        turn = np.linalg.norm(thetau_from_rotation(b[:3, :3] @ a[:3, :3].T))
        assert turn / (t1 - t0) <= robot.max_angular_speed


def test_an_unusable_estimate_aborts_at_once(plant: EyePlant) -> None:
    wTc0 = _start(plant, pose_from_vector((0.002, 0.0, 0.0, 0.0, 0.0, 0.0)))

    def nan(view: np.ndarray) -> np.ndarray:
        return np.full((4, 4), np.nan)

    out = run_pbvs(plant, _servo(plant), nan, wTc0, inference_time=0.0)
    assert out.status == ABORTED and out.iterations == 1
    assert out.reason is not None and "unusable estimate" in out.reason
    assert out.translation_error == pytest.approx(0.002, abs=1e-6)  # the robot did not move


def test_net_estimator_gives_the_pose_and_drops_the_tilt_of_a_4dof_model() -> None:
    import torch

    from models.architectures import PoseDeployModule, model_config, model_from_config
    from models.pose import TASK, PosePreprocessing, PoseRegressor
    from plant.errors import ControllerError

    torch.manual_seed(0)  # an untrained pose net: what matters is how its output is used
    net = model_from_config(model_config("compact", outputs=6, y_scale=(0.01,) * 3 + (0.3,) * 3))
    meta = {"task": TASK, "component": "LED-pose", "arch": "compact", "metrics": {}}
    regressor = PoseRegressor(
        PoseDeployModule(net).eval(), PosePreprocessing(32, tuple(map(tuple, np.eye(3)))), meta
    )
    view = np.random.default_rng(0).integers(0, 256, (32, 32, 3), dtype=np.uint8)
    y = np.asarray(regressor.predict(view), dtype=np.float64)
    assert np.allclose(NetEstimator(regressor)(view), pose_from_vector(y))
    four = y.copy()
    four[3:5] = 0.0
    assert y[3:5].any() and np.allclose(
        NetEstimator(regressor, dof=4)(view), pose_from_vector(four)
    )
    with pytest.raises(ControllerError, match="dof must be 4 or 6"):
        NetEstimator(regressor, dof=5)
    # a full capture is area-averaged to the net's views first, as EyePlant.eye_view does
    capture = np.random.default_rng(1).integers(0, 256, (96, 96, 3), dtype=np.uint8)
    small = cv2.resize(capture, (32, 32), interpolation=cv2.INTER_AREA)
    assert np.array_equal(NetEstimator(regressor)(capture), NetEstimator(regressor)(small))
