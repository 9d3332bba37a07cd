"""The insertion cell: a pure controller driving the Python plant, on the simulated clock.

:func:`run_controller` is the Python glue's master loop (the FMU's is in
:mod:`plant.fmu`): every control tick it observes the plant, asks the
controller for a command, and steps the physics for one control period with
the command's setpoint — in one ``mj_step`` call of several steps where the
period spans several physics steps (:data:`DEFAULT_CONTROL_PERIOD`: 4 ms, a
robot interface's rate).  The observation comes from one ``Plant.readings()``
call where the plant has it.  An image capture holds the TCP for the
card's exposure time before the crops are taken; a command's computation time
(inference) holds it too.  A capture while moving (``Command.moving``) holds
nothing: the exposure runs on while the controller keeps commanding, the plant
averages the card's ``subframes`` renders spread over it (motion blur), and the
crops arrive after it ends with their mid-exposure time
(``Observation.capture_time``).  A controller's declared insertion is checked
against the plant's own depth sensor (:data:`VERIFY_DEPTH`).  Every simulated
second is charged to one category of :class:`plant.cell.clock.SimClock`, so the
breakdown sums to the elapsed simulated time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant.cell.clock import SimClock, TimeBreakdown
from plant.cell.controllers import Command, Controller, Observation, SpiralSearch
from plant.errors import ControllerError
from vsdata.cards import Card
from vsdata.types import FloatArray

_Reading = tuple[float, FloatArray, float, float | None, bool]
"""One tick's ``(t, tcp, force along l, depth or None, inserted)``."""


class DrivenPlant(Protocol):
    """What :func:`run_controller` needs of a plant: :class:`plant.sim.physics.Plant`, the FMU
    under fmpy (:class:`plant.fmu.cosim.FmuPlant`), or a logging wrapper of either."""

    @property
    def card(self) -> Card: ...

    @property
    def timestep(self) -> float: ...

    @property
    def time(self) -> float: ...

    @property
    def tcp_position(self) -> FloatArray: ...

    @property
    def force_along_l(self) -> float: ...

    @property
    def inserted(self) -> bool: ...

    @property
    def l(self) -> FloatArray: ...  # noqa: E743 - the paper's name

    @property
    def nominal_hole(self) -> FloatArray: ...

    def set_target(self, p: ArrayLike) -> None: ...

    def step(self, n: int = 1) -> None: ...

    def crops(self) -> NDArray[np.uint8]: ...


DEFAULT_CONTROL_PERIOD = 0.004
"""Default control period (s): 250 Hz, the cycle of industrial robots' external motion
interfaces (KUKA RSI and ABB EGM run 4 ms; a UR's RTDE 2 ms on e-Series, 8 ms on CB3).  The
cell observes and commands once per period; the physics runs four 1 ms steps in between."""

VERIFY_DEPTH = 0.05e-3
"""A declared insertion counts only where the plant's pin tips are at least this far below the
board top (the honest check): the board stops pins that miss their holes within ~5 um
(MuJoCo's contact penetration at the guarded descent's impact), so this is only reached with
the pins in their holes."""

DEFAULT_MAX_TIME = 3600.0
"""Simulated seconds after which a run is stopped as timed out (a full spiral search of the
cards' 1.6 mm radius at 0.1 mm tolerance takes about 450 s)."""


