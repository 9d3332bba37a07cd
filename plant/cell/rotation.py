"""The robot motion primitive for the TCP's orientation, beside :mod:`plant.cell.motion`.

Pure functions of time, no simulator.  Rotations are ``3x3`` matrices ``wRtcp`` (the TCP
frame in the world frame); the angular velocity ``ω`` is a world-frame vector (rad/s), so
that ``R(t + dt) = exp([ω dt]×) R(t)``.  A rotation from ``R0`` to ``R1`` is the geodesic
about the world axis ``u`` of ``θu = log(R1 R0ᵀ)``: a rest-to-rest turn follows the same
time-optimal trapezoidal profile over the angle ``θ`` as a :class:`plant.cell.motion.Move`
over its length (:func:`turn_time`), and :class:`RotationTracker` follows a target that
may change at any tick as :class:`plant.cell.motion.Tracker` does, in the tangent space
at the current orientation.  :class:`PoseTracker` runs both, so a pose target (position
and rotation) becomes setpoints within the card's linear and angular limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from plant.cell.motion import MotionLimits, MotionProfile, Tracker, require_positive
from plant.errors import ControllerError
from vsdata.cards import Card
from vsdata.errors import PoseError
from vsdata.pose import check_rotation, rotation_from_thetau, thetau_from_rotation
from vsdata.types import FloatArray


@dataclass(frozen=True)
class AngularLimits:
    """Angular speed (rad/s) and acceleration (rad/s²) limits of the TCP."""

    max_speed: float
    max_acceleration: float

    def __post_init__(self) -> None:
        require_positive(self, "angular limit")

    @classmethod
    def from_card(cls, card: Card) -> AngularLimits:
        """The card's ``[robot] max_angular_speed`` and ``max_angular_acceleration`` (their
        defaults where the card leaves them out)."""
        return cls(card.robot.max_angular_speed, card.robot.max_angular_acceleration)

    def as_motion_limits(self) -> MotionLimits:
        """The same numbers as 1-D limits of the angle (for :class:`MotionProfile`)."""
        return MotionLimits(self.max_speed, self.max_acceleration)


def _rotation(name: str, value: ArrayLike) -> FloatArray:
    try:
        return check_rotation(value, name)
    except PoseError as exc:
        raise ControllerError(str(exc)) from None


def rotation_between(start: ArrayLike, end: ArrayLike) -> FloatArray:
    """``θu`` (world frame, radians) of the turn from ``start`` to ``end``: ``log(end startᵀ)``."""
    R0, R1 = _rotation("start", start), _rotation("end", end)
    return thetau_from_rotation(R1 @ R0.T)


def turn_time(start: ArrayLike, end: ArrayLike, limits: AngularLimits) -> float:
    """Seconds a rest-to-rest turn from ``start`` to ``end`` takes under ``limits``."""
    angle = float(np.linalg.norm(rotation_between(start, end)))
    return MotionProfile(angle, limits.as_motion_limits()).duration


class RotationTracker:
    """An online orientation setpoint generator: follows a target rotation that may change
    at any tick within the angular speed and acceleration limits, and stops on it without
    overshoot.

    Each :meth:`advance` of ``dt`` turns the setpoint by ``ω dt`` (world frame), ``ω`` aimed
    along the remaining turn ``θu = log(R_target Rᵀ)`` with the speed from which its angle
    ``θ`` can still be braked in whole ticks, ``a dt (sqrt(1/4 + 2 θ / (a dt²)) − 1/2)``,
    capped at the speed limit; ``ω`` changes by at most ``a dt`` per tick — the law of
    :class:`plant.cell.motion.Tracker`, applied to the angle.
    """

    def __init__(self, start: ArrayLike, limits: AngularLimits) -> None:
        self.limits = limits
        self.rotation: FloatArray = _rotation("start", start).copy()
        self.angular_velocity: FloatArray = np.zeros(3)
        self.target: FloatArray = self.rotation.copy()

    def aim(self, target: ArrayLike) -> None:
        """Change the target rotation (``wRtcp``)."""
        self.target = _rotation("target", target).copy()

    @property
    def arrived(self) -> bool:
        """At rest on the target."""
        return bool(np.array_equal(self.rotation, self.target)) and not self.angular_velocity.any()

    def advance(self, dt: float) -> FloatArray:
        """The setpoint rotation ``dt`` seconds on (``dt`` >= 0)."""
        if not (math.isfinite(dt) and dt >= 0):
            raise ControllerError(f"tracker step must be >= 0 s, got {dt!r}")
        if dt == 0 or self.arrived:
            return self.rotation.copy()
        a, wmax = self.limits.max_acceleration, self.limits.max_speed
        d = thetau_from_rotation(self.target @ self.rotation.T)
        dist = float(np.linalg.norm(d))
        adt = a * dt
        speed = min(wmax, adt * (math.sqrt(0.25 + 2.0 * dist / (adt * dt)) - 0.5))
        wanted = d / dist * speed if dist > 0 else np.zeros(3)
        dw = wanted - self.angular_velocity
        norm = float(np.linalg.norm(dw))
        if norm > adt:
            dw *= adt / norm
        slow = float(np.linalg.norm(self.angular_velocity)) <= adt
        self.angular_velocity = self.angular_velocity + dw
        step = self.angular_velocity * dt
        if float(np.linalg.norm(step)) >= dist:  # reaches the target: never past it
            self.rotation = self.target.copy()
            self.angular_velocity = np.zeros(3) if slow else d / dt
        else:
            self.rotation = rotation_from_thetau(step) @ self.rotation
        return self.rotation.copy()


class PoseTracker:
    """A :class:`plant.cell.motion.Tracker` of the position and a :class:`RotationTracker`
    of the orientation, stepped together: setpoints of a pose target within the card's
    linear and angular limits."""

    def __init__(
        self,
        position: ArrayLike,
        rotation: ArrayLike,
        limits: MotionLimits,
        angular: AngularLimits,
    ) -> None:
        self.translation = Tracker(position, limits)
        self.orientation = RotationTracker(rotation, angular)

    @classmethod
    def from_card(cls, card: Card, position: ArrayLike, rotation: ArrayLike) -> PoseTracker:
        """A tracker at rest at ``(position, rotation)`` with the card's ``[robot]`` limits."""
        return cls(position, rotation, MotionLimits.from_card(card), AngularLimits.from_card(card))

    def aim(self, position: ArrayLike, rotation: ArrayLike) -> None:
        """Change the target pose (world position, metres; ``wRtcp``)."""
        self.translation.aim(position)
        self.orientation.aim(rotation)

    @property
    def position(self) -> FloatArray:
        """The current position setpoint."""
        return self.translation.position.copy()

    @property
    def rotation(self) -> FloatArray:
        """The current rotation setpoint."""
        return self.orientation.rotation.copy()

    @property
    def arrived(self) -> bool:
        """Both at rest on their targets."""
        return self.translation.arrived and self.orientation.arrived

    def advance(self, dt: float) -> tuple[FloatArray, FloatArray]:
        """The setpoint pose ``dt`` seconds on."""
        return self.translation.advance(dt), self.orientation.advance(dt)


__all__ = [
    "AngularLimits",
    "PoseTracker",
    "RotationTracker",
    "rotation_between",
    "turn_time",
]
