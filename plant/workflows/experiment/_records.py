"""One trial of the Table I experiment and the per-component summary of many trials."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

METHODS = ("vs", "no vs")
BREAKDOWN_KEYS = ("capture", "inference", "motion", "search")

# Table I of Haugaard et al.: mean insertion times in seconds (real cell).
PAPER_TABLE_I: dict[str, dict[str, float]] = {
    "vs": {"PH": 1.7, "LED": 1.8, "C1": 2.0, "DSUB": 1.7, "C2": 2.3, "Avg": 1.9},
    "no vs": {"PH": 11.8, "LED": 47.5, "C1": 42.7, "DSUB": 11.3, "C2": 47.8, "Avg": 32.2},
}


@dataclass(frozen=True)
class Trial:
    """The outcome of one insertion attempt sequence (servo + spiral, or spiral only)."""

    component: str
    method: str  # "vs" or "no vs"
    index: int
    success: bool
    attempts: int
    insertion_time: float  # seconds of simulated time, from above the hole to success
    breakdown: dict[str, float]  # capture / inference / motion / search, seconds
    retrospective_initial_error: float  # |success - start| in plane, metres
    true_initial_error: float  # |truth - start| in plane, metres (simulator only)
    retrospective_residual: float | None = None  # |success - servoed| (vs only)
    true_residual: float | None = None  # |truth - servoed| (vs only)
    servo_corrections: list[float] = field(default_factory=list)  # |e| per iteration

    @property
    def at_centre(self) -> bool:
        """Inserted at the spiral centre (the first attempt)."""
        return self.success and self.attempts == 1

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Trial:
        """Inverse of :meth:`to_dict`."""
        return cls(**data)


@dataclass(frozen=True)
class Summary:
    """Statistics of the trials of one component and method."""

    component: str
    method: str
    trials: int
    success_rate: float
    centre_share: float
    mean_time: float  # over all trials, failures counted with their (long) time
    mean_attempts: float
    breakdown: dict[str, float]  # mean seconds per trial
    mean_retrospective_residual: float | None
    mean_true_residual: float | None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return asdict(self)


def _mean_or_none(values: list[float | None]) -> float | None:
    present = [v for v in values if v is not None]
    return float(np.mean(present)) if present else None


def summarise(trials: list[Trial], component: str, method: str) -> Summary:
    """Summary of the trials of ``component`` with ``method`` (a ValueError if there are none)."""
    chosen = [t for t in trials if t.component == component and t.method == method]
    if not chosen:
        raise ValueError(f"no trials for {component} / {method}")
    return Summary(
        component=component,
        method=method,
        trials=len(chosen),
        success_rate=float(np.mean([t.success for t in chosen])),
        centre_share=float(np.mean([t.at_centre for t in chosen])),
        mean_time=float(np.mean([t.insertion_time for t in chosen])),
        mean_attempts=float(np.mean([t.attempts for t in chosen])),
        breakdown={
            k: float(np.mean([t.breakdown.get(k, 0.0) for t in chosen])) for k in BREAKDOWN_KEYS
        },
        mean_retrospective_residual=_mean_or_none([t.retrospective_residual for t in chosen]),
        mean_true_residual=_mean_or_none([t.true_residual for t in chosen]),
    )


def summarise_all(trials: list[Trial]) -> dict[str, dict[str, Summary]]:
    """``{method: {component: Summary}}`` for every component and method present."""
    components = list(dict.fromkeys(t.component for t in trials))
    methods = [m for m in METHODS if any(t.method == m for t in trials)]
    return {m: {c: summarise(trials, c, m) for c in components} for m in methods}
