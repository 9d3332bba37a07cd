"""Controllers run in sequence: positioning stages, then the search where the last one ended.

A pure controller (see :mod:`plant.cell.controllers._base`).  Each positioning
stage (the visual servo, later a pose stage) starts where the one before it
left the TCP and ends with a ``done`` command whose target is where it leaves
it.  The search (the spiral) is built last, centred on the contact plane below
that hand-over point, and ends the chain: its final command is the chain's,
with each stage's final ``info`` under the stage's name and ``handover`` the
point the search started from.  With no positioning stage the search is
centred below the start.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from plant.cell.controllers._base import Command, Controller, Observation
from plant.errors import ControllerError
from vsdata.labels import unit
from vsdata.types import FloatArray

SearchFactory = Callable[[FloatArray], Controller]
"""Builds the final search around a centre on the contact plane."""


class Chain:
    """``stages`` (``(name, controller)`` pairs) in order, then ``make_search(centre)``.

    ``l`` is the insertion direction and ``contact_plane`` a point of the plane
    the search centre is projected onto (the cell's hole estimate).
    """

    def __init__(
        self,
        stages: Sequence[tuple[str, Controller]],
        make_search: SearchFactory,
        l: ArrayLike,  # noqa: E741 - the paper's name
        contact_plane: ArrayLike,
    ) -> None:
        names = [name for name, _ in stages]
        if len(set(names)) != len(names):
            raise ControllerError(f"stage names must be unique, got {names}")
        for reserved in ("handover",):
            if reserved in names:
                raise ControllerError(f"{reserved!r} is not a stage name")
        self.stages: tuple[tuple[str, Controller], ...] = tuple(stages)
        self.make_search = make_search
        self.l: FloatArray = unit(l)
        self.contact_plane: FloatArray = np.asarray(contact_plane, dtype=np.float64)
        if self.contact_plane.shape != (3,):
            raise ControllerError(f"contact_plane must be a 3-vector, got {contact_plane!r}")
        self.search: Controller | None = None
        self._current = -1
        self._infos: dict[str, dict[str, object]] = {}
        self._handover: FloatArray | None = None

    @property
    def handover(self) -> FloatArray | None:
        """Where the search started (the last stage's final target), once it has."""
        return self._handover

    def reset(self, start: ArrayLike) -> None:
        """Begin with the first stage (or the search when there is none)."""
        p = np.array(start, dtype=np.float64)
        self.search = None
        self._infos = {}
        self._handover = None
        self._current = 0
        if self.stages:
            self.stages[0][1].reset(p)
        else:
            self._start_search(p)

    def _start_search(self, p: FloatArray) -> None:
        centre = p - float((p - self.contact_plane) @ self.l) * self.l
        self.search = self.make_search(centre)
        self.search.reset(p)
        self._handover = p.copy()

    def step(self, obs: Observation) -> Command:
        """The current stage's command; a finished stage hands over within the same tick."""
        if self._current < 0:
            raise ControllerError("Chain.step() called before reset()")
        while self.search is None:
            name, stage = self.stages[self._current]
            command = stage.step(obs)
            if not command.done:
                return command
            self._infos[name] = dict(command.info)
            target = np.asarray(command.target, dtype=np.float64)
            self._current += 1
            if self._current < len(self.stages):
                self.stages[self._current][1].reset(target)
            else:
                self._start_search(target)
        command = self.search.step(obs)
        if not command.done or not self.stages:
            return command
        info = dict(command.info)
        info.update(self._infos)
        assert self._handover is not None
        info["handover"] = [float(v) for v in self._handover]
        return Command(command.target, done=True, info=info, activity=command.activity)
