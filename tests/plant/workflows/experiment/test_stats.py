"""The intervals of Table I against values computed by hand or given in textbooks."""

from __future__ import annotations

import numpy as np
import pytest

from plant.workflows.experiment import stats


@pytest.mark.parametrize(
    ("k", "n", "low", "high"),
    [
        # Wilson score interval, 95 %: e.g. Newcombe (1998), Table I; Agresti & Coull (1998)
        (20, 20, 0.8389, 1.0),
        (0, 20, 0.0, 0.1611),
        (10, 20, 0.2993, 0.7007),
        (1, 10, 0.0179, 0.4042),
    ],
)
def test_wilson_matches_textbook_values(k: int, n: int, low: float, high: float) -> None:
    ci = stats.wilson(k, n)
    assert ci.low == pytest.approx(low, abs=1e-4)
    assert ci.high == pytest.approx(high, abs=1e-4)


def test_wilson_keeps_a_width_where_a_bootstrap_has_none() -> None:
    ones = np.ones(20)
    assert stats.mean_interval(ones).as_list() == [1.0, 1.0]  # the bootstrap of 20/20
    ci = stats.wilson(20, 20)
    assert ci.high == 1.0 and ci.low < 0.85
    assert stats.wilson(19, 20, level=0.99).low < stats.wilson(19, 20).low  # wider at 99 %


def test_wilson_refuses_impossible_counts() -> None:
    for k, n in ((21, 20), (-1, 20), (0, 0)):
        with pytest.raises(ValueError):
            stats.wilson(k, n)
    with pytest.raises(ValueError, match="level"):
        stats.wilson(1, 2, level=1.0)


def test_bootstrap_of_the_mean_by_enumeration() -> None:
    # Means of 3 draws from {1, 2, 3}: P(mean = 1) = P(mean = 3) = 1/27 = 3.7 % > 2.5 %,
    # so the 2.5 and 97.5 percentiles are exactly 1 and 3.
    assert stats.mean_interval([1.0, 2.0, 3.0]).as_list() == [1.0, 3.0]
    # Constant samples have nothing to resample.
    assert stats.mean_interval([4.2] * 7).as_list() == [4.2, 4.2]


def test_bootstrap_of_the_mean_approaches_the_normal_interval() -> None:
    values = np.arange(100.0)  # mean 49.5, sd (1/n) 28.866: se 2.8866, +-1.96 se = +-5.658
    ci = stats.mean_interval(values)
    assert ci.low == pytest.approx(49.5 - 5.658, abs=0.3)
    assert ci.high == pytest.approx(49.5 + 5.658, abs=0.3)
    assert stats.mean_interval(values) == ci  # a fixed seed: the same interval every time
    other = stats.mean_interval(values, seed=stats.SEED + 1)
    assert other != ci and other.low == pytest.approx(ci.low, abs=0.3)


def test_means_of_strata_resample_each_stratum_alone() -> None:
    # a constant group (mean 5) and {1, 3} (resampled means 1, 2, 3 with 1/4, 1/2, 1/4):
    # the average of the two means is 3, 3.5 or 4, so the interval is exactly [3, 4].
    assert stats.mean_of_means_interval([[5.0, 5.0, 5.0], [1.0, 3.0]]).as_list() == [3.0, 4.0]


def test_ratio_of_means_keeps_the_pairs() -> None:
    a = np.arange(1.0, 21.0)
    # perfectly paired: every resample has the same mean above and below, the ratio is 1
    assert stats.ratio_of_means_interval([np.column_stack([a, a])]).as_list() == [1.0, 1.0]
    # a constant denominator 2: the same resamples as the mean's, halved
    ratio = stats.ratio_of_means_interval([np.column_stack([a, np.full(20, 2.0)])])
    mean = stats.mean_interval(a)
    assert ratio.low == pytest.approx(mean.low / 2) and ratio.high == pytest.approx(mean.high / 2)


def test_bootstrap_refuses_what_it_cannot_resample() -> None:
    with pytest.raises(ValueError, match="finite"):
        stats.mean_interval([1.0, float("nan")])
    with pytest.raises(ValueError, match="stratum"):
        stats.mean_interval([])
    with pytest.raises(ValueError, match="resamples"):
        stats.mean_interval([1.0], resamples=0)


def test_the_method_is_stated() -> None:
    text = stats.describe()
    assert text["level"] == "95%" and text["shares"] == "Wilson score interval"
    assert f"{stats.RESAMPLES} resamples" in text["means"] and str(stats.SEED) in text["means"]


@pytest.mark.parametrize("n", [13, 15, 19, 33, 50])
def test_wilson_holds_the_observed_share_at_0_and_n(n: int) -> None:
    # sizes whose bound rounded to a hair inside 0 or 1
    assert stats.wilson(n, n).high == 1.0 and stats.wilson(0, n).low == 0.0
    assert stats.wilson(n, n).low < 1.0 and stats.wilson(0, n).high > 0.0
