"""The spiral search: insertion attempts at the nodes of a hex grid, spiralling outwards.

A pure controller (see :mod:`plant.cell.controllers._base`).  Positions are TCP
positions: ``hole_estimate`` is where the cell believes the TCP inserts — on
the *contact plane*, where the pin tips touch the board's top surface.  Each
attempt moves above the node (``hop_height`` before the contact plane along
``-l``), descends fast to ``guard_height`` above the plane, then at
``descent_speed`` to ``descent_depth`` past it, and ends on the first of:

- the plant's insertion detector fires: success, the search is done;
- the force along ``l`` exceeds ``contact_force``: the pins stand on the
  surface; the robot brakes at its acceleration limit and retracts;
- full depth is reached without either (after ``dwell_time``): a miss, retract.

A following-error watchdog ends the search as failed (``jammed`` in the
result) when the measured TCP is more than ``max_following_error`` from the
setpoint — e.g. pins caught in the board — as a real arm's controller would.

The success position is the measured TCP at detection, projected along ``l``
onto the contact plane — what a real cell's encoders report, never the
simulator's truth.  The first approach is charged to ``motion``, everything
after it to ``search``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from plant.cell.controllers._base import Command, Observation
from plant.cell.controllers.grid import hex_spiral_nodes, plane_basis
from plant.cell.motion import Brake, Hold, MotionLimits, Move, Segment
from plant.errors import ControllerError
from vsdata.cards import Card
from vsdata.types import FloatArray

_DESCENT = ("descend", "guarded", "brake", "dwell")

DESCENT_SPEED = 3e-3
"""Default speed of the guarded descent onto the surface (m/s).

Tuned on the plant: at 3 mm/s the first contact peaks near 6 N and the
force-triggered stop brakes within 10 um; at 10 mm/s the impact reaches 20 N.
"""
GUARD_HEIGHT = 0.2e-3
"""Default height above the contact plane where the fast descent hands over to the guarded one.

The contact plane is the *nominal* board; where the board may sit higher (the ``height``
condition, :mod:`plant.sim.conditions`), :meth:`SpiralSearch.from_card` raises the guard,
the hop and the descent by the board's height range, so that the part never reaches the
board at the fast descent's speed."""


@dataclass(frozen=True)
class SearchResult:
    """How a spiral search ended."""

    success: bool
    attempts: int  # descents made, the successful one included
    success_position: FloatArray | None  # measured TCP at insertion, on the contact plane
    node_index: int | None  # index of the successful node in the visiting order
    contacts: int  # attempts that ended on the surface
    misses: int  # attempts that reached full depth with neither contact nor insertion
    jammed: bool = False  # stopped by the following-error watchdog

    def info(self) -> dict[str, Any]:
        """JSON-ready form, with the result keys of :data:`plant.cell.controllers.RESULT_KEYS`."""
        return {
            "success": self.success,
            "attempts": self.attempts,
            "success_position": None
            if self.success_position is None
            else [float(v) for v in self.success_position],
            "node_index": self.node_index,
            "contacts": self.contacts,
            "misses": self.misses,
            "jammed": self.jammed,
        }


