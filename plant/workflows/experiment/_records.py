"""One trial of the Table I experiment and the per-card, per-arm summary of many trials."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from plant.workflows.experiment import stats
from plant.workflows.experiment.stats import Interval

BREAKDOWN_KEYS = ("capture", "inference", "motion", "search")

# Table I of Haugaard et al.: mean insertion times in seconds (real cell).
PAPER_TABLE_I: dict[str, dict[str, float]] = {
    "vs": {"PH": 1.7, "LED": 1.8, "C1": 2.0, "DSUB": 1.7, "C2": 2.3, "Avg": 1.9},
    "no vs": {"PH": 11.8, "LED": 47.5, "C1": 42.7, "DSUB": 11.3, "C2": 47.8, "Avg": 32.2},
}


@dataclass(frozen=True)
class Trial:
    """The outcome of one arm on one draw (a trial index of a card)."""

    component: str
    arm: str
    index: int
    offset: list[float]  # the sampled initial error, in plane, world, metres
    variation_seed: int  # seed of the plant's variation (the same for every arm)
    success: bool
    timed_out: bool
    attempts: int
    insertion_time: float  # seconds of simulated time, from above the hole to success
    breakdown: dict[str, float]  # capture / inference / motion / search, seconds
    retrospective_initial_error: float | None  # |success - start| in plane (None: failed)
    true_initial_error: float  # |truth - start| in plane, metres (simulator only)
    retrospective_residual: float | None = None  # |success - handover| (positioning arms)
    true_residual: float | None = None  # |truth - handover| (positioning arms)
    servo_corrections: list[float] = field(default_factory=list)  # |e| per servo iteration
    world: str = "none"  # the world of conditions (records written before worlds: the clean one)
    covered: list[list[float]] = field(default_factory=list)
    """Per image capture of the run, per camera, the fraction of its crop an occluder covered."""

    @property
    def mean_covered(self) -> float | None:
        """The mean covered fraction over every crop the run captured (None: no capture)."""
        crops = [v for capture in self.covered for v in capture]
        return float(np.mean(crops)) if crops else None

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
    """Statistics of the trials of one card and arm, with 95 % intervals (:mod:`.stats`)."""

    component: str
    arm: str
    trials: int
    successes: int
    success_rate: float
    success_ci: Interval  # Wilson
    centre: int
    centre_share: float
    centre_ci: Interval  # Wilson
    mean_time: float  # over all trials, failures counted with their (long) time
    mean_time_ci: Interval  # percentile bootstrap
    mean_attempts: float
    breakdown: dict[str, float]  # mean seconds per trial
    mean_retrospective_residual: float | None
    mean_true_residual: float | None
    mean_true_residual_ci: Interval | None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (intervals as ``[low, high]``)."""
        out = asdict(self)
        for key, value in out.items():
            if isinstance(value, dict) and set(value) == {"low", "high"}:
                out[key] = [value["low"], value["high"]]
        return out


def summarise(trials: list[Trial], component: str, arm: str) -> Summary:
    """Summary of the trials of ``component`` with ``arm`` (a ValueError if there are none)."""
    chosen = [t for t in trials if t.component == component and t.arm == arm]
    if not chosen:
        raise ValueError(f"no trials for {component} / {arm}")
    n = len(chosen)
    successes = sum(t.success for t in chosen)
    centre = sum(t.at_centre for t in chosen)
    times = [t.insertion_time for t in chosen]
    retro = [t.retrospective_residual for t in chosen if t.retrospective_residual is not None]
    true = [t.true_residual for t in chosen if t.true_residual is not None]
    return Summary(
        component=component,
        arm=arm,
        trials=n,
        successes=successes,
        success_rate=successes / n,
        success_ci=stats.wilson(successes, n),
        centre=centre,
        centre_share=centre / n,
        centre_ci=stats.wilson(centre, n),
        mean_time=float(np.mean(times)),
        mean_time_ci=stats.mean_interval(times),
        mean_attempts=float(np.mean([t.attempts for t in chosen])),
        breakdown={
            k: float(np.mean([t.breakdown.get(k, 0.0) for t in chosen])) for k in BREAKDOWN_KEYS
        },
        mean_retrospective_residual=float(np.mean(retro)) if retro else None,
        mean_true_residual=float(np.mean(true)) if true else None,
        mean_true_residual_ci=stats.mean_interval(true) if true else None,
    )


def arms_of(trials: list[Trial]) -> list[str]:
    """The arms of ``trials`` in the order they first appear."""
    return list(dict.fromkeys(t.arm for t in trials))


def components_of(trials: list[Trial]) -> list[str]:
    """The cards of ``trials`` in the order they first appear."""
    return list(dict.fromkeys(t.component for t in trials))


def worlds_of(trials: list[Trial]) -> list[str]:
    """The worlds of ``trials`` in the order they first appear."""
    return list(dict.fromkeys(t.world for t in trials))


def summarise_all(trials: list[Trial]) -> dict[str, dict[str, Summary]]:
    """``{arm: {component: Summary}}`` for every arm and component present."""
    components = components_of(trials)
    return {a: {c: summarise(trials, c, a) for c in components} for a in arms_of(trials)}
