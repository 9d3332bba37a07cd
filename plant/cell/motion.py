"""The robot motion primitive: straight-line moves with velocity and acceleration limits.

Pure functions of time, no simulator: a :class:`Move` from rest to rest follows
the time-optimal trapezoidal speed profile (triangular when the distance is too
short to reach the speed limit), a :class:`Brake` stops a moving TCP at the
acceleration limit, a :class:`Hold` stays put.  Controllers turn their targets
into such segments and send ``segment.position(t - t0)`` as the TCP setpoint at
every control tick, so the actuators never see a jump and every move costs the
simulated time a real arm would need.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from plant.errors import ControllerError
from vsdata.cards import Card
from vsdata.types import FloatArray


def require_positive(limits: object, what: str) -> None:
    """Refuse ``limits`` unless its ``max_speed`` and ``max_acceleration`` are finite and
    positive (``what`` names the kind in the message)."""
    for name in ("max_speed", "max_acceleration"):
        value = getattr(limits, name)
        if not math.isfinite(value) or value <= 0:
            raise ControllerError(f"{what} {name} must be positive, got {value!r}")


@dataclass(frozen=True)
class MotionLimits:
    """Cartesian speed (m/s) and acceleration (m/s^2) limits of the TCP."""

    max_speed: float
    max_acceleration: float

    def __post_init__(self) -> None:
        require_positive(self, "motion limit")

    @classmethod
    def from_card(cls, card: Card) -> MotionLimits:
        """The limits of the card's ``[robot]`` section."""
        return cls(card.robot.max_speed, card.robot.max_acceleration)

    def slower(self, speed: float) -> MotionLimits:
        """The same acceleration with the speed limit lowered to ``speed`` (never raised)."""
        return MotionLimits(min(self.max_speed, speed), self.max_acceleration)


@dataclass(frozen=True)
class MotionProfile:
    """Time-optimal rest-to-rest 1-D profile over ``distance`` (trapezoidal or triangular)."""

    distance: float
    limits: MotionLimits
    peak_speed: float = field(init=False)
    """Highest speed reached: the limit, or ``sqrt(d a)`` on a triangular profile."""
    ramp_time: float = field(init=False)
    """Duration of the acceleration (and of the deceleration) phase."""
    duration: float = field(init=False)
    """Total time of the move, seconds."""

    def __post_init__(self) -> None:
        if not math.isfinite(self.distance) or self.distance < 0:
            raise ControllerError(f"move distance must be finite and >= 0, got {self.distance!r}")
        v, a = self.limits.max_speed, self.limits.max_acceleration
        peak = min(v, math.sqrt(self.distance * a))
        ramp = peak / a
        duration = 0.0 if peak == 0 else 2.0 * ramp + max((self.distance - peak * ramp) / peak, 0.0)
        object.__setattr__(self, "peak_speed", peak)
        object.__setattr__(self, "ramp_time", ramp)
        object.__setattr__(self, "duration", duration)

    def distance_at(self, tau: float) -> float:
        """Distance travelled after ``tau`` seconds (clamped to ``[0, duration]``)."""
        total, ramp, a = self.duration, self.ramp_time, self.limits.max_acceleration
        t = min(max(tau, 0.0), total)
        if t < ramp:
            return 0.5 * a * t * t
        if t <= total - ramp:
            return 0.5 * a * ramp * ramp + self.peak_speed * (t - ramp)
        rest = total - t
        return self.distance - 0.5 * a * rest * rest

    def speed_at(self, tau: float) -> float:
        """Speed after ``tau`` seconds (0 outside the move)."""
        if tau <= 0 or tau >= self.duration:
            return 0.0
        a = self.limits.max_acceleration
        return max(0.0, min(a * tau, self.peak_speed, a * (self.duration - tau)))

    def sample(self, taus: ArrayLike) -> FloatArray:
        """Distances at many times at once (vectorised :meth:`distance_at`)."""
        t = np.clip(np.asarray(taus, dtype=np.float64), 0.0, self.duration)
        a, vp, ramp, total = (
            self.limits.max_acceleration,
            self.peak_speed,
            self.ramp_time,
            self.duration,
        )
        accel = 0.5 * a * t**2
        cruise = 0.5 * a * ramp**2 + vp * (t - ramp)
        decel = self.distance - 0.5 * a * (total - t) ** 2
        out: FloatArray = np.where(t < ramp, accel, np.where(t <= total - ramp, cruise, decel))
        return out


class Segment(Protocol):
    """A piece of TCP trajectory parametrised by the time since it began."""

    @property
    def duration(self) -> float: ...

    @property
    def end(self) -> FloatArray: ...

    def position(self, tau: float) -> FloatArray: ...

    def velocity(self, tau: float) -> FloatArray: ...


@dataclass(frozen=True)
class Move:
    """A straight-line rest-to-rest move from ``start`` to ``end`` under ``limits``."""

    start: FloatArray
    end: FloatArray
    limits: MotionLimits
    profile: MotionProfile = field(init=False, repr=False, compare=False)
    direction: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        start = _vector("start", self.start)
        end = _vector("end", self.end)
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "end", end)
        length = float(np.linalg.norm(end - start))
        object.__setattr__(self, "profile", MotionProfile(length, self.limits))
        direction = (end - start) / length if length > 0 else np.zeros(3)
        object.__setattr__(self, "direction", direction)

    @property
    def duration(self) -> float:
        """Time the move takes, seconds."""
        return self.profile.duration

    def position(self, tau: float) -> FloatArray:
        """Setpoint ``tau`` seconds after the move began (held at ``end`` afterwards)."""
        if tau >= self.duration:
            return self.end.copy()
        out: FloatArray = self.start + self.profile.distance_at(tau) * self.direction
        return out

    def velocity(self, tau: float) -> FloatArray:
        """Setpoint velocity ``tau`` seconds after the move began."""
        out: FloatArray = self.profile.speed_at(tau) * self.direction
        return out


