"""What a controller sees and what it commands: the interface shared by every plant glue.

A controller is a pure state machine.  Whoever owns the plant — the Python
plant (:func:`plant.cell.loop.run_controller`), the FMU under an FMI master, or a
logged bag — builds an :class:`Observation` at every control tick, calls
:meth:`Controller.step` and applies the returned :class:`Command`: the TCP
setpoint for the next tick, an image capture request, or the end of the run.

Conventions every glue follows:

- ``Command.target`` is the TCP setpoint (world, metres) to hold until the next
  tick; controllers produce smooth setpoints (see :mod:`plant.cell.motion`).
- ``capture=True``: hold ``target``, expose the cameras, and put the crops in the
  next observation; the exposure time is charged to ``capture``.
- ``capture=True, moving=True``: expose while the robot goes on following the next
  commands (no hold, nothing charged to ``capture``); the crops (the mean of the
  card's ``subframes`` renders spread over the exposure: motion blur) come in the
  first observation after the exposure ends.  No new capture may be asked for before.
- An observation with crops carries ``capture_time``, the middle of their exposure:
  the controller looks up where the TCP was then in its own log of ``tcp``.
- ``compute_time`` seconds (e.g. inference) pass, the robot holding still,
  before the command takes effect; charged to ``inference``.
- The tick's time is charged to ``activity`` (a :data:`plant.cell.clock.CATEGORIES` name).
- The last command has ``done=True`` and ``info`` carries the result under the
  keys of :data:`RESULT_KEYS`: ``success`` (bool), ``attempts`` (int) and
  ``success_position`` (list of 3 floats, or None).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant.cell.clock import CATEGORIES
from plant.errors import ControllerError
from vsdata.types import FloatArray

RESULT_KEYS: tuple[str, ...] = ("success", "attempts", "success_position")


@dataclass(frozen=True)
class Observation:
    """The plant's state at one control tick."""

    t: float  # simulated time, seconds
    tcp: FloatArray  # measured TCP position, world, metres
    force: float  # contact force along l, newtons (positive: the surface pushes back)
    inserted: bool  # the plant's insertion detector
    crops: NDArray[np.uint8] | None = None  # [cams, r, r, 3] after a capture, else None
    depth: float | None = None  # insertion depth along l, metres, where the glue measures it
    capture_time: float | None = None  # mid-exposure time of ``crops``, where the glue knows it

    def __post_init__(self) -> None:
        tcp = np.asarray(self.tcp, dtype=np.float64)
        if tcp.shape != (3,):
            raise ControllerError(f"observation tcp must be a 3-vector, got shape {tcp.shape}")
        object.__setattr__(self, "tcp", tcp)
        if not math.isfinite(self.t):
            raise ControllerError(f"observation time must be finite, got {self.t!r}")


@dataclass(frozen=True)
class Command:
    """The controller's answer to one observation."""

    target: FloatArray  # TCP setpoint, world, metres
    capture: bool = False
    moving: bool = False  # with capture: expose while moving instead of holding
    done: bool = False
    info: dict[str, Any] = field(default_factory=dict)
    activity: str = "motion"  # clock category of this tick
    compute_time: float = 0.0  # seconds of computation before the command applies

    def __post_init__(self) -> None:
        target = np.asarray(self.target, dtype=np.float64)
        if target.shape != (3,) or not np.isfinite(target).all():
            raise ControllerError(f"command target must be a finite 3-vector, got {self.target!r}")
        object.__setattr__(self, "target", target)
        if self.activity not in CATEGORIES:
            raise ControllerError(
                f"unknown activity {self.activity!r} (known: {', '.join(CATEGORIES)})"
            )
        if not math.isfinite(self.compute_time) or self.compute_time < 0:
            raise ControllerError(f"compute_time must be >= 0, got {self.compute_time!r}")


class Controller(Protocol):
    """A pure controller: reset at a start position, then stepped once per control tick."""

    def reset(self, start: ArrayLike) -> None:
        """Begin a new run with the TCP at ``start`` (world, metres)."""
        ...

    def step(self, obs: Observation) -> Command:
        """The command for the tick observed in ``obs``."""
        ...
