"""Pose-based visual servoing (Bateux et al. Eq. 8) as a pure, safe controller.

The law, in ViSP's convention (``vpServo`` with the features ``vpFeatureTranslation``
of ``cdMc`` and ``vpFeatureThetaU`` of ``cdRc``, ``vpServo::EYEINHAND_CAMERA``):
with ``c*Tc = (c*Rc, c*tc)`` the current camera ``c`` expressed in the desired one
``c*`` and ``θu`` the angle-axis of ``c*Rc``, the camera's velocity screw, *expressed
in the current camera frame* ``c``, is

    ``v = −λ c*Rcᵀ c*tc``   (m/s),      ``ω = −λ θu``   (rad/s).

Then ``d(c*tc)/dt = c*Rc v = −λ c*tc`` and ``d(θu)/dt = L_θu ω = −λ θu`` (``L_θu θu =
θu``): both errors fall as ``exp(−λ t)``, the camera's centre on a straight line in
``c*``.  The desired pose comes from the network as the paper does:
``c*Tc = (c0Tc*)⁻¹ c0Tc`` with ``c0Tc* = net(I*)`` and ``c0Tc = net(I)``.

Safety (issue 12 §5) — each step is

* clamped: the screw scaled as a whole (its direction kept) so that the TCP's speed and
  the angular speed stay within the card's ``[robot]`` limits, then moved from the last
  command by at most the acceleration limits times the period;
* kept in a bounded workspace: a step that would take the robot's own (kinematic) pose
  of the camera further than ``workspace_radius`` / ``workspace_angle`` from the
  reference pose ``r0`` aborts instead;
* aborted when the estimates diverge (the error grows to ``divergence_factor`` times its
  smallest value for ``divergence_steps`` ticks running, or the estimate jumps by more
  than the robot moved: ``jump_translation`` / ``jump_rotation``), or leave the
  distribution the model was trained on (any DOF of ``c0Tc`` beyond ``ood_sigmas``
  standard deviations of the training draw).  A jump or an estimate out of the
  distribution is first rejected as an outlier: the robot holds (a zero screw, status
  still ``running``, the reason ``rejected: ...``) and the next capture is judged against
  the last estimate accepted; ``outlier_retries`` rejections in a row, and the next one
  aborts (a light or an occluder that passes is ridden out, one that stays is not).

Fusion (``fuse = N > 1``): the robot's kinematics are exact between captures and the
net's estimates are not, so the servo steers on the mean of the last ``N`` accepted
corrections ``C = c0Tc_estimated (c0Tc_measured)⁻¹`` (translations averaged, rotations
through the mean θu of ``C R₀ᵀ``) applied to the current measured pose: the board's
displacement seen through ``N`` captures instead of one.  ``N = 1`` is the plain law.

An aborted start is a failure; the cell falls back to the spiral.  The controller works
on poses: :func:`plant.cell.pbvs_loop.run_pbvs` runs it on the Python plant's turning TCP
(:class:`plant.sim.eye_plant.EyePlant`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from plant.errors import ControllerError
from vsdata.cards import Card
from vsdata.errors import PoseError
from vsdata.pose import (
    check_pose,
    exp_twist,
    homogeneous,
    inverse,
    pose_vector,
    rotation_from_thetau,
    thetau_from_rotation,
)
from vsdata.types import FloatArray

RUNNING, CONVERGED, ABORTED = "running", "converged", "aborted"


def pbvs_twist(cdTc: ArrayLike, gain: float) -> tuple[FloatArray, FloatArray]:
    """Eq. 8: the camera screw ``(v, ω)`` in the current camera frame, ``v = −λ c*Rcᵀ c*tc``,
    ``ω = −λ θu(c*Rc)``."""
    T = check_pose(cdTc, "cdTc")
    v: FloatArray = -gain * (T[:3, :3].T @ T[:3, 3])
    w: FloatArray = -gain * thetau_from_rotation(T[:3, :3])
    return v, w


@dataclass(frozen=True)
class PbvsLimits:
    """Speed and acceleration limits of the TCP: linear (m/s, m/s²) and angular (rad/s,
    rad/s²)."""

    max_speed: float
    max_acceleration: float
    max_angular_speed: float
    max_angular_acceleration: float

    def __post_init__(self) -> None:
        for name in (
            "max_speed",
            "max_acceleration",
            "max_angular_speed",
            "max_angular_acceleration",
        ):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0:
                raise ControllerError(f"PBVS limit {name} must be positive, got {value!r}")

    @classmethod
    def from_card(cls, card: Card) -> PbvsLimits:
        """The limits of the card's ``[robot]`` section."""
        r = card.robot
        return cls(r.max_speed, r.max_acceleration, r.max_angular_speed, r.max_angular_acceleration)