@dataclass(frozen=True)
class Brake:
    """Stop from ``velocity`` at ``start`` with the deceleration limit (a force-triggered stop)."""

    start: FloatArray
    initial_velocity: FloatArray
    limits: MotionLimits

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _vector("start", self.start))
        object.__setattr__(self, "initial_velocity", _vector("velocity", self.initial_velocity))

    @property
    def duration(self) -> float:
        """Time to standstill, seconds."""
        return float(np.linalg.norm(self.initial_velocity)) / self.limits.max_acceleration

    @property
    def end(self) -> FloatArray:
        """Where the TCP comes to rest."""
        return self.position(self.duration)

    def position(self, tau: float) -> FloatArray:
        """Setpoint ``tau`` seconds after braking began."""
        t = min(max(tau, 0.0), self.duration)
        speed = float(np.linalg.norm(self.initial_velocity))
        if speed == 0:
            return self.start.copy()
        direction = self.initial_velocity / speed
        out: FloatArray = (
            self.start + (speed * t - 0.5 * self.limits.max_acceleration * t**2) * direction
        )
        return out

    def velocity(self, tau: float) -> FloatArray:
        """Setpoint velocity ``tau`` seconds after braking began."""
        t = min(max(tau, 0.0), self.duration)
        speed = float(np.linalg.norm(self.initial_velocity))
        if speed == 0:
            return np.zeros(3)
        out: FloatArray = (speed - self.limits.max_acceleration * t) / speed * self.initial_velocity
        return out


@dataclass(frozen=True)
class Hold:
    """Stay at ``at`` for ``seconds`` (dwell, settling, exposure)."""

    at: FloatArray
    seconds: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "at", _vector("at", self.at))
        if not math.isfinite(self.seconds) or self.seconds < 0:
            raise ControllerError(f"hold time must be finite and >= 0, got {self.seconds!r}")

    @property
    def duration(self) -> float:
        """How long to stay, seconds."""
        return self.seconds

    @property
    def end(self) -> FloatArray:
        """Where the TCP stays."""
        return self.at.copy()

    def position(self, tau: float) -> FloatArray:
        """The held setpoint."""
        return self.at.copy()

    def velocity(self, tau: float) -> FloatArray:
        """Zero."""
        return np.zeros(3)


def move_time(start: ArrayLike, end: ArrayLike, limits: MotionLimits) -> float:
    """Seconds a rest-to-rest straight move from ``start`` to ``end`` takes."""
    return Move(
        np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64), limits
    ).duration


def _vector(name: str, value: ArrayLike) -> FloatArray:
    v = np.array(value, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ControllerError(f"{name} must be a finite 3-vector, got {value!r}")
    return v


class Tracker:
    """An online setpoint generator: follows a target that may change at any tick, within
    the speed and acceleration limits, and stops on it without overshoot.

    Each :meth:`advance` of ``dt`` moves the setpoint by ``v dt`` towards the current
    target, with ``v`` the speed from which the remaining distance ``d`` can still be
    braked in whole ticks, ``a dt (sqrt(1/4 + 2 d / (a dt^2)) - 1/2)``, capped at the speed
    limit; the velocity (a vector) changes by at most ``a dt`` per tick (the two ticks
    that land on the target brake within ``2 a dt``).  For a target that does not change this
    is the time-optimal move sampled at the tick.
    """

    def __init__(self, start: ArrayLike, limits: MotionLimits) -> None:
        self.limits = limits
        self.position: FloatArray = _vector("start", start)
        self.velocity: FloatArray = np.zeros(3)
        self.target: FloatArray = self.position.copy()

    def aim(self, target: ArrayLike) -> None:
        """Change the target (world, metres)."""
        self.target = _vector("target", target)

    @property
    def arrived(self) -> bool:
        """At rest on the target."""
        return bool(np.array_equal(self.position, self.target)) and not self.velocity.any()

    def advance(self, dt: float) -> FloatArray:
        """The setpoint ``dt`` seconds on (``dt`` >= 0)."""
        if not (math.isfinite(dt) and dt >= 0):
            raise ControllerError(f"tracker step must be >= 0 s, got {dt!r}")
        if dt == 0 or self.arrived:
            return self.position.copy()
        a, vmax = self.limits.max_acceleration, self.limits.max_speed
        d = self.target - self.position
        dist = float(np.linalg.norm(d))
        adt = a * dt
        speed = min(vmax, adt * (math.sqrt(0.25 + 2.0 * dist / (adt * dt)) - 0.5))
        wanted = d / dist * speed if dist > 0 else np.zeros(3)
        dv = wanted - self.velocity
        norm = float(np.linalg.norm(dv))
        if norm > adt:
            dv *= adt / norm
        slow = float(np.linalg.norm(self.velocity)) <= adt  # stopping is a change within a dt
        self.velocity = self.velocity + dv
        step = self.velocity * dt
        if float(np.linalg.norm(step)) >= dist:  # reaches the target: never past it
            self.position = self.target.copy()
            self.velocity = np.zeros(3) if slow else d / dt
        else:
            self.position = self.position + step
        return self.position.copy()
