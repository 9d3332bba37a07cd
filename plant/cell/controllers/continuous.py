"""Continuous visual servoing: capture while moving, correct the target on the way.

A pure controller (see :mod:`plant.cell.controllers._base`) beside the stop-and-go servo
(:class:`plant.cell.controllers.servo.VisualServo`), with the same regressor and nominal
calibration.  From the start it moves straight towards the hand-over point
``end_height`` above the contact plane (by default the stop-and-go servo's height: on the
plant, estimates from closer to the board were biased, e.g. DSUB's mean true residual
0.033 mm from 0.15 mm against 0.023 mm from 0.5 mm) and never stops to look:

- when no exposure is running and the TCP is within ``capture_band`` of the contact
  plane (the band of heights the training samples were taken in), it asks for a capture
  *while moving* (``Command.moving``) — the first at once, later ones once every estimate
  is applied and the setpoint is within ``close_radius`` of the target in the plane; the
  crops come back after the exposure with their mid-exposure time ``t_c``;
- each capture's regressor output gives the in-plane error ``e`` (Algorithm 1's least
  squares), which holds for the TCP *as it was at* ``t_c``: the new in-plane target is
  ``p(t_c) + e``, with ``p(t_c)`` read off the controller's own log of the measured TCP
  (latency compensation); it applies ``inference`` seconds after the crops arrived (the
  forward pass runs while the robot moves);
- estimates that agree (within ``agree_radius`` of the current target) are averaged: the
  target is the mean of the in-plane targets since the last estimate that did not agree,
  so the noise of single captures shrinks as the estimates pile up; once an estimate was
  taken *close* to its target (its ``e`` at most ``close_radius``: the regressor is most
  accurate near the hole), only close ones are averaged;
- the setpoint follows the latest target within the robot's limits
  (:class:`plant.cell.motion.Tracker`);
- it stops, at rest on the target, once ``min_agree`` close estimates agree and the last
  one moved the target by less than ``stop_threshold`` (converged), after
  ``max_captures`` estimates, or once ``time_budget`` has passed since the start; a
  search then begins where it stopped (with ``direct_descent``, straight into the
  guarded descent).

Time goes to ``motion``: nothing holds the robot, so nothing is charged to ``capture``
or ``inference``.  The command of the tick that brings a capture's crops carries its
estimate in ``info`` (``iteration``, ``e``, ``capture_time``; with ``phase`` ``estimate``
unless the same tick asks for the next capture): what a recording logs as a servo
iteration.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from plant.cell.controllers._base import Command, Observation
from plant.cell.controllers.servo import SERVO_HEIGHT, Regressor, RegressorServo
from plant.cell.motion import MotionLimits, Tracker
from plant.errors import ControllerError
from vsdata.types import FloatArray

END_HEIGHT = SERVO_HEIGHT
"""Default height (m) above the contact plane where the continuous servo ends: the height
the stop-and-go servo captures at."""
CAPTURE_BAND = 1.0e-3
"""Default highest TCP height (m) above the contact plane it captures at: the band of the
training samples (the card's ``collection.offset_depth``)."""
STOP_THRESHOLD = 0.02e-3
"""Default convergence: an estimate that moves the target by less than this (m)."""
AGREE_RADIUS = 0.1e-3
"""Default distance (m) within which an estimate agrees with the current target (averaged)."""
CLOSE_RADIUS = 0.15e-3
"""Default largest correction (m) of an estimate taken close to its target."""
MIN_AGREE = 2
"""Default number of agreeing estimates convergence needs."""
MAX_CAPTURES = 6
"""Default most estimates per run."""
TIME_BUDGET = 0.4
"""Default seconds after the start after which no new capture is taken."""


class ContinuousServo(RegressorServo):
    """Continuous in-plane servoing with any number (>= 2) of cameras.

    ``U [cams, 3]``, ``f [cams]``, ``z [cams]``, ``r``: the nominal calibration the
    regressor was trained with; ``contact_plane`` a point of the plane where the pin tips
    touch the board; ``inference_time`` the latency charged per forward pass (None: the
    measured wall time).  The other options: see the module docstring.
    """

    def __init__(
        self,
        regressor: Regressor,
        U: ArrayLike,
        f: ArrayLike,
        z: ArrayLike,
        r: int,
        l: ArrayLike,  # noqa: E741 - the paper's name
        contact_plane: ArrayLike,
        motion: MotionLimits,
        *,
        end_height: float = END_HEIGHT,
        capture_band: float = CAPTURE_BAND,
        stop_threshold: float = STOP_THRESHOLD,
        max_captures: int = MAX_CAPTURES,
        time_budget: float = TIME_BUDGET,
        agree_radius: float = AGREE_RADIUS,
        close_radius: float = CLOSE_RADIUS,
        min_agree: int = MIN_AGREE,
        inference_time: float | None = None,
    ) -> None:
        super().__init__(regressor, U, f, z, r, l, contact_plane, motion, inference_time)
        for name, value in (
            ("end_height", end_height),
            ("capture_band", capture_band),
            ("time_budget", time_budget),
        ):
            if not (math.isfinite(value) and value > 0):
                raise ControllerError(f"{name} must be positive, got {value!r}")
        if not (math.isfinite(stop_threshold) and stop_threshold >= 0):
            raise ControllerError(f"stop_threshold must be >= 0, got {stop_threshold!r}")
        if max_captures < 1:
            raise ControllerError(f"max_captures must be >= 1, got {max_captures}")
        if min_agree < 1:
            raise ControllerError(f"min_agree must be >= 1, got {min_agree}")
        for name, value in (("agree_radius", agree_radius), ("close_radius", close_radius)):
            if not (math.isfinite(value) and value >= 0):
                raise ControllerError(f"{name} must be >= 0, got {value!r}")
        if end_height > capture_band:
            raise ControllerError(
                f"end_height {end_height!r} m lies above the capture band ({capture_band!r} m)"
            )
        self.end_height = float(end_height)
        self.capture_band = float(capture_band)
        self.stop_threshold = float(stop_threshold)
        self.max_captures = int(max_captures)
        self.time_budget = float(time_budget)
        self.agree_radius = float(agree_radius)
        self.close_radius = float(close_radius)
        self.min_agree = int(min_agree)
        self._phase: str | None = None

    # --- the state machine ---------------------------------------------------

    def reset(self, start: ArrayLike) -> None:
        """Begin with the TCP at ``start``: head for ``end_height`` above the contact plane."""
        p = np.array(start, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ControllerError(f"start must be a finite 3-vector, got {start!r}")
        self._tracker = Tracker(p, self.motion)
        self._tracker.aim(self._at_end_height(p))
        self._phase = "servo"
        self._t0: float | None = None
        self._last_t = -math.inf
        self._log_t: list[float] = []
        self._log_p: list[FloatArray] = []
        self._exposing = False
        self._pending: list[tuple[float, float, FloatArray]] = []  # (apply at, t_c, e)
        self._captures = 0
        self._converged = False
        self._corrections: list[FloatArray] = []
        self._predictions: list[FloatArray] = []
        self._inference: list[float] = []
        self._capture_times: list[float] = []
        self._changes: list[float] = []
        self._window: list[FloatArray] = []  # the agreeing targets averaged
        self._close = False  # the window holds close estimates
        self._final: Command | None = None

    @property
    def phase(self) -> str | None:
        """``servo`` while running, ``done`` after, None before :meth:`reset`."""
        return self._phase

    def step(self, obs: Observation) -> Command:
        """The command for the tick observed in ``obs``."""
        if self._phase is None:
            raise ControllerError("ContinuousServo.step() called before reset()")
        if self._final is not None:
            return self._final
        t = obs.t
        if t < self._last_t - 1e-12:
            raise ControllerError(f"time went backwards: {t!r} s after {self._last_t!r} s")
        dt = 0.0 if self._t0 is None else t - self._last_t
        if self._t0 is None:
            self._t0 = t
        self._last_t = t
        self._log_t.append(t)
        self._log_p.append(obs.tcp.copy())
        estimate = self._estimate(obs) if obs.crops is not None else {}
        self._apply_due(t)
        budget_over = t - self._t0 >= self.time_budget
        stopping = self._converged or budget_over or self._captures >= self.max_captures
        if (
            stopping
            and not self._exposing
            and self._tracker.arrived
            and (budget_over or not self._pending)
        ):
            return self._finish()
        setpoint = self._tracker.advance(dt)
        height = float((self.contact_plane - obs.tcp) @ self.l)
        if not stopping and not self._exposing and height <= self.capture_band and self._looks():
            self._exposing = True
            info = {**estimate, "phase": "capture"}
            return Command(setpoint, capture=True, moving=True, activity="motion", info=info)
        return Command(setpoint, activity="motion", info={"phase": "servo", **estimate})

    # --- internals -------------------------------------------------------------

    def _looks(self) -> bool:
        """Whether a new capture is worth taking: the first one, or one with every estimate
        applied and the setpoint within ``close_radius`` of the target in the plane."""
        if self._captures == 0:
            return True
        if self._pending:
            return False
        return self._in_plane(self._tracker.target - self._tracker.position) <= self.close_radius

    def _at_end_height(self, p: FloatArray) -> FloatArray:
        """``p`` moved along ``l`` to ``end_height`` above the contact plane."""
        height = float((self.contact_plane - p) @ self.l)
        out: FloatArray = p + (height - self.end_height) * self.l
        return out

    def _estimate(self, obs: Observation) -> dict[str, Any]:
        """Measure the crops of ``obs``; the estimate as the tick's ``info`` reports it
        (``iteration``, the in-plane error ``e`` at the TCP of ``capture_time``)."""
        crops = obs.crops
        assert crops is not None
        self._exposing = False
        y, e, cost = self._measure(crops)
        t_c = obs.t if obs.capture_time is None else float(obs.capture_time)
        self._captures += 1
        self._predictions.append(y)
        self._inference.append(cost)
        self._capture_times.append(t_c)
        self._pending.append((obs.t + cost, t_c, e))
        return {
            "phase": "estimate",
            "iteration": self._captures,
            "e": [float(v) for v in e],
            "capture_time": t_c,
        }

    def _apply_due(self, t: float) -> None:
        while self._pending and self._pending[0][0] <= t + 1e-12:
            _, t_c, e = self._pending.pop(0)
            old = self._tracker.target
            estimate = self._at_end_height(self._tcp_at(t_c) + e)
            close = self._in_plane(e) <= self.close_radius
            agrees = bool(self._window) and self._in_plane(estimate - old) <= self.agree_radius
            if close and not self._close:  # the first look from near the target
                self._window, self._close = [estimate], True
            elif not agrees:
                self._window, self._close = [estimate], close
            elif close or not self._close:
                self._window.append(estimate)
            # else: a far look that agrees adds nothing to the close ones
            new: FloatArray = np.mean(self._window, axis=0)
            self._tracker.aim(new)
            self._corrections.append(e)
            self._changes.append(self._in_plane(new - old))
            if (
                self._close
                and len(self._window) >= self.min_agree
                and self._changes[-1] < self.stop_threshold
            ):
                self._converged = True

    def _in_plane(self, v: FloatArray) -> float:
        return float(np.linalg.norm(v - float(v @ self.l) * self.l))

    def _tcp_at(self, t: float) -> FloatArray:
        """The measured TCP at ``t``, linearly interpolated in the log (clamped to it)."""
        ts = self._log_t
        k = bisect_left(ts, t)
        if k <= 0:
            return self._log_p[0].copy()
        if k >= len(ts):
            return self._log_p[-1].copy()
        t0, t1 = ts[k - 1], ts[k]
        w = 0.0 if t1 <= t0 else (t - t0) / (t1 - t0)
        out: FloatArray = (1.0 - w) * self._log_p[k - 1] + w * self._log_p[k]
        return out

    def info(self) -> dict[str, Any]:
        """What the servo did, JSON-ready (the final command's ``info``)."""
        return {
            "servoed_position": [float(v) for v in self._tracker.target],
            "corrections": [[float(v) for v in e] for e in self._corrections],
            "predictions": [[float(v) for v in y] for y in self._predictions],
            "inference_seconds": list(self._inference),
            "capture_times": list(self._capture_times),
            "target_changes": list(self._changes),
            "averaged": len(self._window),
            "converged": self._converged,
        }

    def _finish(self) -> Command:
        self._phase = "done"
        self._final = Command(self._tracker.target, done=True, activity="motion", info=self.info())
        return self._final
