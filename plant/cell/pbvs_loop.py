"""PBVS in the loop: the pose net's estimates drive the turning TCP.

:func:`run_pbvs` is the glue between a turning eye-in-hand plant (:class:`EyeInHandPlant`:
the Python :class:`plant.sim.eye_plant.EyePlant`, or the turning FMU through
:class:`plant.fmu.cosim.FmuPlant`), a pose
estimator (the pose net, :class:`NetEstimator`, or the simulator's truth,
:class:`SimulatorTruthEstimator`, for checking the loop and the law) and the pure
controller :class:`plant.cell.controllers.pbvs.PoseServo`.  Stop and go, one servo tick
per iteration, on the simulated clock of :class:`plant.cell.clock.SimClock`:

1. *capture*: the TCP held at its setpoint for the card's exposure time, then the
   eye-in-hand camera rendered at its full size (as :func:`plant.cell.loop.run_controller`
   holds a capture);
2. *inference*: the estimator maps the capture to ``c0Tc`` (the net on its ``r x r`` view
   of it, a refiner on the capture itself, :mod:`plant.cell.refine`); the robot holds for
   the estimator's time (measured, or ``inference_time``);
3. the servo's tick from the estimate and the robot's kinematic pose of the camera
   (``c0Tc`` of the measured TCP pose and the hand-eye transform);
4. *motion*: the screw ``(v, ω)`` (current camera frame) applied for the servo's period
   from the commanded pose, ``wTc ← wTc exp((v, ω) T)``, is the TCP's pose target; a
   :class:`plant.cell.rotation.PoseTracker` turns it into setpoints within the card's
   linear and angular limits every control period until the TCP rests on it.

The servo's period ``T`` is thus the step it commands per iteration (``λ T`` the share
of the error it removes), not a wall-clock rate.  The run ends when the servo converges
or aborts (or after ``max_time`` simulated seconds); the truth — the camera's pose from
the simulator, against the reference ``r0`` — is reported beside the estimates.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant.cell.clock import SimClock, TimeBreakdown
from plant.cell.controllers.pbvs import ABORTED, CONVERGED, PbvsStep, PoseServo
from plant.cell.loop import DEFAULT_CONTROL_PERIOD
from plant.cell.refine import PhotometricRefiner, Refinement
from plant.cell.rotation import PoseTracker
from plant.errors import ControllerError
from vsdata.camera import Camera
from vsdata.cards import Card
from vsdata.pose import (
    check_pose,
    exp_twist,
    homogeneous,
    inverse,
    pose_from_vector,
    thetau_from_rotation,
)
from vsdata.types import FloatArray

TIMED_OUT = "timed out"


class EyeInHandPlant(Protocol):
    """What :func:`run_pbvs` needs of a plant: the turning TCP with the eye-in-hand camera.

    :class:`plant.sim.eye_plant.EyePlant` and :class:`plant.fmu.cosim.FmuPlant` (of a
    ``--eye-in-hand`` export) have it.  ``eye_camera`` is the simulator's truth of the
    camera (evaluation only: :func:`camera_truth`); ``camera_pose`` is the robot's own
    kinematic pose of it (the measured TCP and the hand-eye transform), the one the servo
    is given.  A plant may also have ``eye_occlusion`` (the fraction of the view an
    occluder covers at the capture; taken as 0 where it has none)."""

    @property
    def card(self) -> Card: ...

    @property
    def time(self) -> float: ...

    @property
    def timestep(self) -> float: ...

    def step(self, n: int = 1) -> None: ...

    def set_pose_target(self, p: ArrayLike, rotation: ArrayLike) -> None: ...

    @property
    def tcp_pose(self) -> FloatArray: ...

    def camera_pose(self, tcp_pose: ArrayLike | None = None) -> FloatArray: ...

    def tcp_pose_of_camera(self, wTc: ArrayLike) -> FloatArray: ...

    def render_eye(self) -> NDArray[np.uint8]: ...

    def eye_view(self) -> NDArray[np.uint8]: ...

    def eye_camera(self) -> Camera: ...


class PoseEstimator(Protocol):
    """Maps the eye-in-hand capture (``uint8 [H, W, 3]`` at the card's image size) to
    ``c0Tc`` (4x4)."""

    def __call__(self, image: NDArray[np.uint8]) -> FloatArray: ...


class NetEstimator:
    """The pose net: :meth:`models.pose.PoseRegressor.predict` of the view as ``c0Tc``.

    A capture larger than the net's ``r x r`` views is area-averaged to them first, as
    :meth:`plant.sim.eye_plant.EyePlant.eye_view` and the one-image dataset do.
    ``dof=4`` keeps x, y, z and rz of the estimate and drops its tilt (``θu_x = θu_y =
    0``): a model trained on a 4-DOF draw has seen no tilt, and its tilt outputs are noise
    the servo would otherwise turn the camera by."""

    def __init__(self, regressor: Any, dof: int = 6) -> None:
        if dof not in (4, 6):
            raise ControllerError(f"dof must be 4 or 6, got {dof!r}")
        self.regressor = regressor
        self.dof = dof

    def __call__(self, image: NDArray[np.uint8]) -> FloatArray:
        r = int(self.regressor.resolution)
        view = image
        if image.ndim == 3 and image.shape[:2] != (r, r):
            view = np.asarray(cv2.resize(image, (r, r), interpolation=cv2.INTER_AREA), np.uint8)
        vector = np.asarray(self.regressor.predict(view), dtype=np.float64).reshape(6)
        if self.dof == 4:
            vector[3:5] = 0.0
        return pose_from_vector(vector)


class SimulatorTruthEstimator:
    """A ground-truth "regressor" for checking the loop and the law, never a method: it
    ignores the view and returns the camera's true ``c0Tc`` from the simulator (the pose
    of the plant's ``eye_camera`` in the reference camera ``wTc0``)."""

    def __init__(self, plant: EyeInHandPlant, reference: ArrayLike) -> None:
        self.plant = plant
        self.c0Tw = inverse(check_pose(reference, "reference wTc0"))

    def __call__(self, image: NDArray[np.uint8]) -> FloatArray:
        out: FloatArray = self.c0Tw @ camera_truth(self.plant)
        return out


def camera_truth(plant: EyeInHandPlant) -> FloatArray:
    """``wTc`` of the eye-in-hand camera as the simulator renders it (OpenCV axes)."""
    cam = plant.eye_camera()
    return homogeneous(cam.rotation, cam.position)


@dataclass(frozen=True)
class PbvsTick:
    """One iteration: the simulated time at the capture, the servo's answer, the
    estimate ``c0Tc`` it was given, the true ``c0Tc`` at the capture, the fraction of
    the eye-in-hand image an occluder covered and, with a refiner, its refinement."""

    t: float
    step: PbvsStep
    true_c0Tc: FloatArray
    estimate: FloatArray
    covered: float = 0.0
    refinement: Refinement | None = None


@dataclass(frozen=True)
class PbvsOutcome:
    """The result of one PBVS run."""

    status: str  # converged, aborted or timed out
    reason: str | None
    iterations: int  # servo ticks (captures)
    time: TimeBreakdown
    true_c0Tc: FloatArray  # the camera's final pose in the reference camera (truth)
    ticks: tuple[PbvsTick, ...] = field(default=(), repr=False)

    @property
    def converged(self) -> bool:
        """Whether the servo stopped on its own rule."""
        return self.status == CONVERGED

    @property
    def translation_error(self) -> float:
        """Final true distance of the camera from ``r0`` (m)."""
        return float(np.linalg.norm(self.true_c0Tc[:3, 3]))

    @property
    def rotation_error(self) -> float:
        """Final true angle of the camera from ``r0`` (rad)."""
        return float(np.linalg.norm(thetau_from_rotation(self.true_c0Tc[:3, :3])))

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary (mm, degrees, seconds)."""
        t = self.true_c0Tc[:3, 3]
        rot = thetau_from_rotation(self.true_c0Tc[:3, :3])
        return {
            "status": self.status,
            "reason": self.reason,
            "iterations": self.iterations,
            "time": self.time.as_dict(),
            "final_translation_mm": self.translation_error * 1e3,
            "final_lateral_mm": float(np.hypot(t[0], t[1])) * 1e3,
            "final_depth_mm": float(abs(t[2])) * 1e3,
            "final_rotation_deg": math.degrees(self.rotation_error),
            "final_rz_deg": math.degrees(abs(float(rot[2]))),
            "eye_covered_max": max((k.covered for k in self.ticks), default=0.0),
            "occluded_captures": sum(k.covered > 0 for k in self.ticks),
            "rejected": sum((k.step.reason or "").startswith("rejected") for k in self.ticks),
            "refined": sum(k.refinement is not None and k.refinement.accepted for k in self.ticks),
        }


def _steps(seconds: float, dt: float) -> int:
    return max(0, math.ceil(seconds / dt - 1e-9))


def run_pbvs(
    plant: EyeInHandPlant,
    servo: PoseServo,
    estimate: PoseEstimator | Callable[[NDArray[np.uint8]], FloatArray],
    reference: ArrayLike,
    *,
    control_period: float = DEFAULT_CONTROL_PERIOD,
    exposure_time: float | None = None,
    inference_time: float | None = None,
    max_time: float = 120.0,
) -> PbvsOutcome:
    """Run ``servo`` on ``plant`` from where the TCP rests now until it stops.

    ``reference`` is ``wTc0``, the camera at ``r0`` (the frame of the estimates);
    ``exposure_time`` defaults to the card's; ``inference_time`` (s) charges a fixed time
    per estimate instead of the measured one (reproducible runs).
    """
    wTc0 = check_pose(reference, "reference wTc0")
    c0Tw = inverse(wTc0)
    dt = plant.timestep
    n_control = max(1, round(control_period / dt))
    exposure = plant.card.robot.exposure_time if exposure_time is None else exposure_time
    if not (math.isfinite(exposure) and exposure >= 0):
        raise ControllerError(f"exposure time must be >= 0 s, got {exposure!r}")
    n_exposure = _steps(exposure, dt)
    period = servo.settings.period
    start = plant.tcp_pose
    tracker = PoseTracker.from_card(plant.card, start[:3, 3], start[:3, :3])
    clock = SimClock()
    ticks: list[PbvsTick] = []
    t_begin = plant.time
    servo.reset()
    if isinstance(estimate, PhotometricRefiner):
        estimate.reset()
    status, reason = TIMED_OUT, None
    while plant.time - t_begin < max_time:
        plant.set_pose_target(tracker.position, tracker.rotation)
        plant.step(n_exposure)
        clock.charge("capture", n_exposure * dt)
        t_capture = plant.time
        image = plant.render_eye()
        truth = c0Tw @ camera_truth(plant)
        began = time.perf_counter()
        est = estimate(image)
        spent = time.perf_counter() - began if inference_time is None else inference_time
        n_infer = _steps(spent, dt)
        plant.step(n_infer)
        clock.charge("inference", n_infer * dt)
        measured = c0Tw @ plant.camera_pose()
        step = servo.step(est, measured)
        covered = float(getattr(plant, "eye_occlusion", 0.0))
        refined = estimate.last if isinstance(estimate, PhotometricRefiner) else None
        ticks.append(
            PbvsTick(t_capture, step, truth, np.asarray(est, dtype=np.float64), covered, refined)
        )
        if step.done:
            status, reason = step.status, step.reason
            break
        setpoint = homogeneous(tracker.rotation, tracker.position)
        goal = plant.tcp_pose_of_camera(
            plant.camera_pose(setpoint) @ exp_twist(step.v, step.w, period)
        )
        tracker.aim(goal[:3, 3], goal[:3, :3])
        while not tracker.arrived and plant.time - t_begin < max_time:
            p, R = tracker.advance(n_control * dt)
            plant.set_pose_target(p, R)
            plant.step(n_control)
            clock.charge("motion", n_control * dt)
    final = c0Tw @ camera_truth(plant)
    return PbvsOutcome(status, reason, len(ticks), clock.breakdown(), final, tuple(ticks))


__all__ = [
    "ABORTED",
    "CONVERGED",
    "TIMED_OUT",
    "EyeInHandPlant",
    "NetEstimator",
    "PbvsOutcome",
    "PbvsTick",
    "PoseEstimator",
    "SimulatorTruthEstimator",
    "camera_truth",
    "run_pbvs",
]