@dataclass(frozen=True)
class PbvsSettings:
    """Gain, period, stop rule and the safety bounds of :class:`PoseServo`."""

    gain: float = 1.0  # λ, 1/s
    period: float = 0.05  # control period, s (one capture + inference per tick)
    stop_translation: float = 0.2e-3  # m: converged when |c*tc| and θ fall below both
    stop_rotation: float = math.radians(0.1)
    max_steps: int = 400
    workspace_radius: float = 0.05  # m from the reference camera pose r0
    workspace_angle: float = math.radians(45.0)
    divergence_factor: float = 2.0
    divergence_steps: int = 5
    jump_translation: float = 0.01  # m: estimate moved this much more than the robot did
    jump_rotation: float = math.radians(5.0)
    outlier_retries: int = 2  # estimates rejected in a row (the robot holding) before an abort
    fuse: int = 1  # accepted estimates fused through the robot's kinematics (1: the last alone)
    # Standard deviations of the training draw of c0Tc: (tx, ty, tz) m, (θux, θuy, θuz) rad;
    # None: no distribution check.
    sigma: tuple[float, float, float, float, float, float] | None = None
    ood_sigmas: float = 5.0

    def __post_init__(self) -> None:
        positive = (
            "gain",
            "period",
            "stop_translation",
            "stop_rotation",
            "workspace_radius",
            "workspace_angle",
            "jump_translation",
            "jump_rotation",
            "ood_sigmas",
        )
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise ControllerError(f"PBVS setting {name} must be positive, got {value!r}")
        if self.divergence_factor <= 1:
            raise ControllerError("PBVS setting divergence_factor must exceed 1")
        if self.max_steps < 1 or self.divergence_steps < 1:
            raise ControllerError("PBVS settings max_steps and divergence_steps must be >= 1")
        if self.outlier_retries < 0:
            raise ControllerError("PBVS setting outlier_retries must be >= 0")
        if self.fuse < 1:
            raise ControllerError("PBVS setting fuse must be >= 1")
        if self.sigma is not None and (
            len(self.sigma) != 6 or not all(math.isfinite(s) and s > 0 for s in self.sigma)
        ):
            raise ControllerError(
                f"PBVS setting sigma: expected 6 positive numbers, got {self.sigma}"
            )


@dataclass(frozen=True)
class PbvsStep:
    """One tick's answer: the clamped camera screw to apply for one period, the status
    (``running``, ``converged``: stop, ``aborted``: stop and fall back) and why."""

    v: FloatArray  # m/s, current camera frame
    w: FloatArray  # rad/s, current camera frame
    status: str
    reason: str | None
    error_translation: float  # |c*tc| estimated, m
    error_rotation: float  # θ of c*Rc estimated, rad
    clamped: bool = False
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def done(self) -> bool:
        """Whether the servo stopped (converged or aborted)."""
        return self.status != RUNNING


def _screw_scale(v: FloatArray, w: FloatArray, lever: FloatArray, lin: float, ang: float) -> float:
    """The largest ``s <= 1`` with ``|s (v + ω × lever)| <= lin`` and ``|s ω| <= ang``."""
    speed = float(np.linalg.norm(v + np.cross(w, lever)))
    turn = float(np.linalg.norm(w))
    s = 1.0
    if speed > lin:
        s = min(s, lin / speed)
    if turn > ang:
        s = min(s, ang / turn)
    return s


