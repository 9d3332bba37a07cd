"""Simulated-time accounting: where an insertion's time goes.

Insertion time, as in Table I of the paper, is read off the simulated clock,
never off the wall clock.  Every control tick is charged to one category:
``motion`` (moving the robot, e.g. the servo's corrections and the approach),
``capture`` (image exposure, the robot standing still), ``inference`` (the
regressor's forward passes, the robot waiting) and ``search`` (spiral-search
attempts).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from plant.errors import ControllerError

CATEGORIES: tuple[str, ...] = ("motion", "capture", "inference", "search")


@dataclass(frozen=True)
class TimeBreakdown:
    """Simulated seconds per category; ``total`` is their sum."""

    motion: float = 0.0
    capture: float = 0.0
    inference: float = 0.0
    search: float = 0.0

    @property
    def total(self) -> float:
        """Seconds over every category."""
        return self.motion + self.capture + self.inference + self.search

    def __add__(self, other: TimeBreakdown) -> TimeBreakdown:
        return TimeBreakdown(*(getattr(self, c) + getattr(other, c) for c in CATEGORIES))

    def as_dict(self) -> dict[str, float]:
        """JSON-ready form, with the total."""
        out = {c: float(getattr(self, c)) for c in CATEGORIES}
        out["total"] = self.total
        return out


class SimClock:
    """Accumulates simulated time per category while a controller runs."""

    def __init__(self) -> None:
        self._seconds = dict.fromkeys(CATEGORIES, 0.0)

    def charge(self, category: str, seconds: float) -> None:
        """Add ``seconds`` (finite, >= 0) to ``category`` (one of :data:`CATEGORIES`)."""
        if category not in self._seconds:
            raise ControllerError(
                f"unknown time category {category!r} (known: {', '.join(CATEGORIES)})"
            )
        if not math.isfinite(seconds) or seconds < 0:
            raise ControllerError(f"cannot charge {seconds!r} s to {category!r}")
        self._seconds[category] += seconds

    @property
    def total(self) -> float:
        """Simulated seconds charged so far."""
        return sum(self._seconds.values())

    def breakdown(self) -> TimeBreakdown:
        """A snapshot of the seconds per category."""
        return TimeBreakdown(**self._seconds)