@dataclass(frozen=True)
class Trajectory:
    """What happened at every control tick (arrays of equal length T)."""

    t: FloatArray  # [T] simulated time at the observation
    tcp: FloatArray  # [T, 3] measured TCP
    target: FloatArray  # [T, 3] commanded setpoint
    force: FloatArray  # [T] force along l
    inserted: NDArray[np.bool_]  # [T]
    activity: tuple[str, ...]  # [T] clock category of each tick

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (lists)."""
        return {
            "t": self.t.tolist(),
            "tcp": self.tcp.tolist(),
            "target": self.target.tolist(),
            "force": self.force.tolist(),
            "inserted": self.inserted.tolist(),
            "activity": list(self.activity),
        }


@dataclass(frozen=True)
class Outcome:
    """The result of one controller run on the plant."""

    success: bool
    attempts: int
    success_position: FloatArray | None  # where the search inserted (measured), world
    time: TimeBreakdown  # simulated seconds per category; time.total is the insertion time
    captures: int  # image captures taken
    timed_out: bool
    info: dict[str, Any] = field(default_factory=dict)  # the final command's info
    trajectory: Trajectory | None = None

    def as_dict(self, with_trajectory: bool = False) -> dict[str, Any]:
        """JSON-ready summary (the trajectory only when asked)."""
        out: dict[str, Any] = {
            "success": self.success,
            "attempts": self.attempts,
            "success_position": None
            if self.success_position is None
            else self.success_position.tolist(),
            "time": self.time.as_dict(),
            "captures": self.captures,
            "timed_out": self.timed_out,
            "info": self.info,
        }
        if with_trajectory and self.trajectory is not None:
            out["trajectory"] = self.trajectory.as_dict()
        return out


def run_controller(
    plant: DrivenPlant,
    controller: Controller,
    *,
    start: ArrayLike | None = None,
    control_period: float | None = None,
    exposure_time: float | None = None,
    max_time: float = DEFAULT_MAX_TIME,
    record: bool = True,
) -> Outcome:
    """Run ``controller`` on ``plant`` until its command says done (or ``max_time`` passes).

    ``start`` is what :meth:`Controller.reset` gets (default: the TCP where it is
    now); ``control_period`` defaults to :data:`DEFAULT_CONTROL_PERIOD` and is rounded
    to a whole number of physics steps (at least one); ``exposure_time`` defaults to
    the card's.
    """
    dt_step = float(plant.timestep)
    period = DEFAULT_CONTROL_PERIOD if control_period is None else float(control_period)
    if not (math.isfinite(period) and period > 0):
        raise ControllerError(f"control period must be positive, got {control_period!r}")
    n_steps = max(1, round(period / dt_step))
    exposure = plant.card.robot.exposure_time if exposure_time is None else float(exposure_time)
    n_exposure = _whole_steps(exposure, dt_step)
    p0 = plant.tcp_position if start is None else np.asarray(start, dtype=np.float64)
    controller.reset(p0)

    clock = SimClock()
    log_t: list[float] = []
    log_tcp: list[FloatArray] = []
    log_target: list[FloatArray] = []
    log_force: list[float] = []
    log_inserted: list[bool] = []
    log_activity: list[str] = []
    t_begin = plant.time
    crops: NDArray[np.uint8] | None = None
    captures = 0
    command: Command | None = None
    timed_out = False
    read = _reader(plant)
    subframes = int(getattr(plant.card.cameras, "subframes", 1))
    exposing: _Exposure | None = None
    capture_time: float | None = None

    def advance(n: int) -> None:
        if exposing is None:
            plant.step(n)
        else:
            exposing.run(n)

    while True:
        t, tcp, force, depth, inserted = read()
        obs = Observation(
            t=t,
            tcp=tcp,
            force=force,
            inserted=inserted,
            crops=crops,
            depth=depth,
            capture_time=capture_time,
        )
        crops, capture_time = None, None
        command = controller.step(obs)
        if record:
            log_t.append(t)
            log_tcp.append(tcp)
            log_target.append(command.target)
            log_force.append(force)
            log_inserted.append(inserted)
            log_activity.append(command.activity)
        if command.done:
            break
        if t - t_begin >= max_time:
            timed_out = True
            break
        plant.set_target(command.target)
        if command.compute_time > 0:
            n = _whole_steps(command.compute_time, dt_step)
            advance(n)
            clock.charge("inference", n * dt_step)
        if command.capture and exposing is not None:
            raise ControllerError("a capture was asked for while the last one is still exposing")
        if command.capture and command.moving:
            exposing = _Exposure(plant, n_exposure, subframes)
        elif command.capture:
            began = plant.time
            if n_exposure:
                plant.step(n_exposure)
            clock.charge("capture", n_exposure * dt_step)
            crops = plant.crops()
            capture_time = began + 0.5 * n_exposure * dt_step
            captures += 1
        if exposing is not None and exposing.done:  # a zero exposure
            crops, capture_time = exposing.finish()
            exposing = None
            captures += 1
        advance(n_steps)
        clock.charge(command.activity, n_steps * dt_step)
        if exposing is not None and exposing.done:
            crops, capture_time = exposing.finish()
            exposing = None
            captures += 1

    info = dict(command.info)
    position = info.get("success_position")
    success = bool(info.get("success", False)) and not timed_out
    if success and info.get("declared"):
        success = _verify_declared(plant, info)
    trajectory = None
    if record:
        trajectory = Trajectory(
            t=np.asarray(log_t),
            tcp=np.asarray(log_tcp).reshape(-1, 3),
            target=np.asarray(log_target).reshape(-1, 3),
            force=np.asarray(log_force),
            inserted=np.asarray(log_inserted, dtype=bool),
            activity=tuple(log_activity),
        )
    return Outcome(
        success=success,
        attempts=int(info.get("attempts", 0)),
        success_position=None if position is None or not success else np.asarray(position),
        time=clock.breakdown(),
        captures=captures,
        timed_out=timed_out,
        info=info,
        trajectory=trajectory,
    )


def spiral_insert(
    plant: DrivenPlant,
    card: Card,
    start: ArrayLike | None = None,
    *,
    hole_estimate: ArrayLike | None = None,
    record: bool = False,
    control_period: float | None = None,
    max_time: float = DEFAULT_MAX_TIME,
    **spiral_options: Any,
) -> Outcome:
    """A spiral-search insertion with the card's settings around the plant's nominal hole.

    ``hole_estimate`` (default: ``plant.nominal_hole``, which with the plant's TCP
    convention is also the TCP position that inserts) centres the search;
    ``spiral_options`` override :class:`SpiralSearch` arguments.
    """
    centre = plant.nominal_hole if hole_estimate is None else np.asarray(hole_estimate)
    if "height_range" not in spiral_options:  # the stand-off of the plant's world, if known
        spiral_options["height_range"] = getattr(plant, "board_height_range", None)
    search = SpiralSearch.from_card(card, centre, plant.l, **spiral_options)
    return run_controller(
        plant,
        search,
        start=start,
        control_period=control_period,
        max_time=max_time,
        record=record,
    )


def _reader(
    plant: DrivenPlant,
) -> Callable[[], tuple[float, FloatArray, float, float | None, bool]]:
    """What the loop reads each tick: ``(t, tcp, force, depth, inserted)``, in one call of
    :meth:`plant.sim.physics.Plant.readings` where the plant has it (a wrapper forwarding to a
    Plant too), else from the protocol's properties (depth unknown)."""
    readings = getattr(plant, "readings", None)
    if callable(readings):
        return cast(Callable[[], _Reading], readings)

    def properties() -> _Reading:
        return plant.time, plant.tcp_position, plant.force_along_l, None, plant.inserted

    return properties