class PoseServo:
    """PBVS from pose estimates to a desired pose, one tick at a time (no I/O).

    ``desired`` is ``c0Tc*`` (from ``net(I*)``); at each tick :meth:`step` takes the
    estimate ``c0Tc`` (from ``net(I)``) and the robot's own kinematic pose of the camera
    relative to the reference, ``c0Tc`` measured, and returns the screw to apply for one
    period.  ``hand_eye`` is ``cTtcp``, the TCP in the camera frame, whose speed the
    linear limit bounds (identity: the camera's own).
    """

    def __init__(
        self,
        desired: ArrayLike,
        limits: PbvsLimits,
        settings: PbvsSettings | None = None,
        hand_eye: ArrayLike | None = None,
    ) -> None:
        self.settings = settings or PbvsSettings()
        self.limits = limits
        try:
            self.desired = check_pose(desired, "desired pose c0Tc*")
            self._lever = (
                np.zeros(3) if hand_eye is None else check_pose(hand_eye, "hand_eye")[:3, 3]
            )
        except PoseError as exc:
            raise ControllerError(str(exc)) from None
        reason = self._out_of_distribution(self.desired)
        if reason is not None:
            raise ControllerError(f"desired pose: {reason}")
        self._inv_desired = inverse(self.desired)
        self.reset()

    def reset(self) -> None:
        """Begin a new run from rest."""
        self._v = np.zeros(3)
        self._w = np.zeros(3)
        self._steps = 0
        self._best = (math.inf, math.inf)
        self._growing = 0
        self._last: tuple[FloatArray, FloatArray] | None = None
        self._rejected = 0
        self._corrections: list[FloatArray] = []
        self.status = RUNNING
        self.reason: str | None = None

    # --- checks ---------------------------------------------------------------
    def _out_of_distribution(self, c0Tc: FloatArray) -> str | None:
        sigma = self.settings.sigma
        if sigma is None:
            return None
        z = pose_vector(c0Tc) / np.asarray(sigma)
        k = int(np.argmax(np.abs(z)))
        if abs(z[k]) > self.settings.ood_sigmas:
            dof = ("tx", "ty", "tz", "rx", "ry", "rz")[k]
            return (
                f"out of the training distribution: {dof} at {z[k]:+.1f} sigma"
                f" (limit {self.settings.ood_sigmas:g})"
            )
        return None

    def _outside_workspace(self, c0Tc: FloatArray) -> str | None:
        s = self.settings
        dist = float(np.linalg.norm(c0Tc[:3, 3]))
        angle = float(np.linalg.norm(thetau_from_rotation(c0Tc[:3, :3])))
        if dist > s.workspace_radius:
            return f"the step would leave the workspace: {dist * 1e3:.1f} mm from r0"
        if angle > s.workspace_angle:
            return f"the step would leave the workspace: {math.degrees(angle):.1f} deg from r0"
        return None

    def _jumped(self, estimate: FloatArray, measured: FloatArray) -> str | None:
        if self._last is None:
            return None
        est0, meas0 = self._last
        moved_est = inverse(est0) @ estimate
        moved_robot = inverse(meas0) @ measured
        gap = pose_vector(inverse(moved_robot) @ moved_est)
        t, r = float(np.linalg.norm(gap[:3])), float(np.linalg.norm(gap[3:]))
        s = self.settings
        if t > s.jump_translation or r > s.jump_rotation:
            return (
                f"the estimate jumped {t * 1e3:.1f} mm / {math.degrees(r):.2f} deg more than"
                " the robot moved"
            )
        return None

    def _diverging(self, et: float, er: float) -> str | None:
        s = self.settings
        floor_t, floor_r = 5 * s.stop_translation, 5 * s.stop_rotation
        best_t, best_r = self._best
        grows = (et > floor_t and et > s.divergence_factor * best_t) or (
            er > floor_r and er > s.divergence_factor * best_r
        )
        self._growing = self._growing + 1 if grows else 0
        self._best = (min(best_t, et), min(best_r, er))
        if self._growing >= s.divergence_steps:
            return (
                f"the estimated error diverges: {et * 1e3:.2f} mm / {math.degrees(er):.2f} deg,"
                f" over {s.divergence_factor:g}x its smallest for {self._growing} ticks"
            )
        return None

    def _fused(self, estimate: FloatArray, measured: FloatArray) -> FloatArray:
        """The estimate of ``fuse`` captures: the mean correction applied to ``measured``."""
        self._corrections = [*self._corrections, estimate @ inverse(measured)][
            -self.settings.fuse :
        ]
        R0 = self._corrections[0][:3, :3]
        t = np.mean([C[:3, 3] for C in self._corrections], axis=0)
        tu = np.mean([thetau_from_rotation(C[:3, :3] @ R0.T) for C in self._corrections], axis=0)
        mean: FloatArray = homogeneous(rotation_from_thetau(tu) @ R0, t) @ measured
        return mean

    # --- the tick -------------------------------------------------------------
    def _stop(self, status: str, reason: str | None, et: float, er: float) -> PbvsStep:
        self.status, self.reason = status, reason
        self._v, self._w = np.zeros(3), np.zeros(3)
        return PbvsStep(np.zeros(3), np.zeros(3), status, reason, et, er)

    def step(self, estimate: ArrayLike, measured: ArrayLike) -> PbvsStep:
        """The screw for the next period from the estimate ``c0Tc`` and the robot's
        kinematic ``c0Tc``; a stopped servo answers zero with its status."""
        if self.status != RUNNING:
            raise ControllerError(f"the servo has stopped ({self.status}); reset it first")
        try:
            est = check_pose(estimate, "estimate c0Tc")
        except PoseError as exc:
            return self._stop(ABORTED, f"unusable estimate: {exc}", math.nan, math.nan)
        try:
            meas = check_pose(measured, "measured c0Tc")
        except PoseError as exc:
            raise ControllerError(str(exc)) from None
        s = self.settings
        cdTc = self._inv_desired @ est
        et = float(np.linalg.norm(cdTc[:3, 3]))
        er = float(np.linalg.norm(thetau_from_rotation(cdTc[:3, :3])))
        self._steps += 1
        reason = self._out_of_distribution(est) or self._jumped(est, meas)
        if reason is not None and self._rejected < s.outlier_retries:
            self._rejected += 1
            self._v, self._w = np.zeros(3), np.zeros(3)
            info = {"rejected_in_a_row": self._rejected}
            hold = np.zeros(3)
            return PbvsStep(hold, hold, RUNNING, f"rejected: {reason}", et, er, info=info)
        if reason is None and s.fuse > 1:
            cdTc = self._inv_desired @ self._fused(est, meas)
            et = float(np.linalg.norm(cdTc[:3, 3]))
            er = float(np.linalg.norm(thetau_from_rotation(cdTc[:3, :3])))
        reason = reason or self._diverging(et, er)
        if reason is not None:
            return self._stop(ABORTED, reason, et, er)
        self._rejected = 0
        self._last = (est, meas)
        if et < s.stop_translation and er < s.stop_rotation:
            return self._stop(CONVERGED, None, et, er)
        if self._steps > s.max_steps:
            return self._stop(ABORTED, f"no convergence in {s.max_steps} steps", et, er)
        v, w = pbvs_twist(cdTc, s.gain)
        lim = self.limits
        scale = _screw_scale(v, w, self._lever, lim.max_speed, lim.max_angular_speed)
        v, w = v * scale, w * scale
        dv, dw = v - self._v, w - self._w
        accel = _screw_scale(
            dv,
            dw,
            self._lever,
            lim.max_acceleration * s.period,
            lim.max_angular_acceleration * s.period,
        )
        v, w = self._v + accel * dv, self._w + accel * dw
        reason = self._outside_workspace(meas @ exp_twist(v, w, s.period))
        if reason is not None:
            return self._stop(ABORTED, reason, et, er)
        self._v, self._w = v, w
        clamped = scale < 1.0 or accel < 1.0
        return PbvsStep(v.copy(), w.copy(), RUNNING, None, et, er, clamped)


__all__ = [
    "ABORTED",
    "CONVERGED",
    "RUNNING",
    "PbvsLimits",
    "PbvsSettings",
    "PbvsStep",
    "PoseServo",
    "pbvs_twist",
]
