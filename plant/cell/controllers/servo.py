"""In-plane visual servoing (Algorithm 1 of Haugaard et al.), and servoing followed by the spiral.

A pure controller (see :mod:`plant.cell.controllers._base`).  Each iteration:
capture a crop from every camera, predict ``y_j`` with the regressor, turn
them into ``q_j = y_j r z_j / f_j``, solve ``U e = q`` by least squares with
the *nominal* calibration, and move the TCP by ``e`` in the plane.  The
servo works at ``servo_height`` above the contact plane — inside the band of
heights the training samples were taken at — and the spiral search then
starts at the servoed position (:class:`ServoThenSpiral`), as in the paper.

:class:`ServoGeometry` is the nominal calibration a regressor was trained
with; :meth:`VisualServo.from_regressor` is the one way the cell's workflows
build a servo from a regressor and its geometry (loaded together by
:func:`plant.cell.servo_model.load_servo`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Self

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant.cell.controllers._base import Command, Observation
from plant.cell.controllers.chain import Chain
from plant.cell.controllers.spiral import SpiralSearch
from plant.cell.motion import Hold, MotionLimits, Move, Segment
from plant.errors import ControllerError
from vsdata.cards import Card
from vsdata.labels import error_from_labels, unit
from vsdata.types import FloatArray

Regressor = Callable[[NDArray[np.uint8]], ArrayLike]
"""Maps the crops of all cameras ``uint8 [cams, r, r, 3]`` to their labels ``y [cams]``."""

SERVO_HEIGHT = 0.5e-3
"""Default height (m) above the contact plane the servo captures at: inside the band of
heights the training samples were taken at (0 to 1 mm above the success position)."""


@dataclass(frozen=True)
class ServoGeometry:
    """The nominal calibration a regressor was trained with, which the servo solves with.

    ``U [cams, 3]`` the error directions, ``f [cams]`` the crops' focal lengths
    (crop pixels), ``z [cams]`` the depths of ``h``, ``r`` the crop resolution
    (:attr:`vsdata.DatasetInfo.U` and friends).
    """

    U: FloatArray
    f: FloatArray
    z: FloatArray
    r: int

    @property
    def n_cameras(self) -> int:
        """Cameras the geometry has."""
        return int(self.U.shape[0])


@dataclass(frozen=True)
class ServoResult:
    """Where the servo left the TCP and what it did."""

    servoed_position: FloatArray  # TCP after the last correction, world
    corrections: list[FloatArray] = field(default_factory=list)  # e of each iteration
    predictions: list[FloatArray] = field(default_factory=list)  # y of each iteration
    inference_seconds: list[float] = field(default_factory=list)

    @property
    def iterations(self) -> int:
        """Iterations run (may be fewer than asked when the stop threshold was met)."""
        return len(self.corrections)

    def info(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            "servoed_position": [float(v) for v in self.servoed_position],
            "corrections": [[float(v) for v in e] for e in self.corrections],
            "predictions": [[float(v) for v in y] for y in self.predictions],
            "inference_seconds": list(self.inference_seconds),
        }


class RegressorServo:
    """What every servo of a regressor shares: the cameras' calibration (``U``, ``f``,
    ``z``, crop size ``r``), the cell's beliefs (insertion direction ``l``, contact
    plane), the robot's limits, and one measurement: crops to the in-plane error."""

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
        inference_time: float | None,
    ) -> None:
        self.U = np.asarray(U, dtype=np.float64)
        self.f = np.asarray(f, dtype=np.float64)
        self.z = np.asarray(z, dtype=np.float64)
        cams = self.U.shape[0] if self.U.ndim == 2 else 0
        if self.U.ndim != 2 or self.U.shape[1] != 3 or cams < 2:
            raise ControllerError(f"U must be [cams >= 2, 3], got shape {self.U.shape}")
        if self.f.shape != (cams,) or self.z.shape != (cams,):
            raise ControllerError(f"f and z must have one entry per camera ({cams})")
        if np.linalg.matrix_rank(self.U, tol=1e-6) < 2:
            raise ControllerError("the cameras' error directions are parallel: e is not observable")
        if inference_time is not None and not (
            math.isfinite(inference_time) and inference_time >= 0
        ):
            raise ControllerError(f"inference_time must be >= 0, got {inference_time!r}")
        self.regressor = regressor
        self.r = int(r)
        self.l = unit(l)
        self.contact_plane = np.asarray(contact_plane, dtype=np.float64)
        self.motion = motion
        self.inference_time = inference_time

    @classmethod
    def from_regressor(
        cls,
        regressor: Regressor,
        geometry: ServoGeometry,
        motion: MotionLimits | Card,
        *,
        l: ArrayLike,  # noqa: E741 - the paper's name
        contact_plane: ArrayLike,
        **options: Any,
    ) -> Self:
        """The servo of ``regressor`` solving with its ``geometry``.

        ``motion`` is the robot's limits or a card (its robot's limits); ``l`` and
        ``contact_plane`` are the cell's beliefs (the nominal insertion direction
        and hole); ``options`` are the keyword arguments of the constructor
        (``n_iters``, ``inference_time``, ``servo_height``, ...).
        """
        limits = MotionLimits.from_card(motion) if isinstance(motion, Card) else motion
        return cls(
            regressor,
            geometry.U,
            geometry.f,
            geometry.z,
            geometry.r,
            l,
            contact_plane,
            limits,
            **options,
        )

    def _measure(self, crops: NDArray[np.uint8]) -> tuple[FloatArray, FloatArray, float]:
        """The regressor's labels of ``crops``, the in-plane error they solve to, and the
        inference time to charge (the measured one, or ``inference_time``)."""
        if crops.shape[0] != self.U.shape[0]:
            raise ControllerError(
                f"got crops of {crops.shape[0]} cameras, the calibration has {self.U.shape[0]}"
            )
        began = time.perf_counter()
        y = np.asarray(self.regressor(crops), dtype=np.float64).reshape(-1)
        elapsed = time.perf_counter() - began
        if y.shape != (self.U.shape[0],) or not np.all(np.isfinite(y)):
            raise ControllerError(f"the regressor returned {y!r}, expected one finite y per camera")
        e = error_from_labels(y, self.U, self.f, self.z, self.r)
        e = e - float(e @ self.l) * self.l  # in the plane, whatever the rounding
        return y, e, elapsed if self.inference_time is None else self.inference_time