class _Exposure:
    """An exposure taken while the robot moves: ``subframes`` renders at the middles of
    equal parts of its ``n_steps`` physics steps (offsets ``(2k + 1) n // 2K``), averaged
    by the plant (:meth:`plant.sim.physics.Plant.begin_exposure`); a plant without that
    (the FMU under fmpy) gives the crops of the middle of the exposure."""

    def __init__(self, plant: DrivenPlant, n_steps: int, subframes: int) -> None:
        self.plant = plant
        self.n_steps = n_steps
        self.t0 = plant.time
        self.dt = float(plant.timestep)
        begin = getattr(plant, "begin_exposure", None)
        self.blurs = callable(begin)
        k = max(1, subframes) if self.blurs else 1
        self.offsets = [(2 * i + 1) * n_steps // (2 * k) for i in range(k)]
        self.elapsed = 0
        self.next = 0
        self.crops: NDArray[np.uint8] | None = None
        if callable(begin):
            begin()
        self.run(0)

    @property
    def done(self) -> bool:
        """Every sub-frame taken and the exposure time over."""
        return self.next == len(self.offsets) and self.elapsed >= self.n_steps

    def run(self, n: int) -> None:
        """Step the plant ``n`` physics steps, taking the sub-frames that fall in them."""
        while True:
            while self.next < len(self.offsets) and self.offsets[self.next] <= self.elapsed:
                if self.blurs:
                    cast(Any, self.plant).add_subframe()
                else:
                    self.crops = self.plant.crops()
                self.next += 1
            if n <= 0:
                return
            stop = self.offsets[self.next] if self.next < len(self.offsets) else math.inf
            k = int(min(n, stop - self.elapsed))
            self.plant.step(k)
            self.elapsed += k
            n -= k

    def finish(self) -> tuple[NDArray[np.uint8], float]:
        """The exposure's crops and its mid-exposure time."""
        if self.blurs:
            crops: NDArray[np.uint8] = cast(Any, self.plant).end_exposure()
        else:
            assert self.crops is not None
            crops = self.crops
        return crops, self.t0 + 0.5 * self.n_steps * self.dt


def _verify_declared(plant: DrivenPlant, info: dict[str, Any]) -> bool:
    """The honest check of a controller's declared insertion: the plant's pin-tip depth
    (its own sensor, where it has one) beyond :data:`VERIFY_DEPTH`, else its detector.
    Records ``verified_depth`` (None where unknown) and ``verified`` in ``info``."""
    depth = getattr(plant, "insertion_depth", None)
    if isinstance(depth, (int, float)) and math.isfinite(depth):
        ok = float(depth) > VERIFY_DEPTH
        info["verified_depth"] = float(depth)
    else:
        ok = bool(plant.inserted)
        info["verified_depth"] = None
    info["verified"] = ok
    return ok


def _whole_steps(seconds: float, dt_step: float) -> int:
    """Physics steps covering ``seconds`` (rounded up, a hair of slack for rounding)."""
    if not (math.isfinite(seconds) and seconds >= 0):
        raise ControllerError(f"cannot wait {seconds!r} s")
    return math.ceil(seconds / dt_step - 1e-9)
