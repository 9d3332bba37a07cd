"""The spiral search: insertion attempts at the nodes of a hex grid, spiralling outwards.

A pure controller (see :mod:`plant.cell.controllers._base`).  Positions are TCP
positions: ``hole_estimate`` is where the cell believes the TCP inserts — on
the *contact plane*, where the pin tips touch the board's top surface.  Each
attempt moves above the node (``hop_height`` before the contact plane along
``-l``), descends fast to ``guard_height`` above the plane (the stand-off), then at
``descent_speed`` to ``descent_depth`` past it, and ends on the first of:

- the plant's insertion detector fires: success, the search is done;
- the force along ``l`` exceeds ``contact_force``: the pins stand on the
  surface; the robot brakes at its acceleration limit and retracts;
- full depth is reached without either (after ``dwell_time``): a miss, retract.

Three options make the descent faster (each off by default, each a card key of
``[robot]``, :meth:`SpiralSearch.from_card`):

- ``in_hole_speed``: the guarded descent stops ``entry_depth`` past the lowest board
  the cell allows for; no contact force by then means the pin tips are below the board
  top, i.e. in their holes (the board would have stopped them), and the rest of the
  way runs at ``in_hole_speed`` (the contact-force limit still brakes it);
- ``declare_depth``: the search declares the insertion when the measured TCP is that
  far past the lowest board with the force below ``contact_force`` (``declared`` in the
  result), instead of waiting for the plant's detector deeper down; the cell's loop
  checks a declared insertion against the plant (:func:`plant.cell.loop.run_controller`);
- ``direct_descent``: the first attempt descends from where the search starts (where a
  positioning stage left the TCP) instead of climbing to the approach height first.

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

_DESCENT = ("descend", "guarded", "inhole", "declare", "brake", "dwell")
_MOVING_DOWN = ("descend", "guarded", "inhole")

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
ENTRY_DEPTH = 0.1e-3
"""Default depth past the lowest board the guarded descent reaches before the in-hole speed."""
DECLARE_SLACK = 5e-6
"""How far short of the declared depth the measured TCP may be (it lags the setpoint)."""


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
    declared: bool = False  # success declared at declare_depth, not by the plant's detector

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
            "declared": self.declared,
        }


class SpiralSearch:
    """Hex-grid spiral search around ``hole_estimate`` up to ``search_radius``.

    ``tolerance`` is the diameter of the largest empty circle of the grid
    (0.1 mm in the paper).  Defaults: ``hop_height = approach_height``,
    ``descent_depth = approach_height`` (:meth:`from_card` uses the board
    thickness, past the plant's insertion threshold), ``guard_height`` =
    :data:`GUARD_HEIGHT` (at most the approach height), ``descent_speed`` =
    :data:`DESCENT_SPEED` (at most the speed limit).  ``board_range`` is how far the
    board may sit below the contact plane along ``l``: the entry and declared depths are
    counted past that lowest board.  ``in_hole_speed``, ``entry_depth``,
    ``declare_depth`` and ``direct_descent``: see the module docstring.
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
        in_hole_speed: float | None = None,
        entry_depth: float | None = None,
        declare_depth: float | None = None,
        direct_descent: bool = False,
        board_range: float = 0.0,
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
        if not (math.isfinite(board_range) and board_range >= 0):
            raise ControllerError(f"board_range must be >= 0, got {board_range!r}")
        self.board_range = float(board_range)
        self.in_hole_speed = (
            None
            if in_hole_speed is None
            else min(_positive("in_hole_speed", in_hole_speed), motion.max_speed)
        )
        entry = ENTRY_DEPTH if entry_depth is None else float(entry_depth)
        if not (math.isfinite(entry) and entry >= 0):
            raise ControllerError(f"entry_depth must be >= 0, got {entry_depth!r}")
        self.entry_depth = entry
        self.declare_depth = (
            None if declare_depth is None else _positive("declare_depth", declare_depth)
        )
        floor = self.descent_depth - self.board_range
        if self.in_hole_speed is not None and self.entry_depth >= floor:
            raise ControllerError(
                f"entry_depth {self.entry_depth!r} m does not lie above the descent depth"
            )
        if self.declare_depth is not None and not (
            (self.entry_depth if self.in_hole_speed is not None else 0.0)
            <= self.declare_depth
            <= floor
        ):
            raise ControllerError(
                f"declare_depth {self.declare_depth!r} m must lie between the entry depth and"
                " the descent depth"
            )
        self.direct_descent = bool(direct_descent)
        self.nodes_plane: FloatArray = hex_spiral_nodes(self.tolerance, self.search_radius)
        """In-plane node offsets ``[K, 2]`` in visiting order."""
        self.nodes: FloatArray = centre + self.nodes_plane @ basis
        """Attempt positions ``[K, 3]`` on the contact plane, world, in visiting order."""
        self._guarded_limits = motion.slower(self.descent_speed)
        self._in_hole_limits = (
            None if self.in_hole_speed is None else motion.slower(self.in_hole_speed)
        )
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

        The card's optional descent keys of ``[robot]`` (``guard_height``,
        ``descent_speed``, ``in_hole_speed``, ``entry_depth``, ``declare_depth``,
        ``direct_descent``) are the defaults of the arguments of the same names.

        ``height_range`` is how far the board may sit off the nominal contact plane along
        ``l`` (default: the card's ``[conditions] height``; the cell's world may know a
        smaller one, 0 in the clean world): the guard height (given or
        :data:`GUARD_HEIGHT`), the hop height (given or the approach height) and the
        descent depth grow by it, so the fast descent stops short of the highest board
        and the guarded one reaches past the lowest; the entry and declared depths are
        counted past the lowest board.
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
        robot = card.robot
        for key in ("guard_height", "descent_speed", "in_hole_speed", "entry_depth"):
            if getattr(robot, key) is not None:
                kwargs[key] = getattr(robot, key)
        if robot.declare_depth is not None:
            kwargs["declare_depth"] = robot.declare_depth
        if robot.direct_descent:
            kwargs["direct_descent"] = True
        kwargs.update(overrides)
        kwargs["board_range"] = stand_off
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
            if self._descends_directly():
                self._segment = Hold(self._start, 0.0)
                self._start_attempt(t)
            else:
                self._begin(Move(self._start, self._above(0), self.motion), t, "approach")
        if self._phase in _DESCENT:
            if obs.inserted:
                return self._succeed(obs, t)
            if self._phase == "declare" and self._declared(obs):
                return self._succeed(obs, t, declared=True)
            if obs.force > self.contact_force and self._phase in _MOVING_DOWN:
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

    def _descends_directly(self) -> bool:
        """``direct_descent`` and the start lies over the first node (within half the
        tolerance in the plane), above the contact plane."""
        if not self.direct_descent:
            return False
        offset = self._start - self.nodes[0]
        along = float(offset @ self.l)
        lateral = offset - along * self.l
        return along <= 0.0 and math.sqrt(float(lateral @ lateral)) <= self.tolerance / 2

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
        if float((node - here) @ self.l) < self.guard_height:  # started below the stand-off
            self._begin(Move(here, here, self.motion), t0, "descend")
        else:
            self._begin(Move(here, node - self.l * self.guard_height, self.motion), t0, "descend")

    def _past_board(self, depth: float) -> FloatArray:
        """The point ``depth`` past the lowest board under the current node."""
        out: FloatArray = self.nodes[self._node] + self.l * (depth + self.board_range)
        return out

    def _declared(self, obs: Observation) -> bool:
        """The measured TCP has reached the declared depth with the force below the limit."""
        assert self.declare_depth is not None
        node = self.nodes[self._node]
        past = float((obs.tcp - node) @ self.l) - self.board_range
        return past >= self.declare_depth - DECLARE_SLACK and obs.force <= self.contact_force

    def _advance(self, t_end: float, obs: Observation) -> None:
        phase = self._phase
        node = self.nodes[self._node]
        if phase in ("approach", "lateral"):
            self._start_attempt(t_end)
        elif phase == "descend":
            if self._in_hole_limits is not None:
                deep = self._past_board(self.entry_depth)
            elif self.declare_depth is not None:
                deep = self._past_board(self.declare_depth)
            else:
                deep = node + self.l * self.descent_depth
            self._begin(Move(self._segment.end, deep, self._guarded_limits), t_end, "guarded")
        elif phase == "guarded" and self._in_hole_limits is not None:
            # no contact force down to the entry depth: the pins are in their holes
            deep = (
                node + self.l * self.descent_depth
                if self.declare_depth is None
                else self._past_board(self.declare_depth)
            )
            self._begin(Move(self._segment.end, deep, self._in_hole_limits), t_end, "inhole")
        elif phase in ("guarded", "inhole") and self.declare_depth is not None:
            self._begin(Hold(self._segment.end, self.dwell_time), t_end, "declare")
        elif phase in ("guarded", "inhole"):
            self._begin(Hold(self._segment.end, self.dwell_time), t_end, "dwell")
        elif phase == "declare":  # the declared depth not reached: a miss, retract
            self._misses += 1
            up = node - self.l * self.hop_height
            self._begin(Move(self._segment.end, up, self.motion), t_end, "retract")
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

    def _succeed(self, obs: Observation, t: float, declared: bool = False) -> Command:
        node = self.nodes[self._node]
        measured = obs.tcp - float((obs.tcp - node) @ self.l) * self.l
        hold = self._segment.position(t - self._t0)
        self._finish(measured, self._node, hold, declared=declared)
        assert self._final is not None
        return self._final

    def _finish(
        self,
        position: FloatArray | None,
        node: int | None,
        hold: FloatArray,
        jammed: bool = False,
        declared: bool = False,
    ) -> None:
        self._result = SearchResult(
            success=position is not None,
            attempts=self._attempts,
            success_position=position,
            node_index=node,
            contacts=self._contacts,
            misses=self._misses,
            jammed=jammed,
            declared=declared,
        )
        self._phase = "done"
        info = self._result.info()
        info["phase"] = "done"
        self._final = Command(hold, done=True, info=info, activity="search")


def _positive(name: str, value: float) -> float:
    if not math.isfinite(value) or value <= 0:
        raise ControllerError(f"{name} must be positive and finite, got {value!r}")
    return float(value)
