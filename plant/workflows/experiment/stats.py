"""95 % confidence intervals of Table I: Wilson for shares, percentile bootstrap for means.

- Shares (success rate, share inserted at the spiral centre): the Wilson score
  interval.  It keeps a width at 0/n and n/n, where a bootstrap of 20/20 has
  nothing to resample but ones and gives a zero-width interval.
- Means (insertion time, residuals) and ratios of means (speed-ups): the
  percentile bootstrap, :data:`RESAMPLES` resamples from a generator seeded
  with :data:`SEED`, so a report is reproducible.  Rows of a sample are
  resampled together (the paired trials of two arms keep their pairing);
  several strata (one per card, for the average over the cards) are
  resampled independently, each with its own size.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np
from numpy.typing import ArrayLike, NDArray

LEVEL = 0.95
"""Confidence level of every interval."""
RESAMPLES = 10_000
"""Bootstrap resamples per interval."""
SEED = 20_240_607
"""Seed of the bootstrap's generator."""


@dataclass(frozen=True)
class Interval:
    """A confidence interval ``[low, high]``."""

    low: float
    high: float

    def as_list(self) -> list[float]:
        """``[low, high]``, JSON-ready."""
        return [self.low, self.high]


def describe(level: float = LEVEL, resamples: int = RESAMPLES, seed: int = SEED) -> dict[str, str]:
    """How the intervals are computed, for the report."""
    return {
        "level": f"{level:.0%}",
        "shares": "Wilson score interval",
        "means": f"percentile bootstrap, {resamples} resamples, seed {seed}",
    }


def _z(level: float) -> float:
    if not 0 < level < 1:
        raise ValueError(f"confidence level must be in (0, 1), got {level!r}")
    return NormalDist().inv_cdf(0.5 + level / 2)


def wilson(successes: int, n: int, level: float = LEVEL) -> Interval:
    """The Wilson score interval of ``successes`` out of ``n``."""
    if n < 1 or not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n and n >= 1, got {successes}/{n}")
    z = _z(level)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    # at 0/n and n/n the bound is exactly 0 or 1 (rounding leaves 1e-16 inside otherwise)
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return Interval(low, high)


Statistic = Callable[[list[NDArray[np.float64]]], NDArray[np.float64]]
"""Maps resampled strata ``[B, n_i, k]`` (one array per stratum) to the statistic ``[B]``."""


def bootstrap(
    strata: Sequence[ArrayLike],
    statistic: Statistic,
    *,
    level: float = LEVEL,
    resamples: int = RESAMPLES,
    seed: int = SEED,
) -> Interval:
    """The percentile-bootstrap interval of ``statistic`` over ``strata``.

    Each stratum is ``[n_i]`` or ``[n_i, k]``; its rows are drawn with
    replacement, ``n_i`` per resample, independently of the other strata.
    """
    if resamples < 1:
        raise ValueError(f"resamples must be >= 1, got {resamples}")
    _z(level)
    rng = np.random.default_rng(seed)
    drawn = []
    for stratum in strata:
        a = np.asarray(stratum, dtype=np.float64)
        a = a[:, None] if a.ndim == 1 else a
        if a.ndim != 2 or a.shape[0] < 1:
            raise ValueError(f"a stratum must be [n >= 1] or [n >= 1, k], got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("bootstrap values must be finite")
        drawn.append(a[rng.integers(0, a.shape[0], size=(resamples, a.shape[0]))])
    if not drawn:
        raise ValueError("no strata to resample")
    values = np.asarray(statistic(drawn), dtype=np.float64)
    tail = (1 - level) / 2 * 100
    low, high = np.percentile(values, [tail, 100 - tail])
    return Interval(float(low), float(high))


def mean_interval(
    values: ArrayLike, *, level: float = LEVEL, resamples: int = RESAMPLES, seed: int = SEED
) -> Interval:
    """The interval of the mean of ``values``."""

    def mean(s: list[NDArray[np.float64]]) -> NDArray[np.float64]:
        out: NDArray[np.float64] = s[0][..., 0].mean(axis=1)
        return out

    return bootstrap([values], mean, level=level, resamples=resamples, seed=seed)


def _means(s: list[NDArray[np.float64]], column: int) -> NDArray[np.float64]:
    """``[B]``: the average over the strata of each stratum's mean of ``column``."""
    out: NDArray[np.float64] = np.mean([g[..., column].mean(axis=1) for g in s], axis=0)
    return out


def mean_of_means_interval(
    groups: Sequence[ArrayLike],
    *,
    level: float = LEVEL,
    resamples: int = RESAMPLES,
    seed: int = SEED,
) -> Interval:
    """The interval of the average over ``groups`` of each group's mean (each resampled alone)."""
    return bootstrap(groups, lambda s: _means(s, 0), level=level, resamples=resamples, seed=seed)


def ratio_of_means_interval(
    pairs: Sequence[ArrayLike],
    *,
    level: float = LEVEL,
    resamples: int = RESAMPLES,
    seed: int = SEED,
) -> Interval:
    """The interval of ``avg_g mean(a) / avg_g mean(b)`` over groups of paired rows ``[n_g, 2]``
    of ``(a, b)``: with one group, the ratio of the two means (a speed-up)."""
    return bootstrap(
        pairs,
        lambda s: _means(s, 0) / _means(s, 1),
        level=level,
        resamples=resamples,
        seed=seed,
    )