class VisualServo(RegressorServo):
    """Algorithm 1 with any number (>= 2) of cameras.

    ``U [cams, 3]``, ``f [cams]``, ``z [cams]`` and ``r`` are the nominal
    calibration of the dataset the regressor was trained on
    (:attr:`vsdata.DatasetInfo.U` and friends).  ``contact_plane`` is a point
    on the plane where the pin tips touch the board (the hole estimate), so
    the servo can hold ``servo_height`` above it.  ``inference_time`` charges a
    fixed time per forward pass; None charges the measured wall time.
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
        n_iters: int = 3,
        stop_threshold: float = 0.0,
        servo_height: float = SERVO_HEIGHT,
        settle_time: float = 0.0,
        inference_time: float | None = None,
    ) -> None:
        super().__init__(regressor, U, f, z, r, l, contact_plane, motion, inference_time)
        if n_iters < 1:
            raise ControllerError(f"n_iters must be >= 1, got {n_iters}")
        for name, value in (("stop_threshold", stop_threshold), ("settle_time", settle_time)):
            if not (math.isfinite(value) and value >= 0):
                raise ControllerError(f"{name} must be >= 0, got {value!r}")
        self.n_iters = int(n_iters)
        self.stop_threshold = float(stop_threshold)
        self.servo_height = float(servo_height)
        self.settle_time = float(settle_time)
        self._phase: str | None = None

    @property
    def result(self) -> ServoResult | None:
        """The outcome once the servo is done, else None."""
        return self._result if self._phase == "done" else None

    def reset(self, start: ArrayLike) -> None:
        """Begin servoing with the TCP at ``start``: first move down to the servo height."""
        p = np.array(start, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ControllerError(f"start must be a finite 3-vector, got {start!r}")
        height = float((self.contact_plane - p) @ self.l)
        self._p = p + (height - self.servo_height) * self.l
        self._segment: Segment = Hold(p, 0.0)
        self._begin(Move(p, self._p, self.motion), 0.0, "approach")
        self._started = False
        self._corrections: list[FloatArray] = []
        self._predictions: list[FloatArray] = []
        self._inference: list[float] = []
        self._result = ServoResult(self._p)
        self._final: Command | None = None

    def step(self, obs: Observation) -> Command:
        """The command for the tick observed in ``obs``."""
        if self._phase is None:
            raise ControllerError("VisualServo.step() called before reset()")
        if self._final is not None:
            return self._final
        if not self._started:
            self._started = True
            self._t0 = obs.t
        if self._phase == "infer":
            return self._infer(obs)
        t = obs.t
        if t >= self._t0 + self._segment.duration:
            if self._phase in ("approach", "move") and self.settle_time > 0:
                self._begin(Hold(self._segment.end, self.settle_time), t, "settle")
            else:
                return self._next_iteration(obs)
        return Command(
            self._segment.position(t - self._t0), activity="motion", info={"phase": self._phase}
        )

    def _begin(self, segment: Segment, t0: float, phase: str) -> None:
        self._segment = segment
        self._t0 = t0
        self._phase = phase

    def _next_iteration(self, obs: Observation) -> Command:
        if len(self._corrections) >= self.n_iters or (
            self._corrections and float(np.linalg.norm(self._corrections[-1])) < self.stop_threshold
        ):
            return self._finish()
        self._phase = "infer"
        return Command(self._p, capture=True, activity="capture", info={"phase": "capture"})

    def _infer(self, obs: Observation) -> Command:
        if obs.crops is None:
            raise ControllerError("the servo asked for a capture but the observation has no crops")
        y, e, cost = self._measure(obs.crops)
        self._predictions.append(y)
        self._corrections.append(e)
        self._inference.append(cost)
        start = self._p
        self._p = self._p + e
        self._result = ServoResult(self._p, self._corrections, self._predictions, self._inference)
        self._begin(Move(start, self._p, self.motion), obs.t + cost, "move")
        return Command(
            start,
            compute_time=cost,
            activity="inference",
            info={"phase": "infer", "iteration": len(self._corrections), "e": e.tolist()},
        )

    def _finish(self) -> Command:
        self._phase = "done"
        self._final = Command(self._p, done=True, activity="motion", info=self._result.info())
        return self._final


class ServoThenSpiral(Chain):
    """Visual servoing, then the spiral search centred at the servoed position.

    ``make_spiral(centre)`` builds the search around a point on the contact
    plane (e.g. ``lambda c: SpiralSearch.from_card(card, c)``).  The final
    command's ``info`` carries the spiral's result keys plus ``servo`` and
    ``handover`` (see :class:`~plant.cell.controllers.chain.Chain`).
    """

    def __init__(
        self, servo: VisualServo, make_spiral: Callable[[FloatArray], SpiralSearch]
    ) -> None:
        super().__init__([("servo", servo)], make_spiral, servo.l, servo.contact_plane)
        self.servo = servo

    @property
    def spiral(self) -> SpiralSearch | None:
        """The search, once the servo has handed over."""
        assert self.search is None or isinstance(self.search, SpiralSearch)
        return self.search