class SpiralSearch:
    """Hex-grid spiral search around ``hole_estimate`` up to ``search_radius``.

    ``tolerance`` is the diameter of the largest empty circle of the grid
    (0.1 mm in the paper).  Defaults: ``hop_height = approach_height``,
    ``descent_depth = approach_height`` (:meth:`from_card` uses the board
    thickness, past the plant's insertion threshold), ``guard_height`` =
    :data:`GUARD_HEIGHT` (at most the approach height), ``descent_speed`` =
    :data:`DESCENT_SPEED` (at most the speed limit).
    """

    def __init__(
        self,
        hole_estimate: ArrayLike,
        l: ArrayLike,  # noqa: E741 - the paper's name
        tolerance: float,
        search_radius: float,
        motion: MotionLimits,
        approach_height: float,
        *,
        contact_force: float = 2.0,
        descent_speed: float | None = None,
        guard_height: float | None = None,
        descent_depth: float | None = None,
        hop_height: float | None = None,
        dwell_time: float = 0.02,
        max_following_error: float = 0.5e-3,
    ) -> None:
        centre = np.array(hole_estimate, dtype=np.float64)
        if centre.shape != (3,) or not np.all(np.isfinite(centre)):
            raise ControllerError(f"hole estimate must be a finite 3-vector, got {hole_estimate!r}")
        basis = plane_basis(l)
        lv = np.asarray(l, dtype=np.float64)
        self.l: FloatArray = lv / np.linalg.norm(lv)
        self.hole_estimate: FloatArray = centre
        self.tolerance = float(tolerance)
        self.search_radius = float(search_radius)
        self.motion = motion
        self.approach_height = _positive("approach_height", approach_height)
        self.contact_force = _positive("contact_force", contact_force)
        self.descent_speed = _positive(
            "descent_speed",
            min(DESCENT_SPEED, motion.max_speed) if descent_speed is None else descent_speed,
        )
        self.guard_height = _positive(
            "guard_height",
            min(GUARD_HEIGHT, approach_height) if guard_height is None else guard_height,
        )
        self.descent_depth = _positive(
            "descent_depth", approach_height if descent_depth is None else descent_depth
        )
        self.hop_height = _positive(
            "hop_height", approach_height if hop_height is None else hop_height
        )
        if not (math.isfinite(dwell_time) and dwell_time >= 0):
            raise ControllerError(f"dwell_time must be >= 0, got {dwell_time!r}")
        self.dwell_time = float(dwell_time)
        self.max_following_error = _positive("max_following_error", max_following_error)
        if self.guard_height > min(self.approach_height, self.hop_height):
            raise ControllerError(
                f"guard_height {self.guard_height!r} m exceeds the approach or hop height"
            )
        self.nodes_plane: FloatArray = hex_spiral_nodes(self.tolerance, self.search_radius)
        """In-plane node offsets ``[K, 2]`` in visiting order."""
        self.nodes: FloatArray = centre + self.nodes_plane @ basis
        """Attempt positions ``[K, 3]`` on the contact plane, world, in visiting order."""
        self._guarded_limits = motion.slower(self.descent_speed)
        self._phase: str | None = None

    @classmethod
    def from_card(
        cls,
        card: Card,
        hole_estimate: ArrayLike,
        l: ArrayLike = (0.0, 0.0, -1.0),  # noqa: E741
        *,
        height_range: float | None = None,
        **overrides: Any,
    ) -> SpiralSearch:
        """A search with the card's tolerance, radius, motion limits, heights and contact force.

        It descends the board thickness past the contact plane, beyond the depth
        at which the plant reports the pins inserted (half the board thickness).

        ``height_range`` is how far the board may sit off the nominal contact plane along
        ``l`` (default: the card's ``[conditions] height``; the cell's world may know a
        smaller one, 0 in the clean world): the guard height (given or
        :data:`GUARD_HEIGHT`), the hop height (given or the approach height) and the
        descent depth grow by it, so the fast descent stops short of the highest board
        and the guarded one reaches past the lowest.
        """
        stand_off = card.conditions.height if height_range is None else float(height_range)
        if not (math.isfinite(stand_off) and stand_off >= 0):
            raise ControllerError(f"height_range must be >= 0, got {height_range!r}")
        kwargs: dict[str, Any] = {
            "tolerance": card.collection.search_tolerance,
            "search_radius": card.collection.search_radius,
            "motion": MotionLimits.from_card(card),
            "approach_height": card.robot.approach_height,
            "contact_force": card.robot.contact_force,
            "descent_depth": card.hole.board_thickness,
        }
        kwargs.update(overrides)
        if stand_off > 0:
            approach = kwargs["approach_height"]
            guard = kwargs.get("guard_height")
            kwargs["guard_height"] = (
                min(GUARD_HEIGHT, approach) if guard is None else guard
            ) + stand_off
            hop = kwargs.get("hop_height")
            kwargs["hop_height"] = (approach if hop is None else hop) + stand_off
            kwargs["approach_height"] = max(approach, kwargs["guard_height"])
            kwargs["descent_depth"] = kwargs["descent_depth"] + stand_off
        return cls(hole_estimate, l, **kwargs)

    # --- the state machine ---------------------------------------------------

    def reset(self, start: ArrayLike) -> None:
        """Begin a search with the TCP at ``start``."""
        p = np.array(start, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ControllerError(f"start must be a finite 3-vector, got {start!r}")
        self._start = p
        self._phase = "start"
        self._node = 0
        self._attempts = 0
        self._contacts = 0
        self._misses = 0
        self._segment: Segment = Hold(p, 0.0)
        self._t0 = 0.0
        self._last_t = -math.inf
        self._result: SearchResult | None = None
        self._final: Command | None = None

    @property
    def result(self) -> SearchResult | None:
        """The outcome once the search is done, else None."""
        return self._result

    @property
    def attempts(self) -> int:
        """Descents started so far."""
        return self._attempts if self._phase is not None else 0

    @property
    def phase(self) -> str | None:
        """The current phase (``approach``, ``descend``, ``guarded``, ``brake``, ``dwell``,
        ``retract``, ``lateral``, ``done``), None before :meth:`reset`."""
        return self._phase

    def step(self, obs: Observation) -> Command:
        """The setpoint for the tick observed in ``obs``."""
        if self._phase is None:
            raise ControllerError("SpiralSearch.step() called before reset()")
        if self._final is not None:
            return self._final
        t = obs.t
        if t < self._last_t - 1e-12:
            raise ControllerError(f"time went backwards: {t!r} s after {self._last_t!r} s")
        self._last_t = t
        if self._phase == "start":
            self._begin(Move(self._start, self._above(0), self.motion), t, "approach")
        if self._phase in _DESCENT:
            if obs.inserted:
                return self._succeed(obs, t)
            if obs.force > self.contact_force and self._phase in ("descend", "guarded"):
                tau = t - self._t0
                seg = self._segment
                self._contacts += 1
                brake = Brake(seg.position(tau), seg.velocity(tau), self.motion)
                self._begin(brake, t, "brake")
        while t >= self._t0 + self._segment.duration:
            self._advance(self._t0 + self._segment.duration, obs)
            if self._final is not None:
                return self._final
        target = self._segment.position(t - self._t0)
        lag = target - obs.tcp
        if math.sqrt(float(lag @ lag)) > self.max_following_error:
            self._finish(None, None, obs.tcp, jammed=True)
            assert self._final is not None
            return self._final
        activity = "motion" if self._phase == "approach" else "search"
        return Command(
            target, activity=activity, info={"phase": self._phase, "attempt": self._attempts}
        )

    # --- internals -------------------------------------------------------------

    def _above(self, k: int) -> FloatArray:
        height = self.approach_height if k == 0 and self._attempts == 0 else self.hop_height
        out: FloatArray = self.nodes[k] - self.l * height
        return out

    def _begin(self, segment: Segment, t0: float, phase: str) -> None:
        self._segment = segment
        self._t0 = t0
        self._phase = phase

    def _start_attempt(self, t0: float) -> None:
        self._attempts += 1
        node = self.nodes[self._node]
        here = self._segment.end
        self._begin(Move(here, node - self.l * self.guard_height, self.motion), t0, "descend")

    def _advance(self, t_end: float, obs: Observation) -> None:
        phase = self._phase
        node = self.nodes[self._node]
        if phase in ("approach", "lateral"):
            self._start_attempt(t_end)
        elif phase == "descend":
            deep = node + self.l * self.descent_depth
            self._begin(Move(self._segment.end, deep, self._guarded_limits), t_end, "guarded")
        elif phase == "guarded":
            self._begin(Hold(self._segment.end, self.dwell_time), t_end, "dwell")
        elif phase in ("dwell", "brake"):
            if phase == "dwell":
                self._misses += 1
            up = node - self.l * self.hop_height
            self._begin(Move(self._segment.end, up, self.motion), t_end, "retract")
        elif phase == "retract":
            if self._node + 1 >= len(self.nodes):
                self._finish(None, None, self._segment.end)
                return
            self._node += 1
            self._begin(
                Move(self._segment.end, self._above(self._node), self.motion), t_end, "lateral"
            )
        else:  # pragma: no cover - every phase is handled above
            raise ControllerError(f"spiral search in unknown phase {phase!r}")

    def _succeed(self, obs: Observation, t: float) -> Command:
        node = self.nodes[self._node]
        measured = obs.tcp - float((obs.tcp - node) @ self.l) * self.l
        hold = self._segment.position(t - self._t0)
        self._finish(measured, self._node, hold)
        assert self._final is not None
        return self._final

    def _finish(
        self,
        position: FloatArray | None,
        node: int | None,
        hold: FloatArray,
        jammed: bool = False,
    ) -> None:
        self._result = SearchResult(
            success=position is not None,
            attempts=self._attempts,
            success_position=position,
            node_index=node,
            contacts=self._contacts,
            misses=self._misses,
            jammed=jammed,
        )
        self._phase = "done"
        info = self._result.info()
        info["phase"] = "done"
        self._final = Command(hold, done=True, info=info, activity="search")


def _positive(name: str, value: float) -> float:
    if not math.isfinite(value) or value <= 0:
        raise ControllerError(f"{name} must be positive and finite, got {value!r}")
    return float(value)
