"""The experiment's summaries and report against a hand-checked small case."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import pytest

from plant.workflows.experiment import DEFAULT_ARMS, Arm, stats
from plant.workflows.experiment._records import Trial, summarise, summarise_all
from plant.workflows.experiment._report import table_i, table_markdown, write_report


def _trial(
    component: str, arm: str, i: int, success: bool, attempts: int, time: float, **kw: float
) -> Trial:
    return Trial(
        component=component,
        arm=arm,
        index=i,
        offset=[0.1e-3 * i, 0.0, 0.0],
        variation_seed=100 + i,
        success=success,
        timed_out=not success,
        attempts=attempts,
        insertion_time=time,
        breakdown={
            "capture": kw.get("capture", 0.0),
            "inference": 0.0,
            "motion": 0.1,
            "search": time - 0.1,
        },
        retrospective_initial_error=kw.get("retro", 0.5e-3) if success else None,
        true_initial_error=kw.get("true", 0.5e-3),
        retrospective_residual=kw.get("rres"),
        true_residual=kw.get("tres"),
    )


@pytest.fixture
def trials() -> list[Trial]:
    return [
        _trial("LED", "vs", 0, True, 1, 2.0, capture=0.5, rres=0.02e-3, tres=0.03e-3),
        _trial("LED", "no vs", 0, True, 40, 20.0),
        _trial("LED", "vs", 1, True, 3, 4.0, capture=0.5, rres=0.06e-3, tres=0.05e-3),
        _trial("LED", "no vs", 1, False, 300, 100.0),
        _trial("PH", "vs", 0, True, 1, 1.0, rres=0.0, tres=0.01e-3),
        _trial("PH", "no vs", 0, True, 1, 1.0),
    ]


def test_summary_matches_hand_computation(trials: list[Trial]) -> None:
    s = summarise(trials, "LED", "vs")
    assert (s.trials, s.successes, s.centre) == (2, 2, 1)
    assert s.success_rate == 1.0
    assert s.centre_share == 0.5  # one of two at the first attempt
    assert s.mean_time == pytest.approx(3.0)
    assert s.mean_attempts == pytest.approx(2.0)
    assert s.breakdown["capture"] == pytest.approx(0.5)
    assert s.mean_true_residual == pytest.approx(0.04e-3)
    assert s.mean_retrospective_residual == pytest.approx(0.04e-3)
    # 2/2 keeps a width (Wilson); the times 2 and 4 resample to means of 2, 3, 4
    assert s.success_ci == stats.wilson(2, 2) and s.success_ci.low < 0.35
    assert s.centre_ci == stats.wilson(1, 2)
    assert s.mean_time_ci.as_list() == [2.0, 4.0]
    n = summarise(trials, "LED", "no vs")
    assert (n.successes, n.success_rate, n.centre_share) == (1, 0.5, 0.0)
    assert n.mean_time == pytest.approx(60.0)  # the failure counts with its time
    assert n.mean_true_residual is None and n.mean_true_residual_ci is None
    with pytest.raises(ValueError, match="no trials"):
        summarise(trials, "C2", "vs")


def test_table_has_a_row_per_arm_the_papers_rows_and_speedups(trials: list[Trial]) -> None:
    table = table_markdown(trials, "timing model text", DEFAULT_ARMS)
    lines = table.splitlines()
    assert "| | LED | PH | Avg |" in lines
    # means with their bootstrap intervals: LED vs {2, 4}, PH vs {1}, Avg over the cards
    assert "| vs (sim) | 3.00 [2.00, 4.00] | 1.00 [1.00, 1.00] | 2.00 [1.50, 2.50] |" in lines
    assert any(line.startswith("| no vs (sim) | 60.00 [20.00, 100.00] | 1.00") for line in lines)
    assert "| vs (paper) | 1.8 | 1.7 | 1.8 |" in lines  # the paper's Avg over these two cards
    assert "| no vs (paper) | 47.5 | 11.8 | 29.6 |" in lines
    # speed-up per card and of the averages: 60/3 = 20, 1/1, 30.5/2 = 15.25
    speedup = next(line for line in lines if line.startswith("| speed-up of vs over no vs"))
    cells = [c.strip() for c in speedup.split("|")[2:-1]]
    assert [c.split("x")[0] for c in cells] == ["20.0", "1.0", "15.2"]
    assert "timing model text" in table
    assert "`vs: servo(CARD@deployed) > spiral`" in table and "Wilson" in table
    # the per-card rows: a share with its Wilson interval
    assert any(line.startswith("| LED | no vs | 2 | 50% [") for line in lines)
    assert set(summarise_all(trials)) == {"vs", "no vs"}


def test_speedups_pair_the_trials_of_each_index(trials: list[Trial]) -> None:
    t = table_i(trials, DEFAULT_ARMS)
    assert t["baseline_arm"] == "no vs" and list(t["speed_up"]) == ["vs"]
    # LED: pairs (20, 2) and (100, 4); resampled ratios 10, 20 or 25 (not 5 or 50: unpaired)
    led = t["speed_up"]["vs"]["LED"]
    assert led["value"] == pytest.approx(20.0)
    assert 10.0 <= led["ci"][0] <= led["ci"][1] <= 25.0
    broken = [x for x in trials if not (x.arm == "no vs" and x.index == 1)]
    with pytest.raises(ValueError, match="different trials"):
        table_i(broken, DEFAULT_ARMS)


def test_arms_without_a_spiral_only_arm_have_no_speedups(trials: list[Trial]) -> None:
    only_vs = [t for t in trials if t.arm == "vs"]
    t = table_i(only_vs, DEFAULT_ARMS)
    assert t["baseline_arm"] is None and t["speed_up"] == {}
    assert "| speed-up" not in table_markdown(only_vs, "", DEFAULT_ARMS)


def test_write_report_files(trials: list[Trial], tmp_path: Path) -> None:
    arms = (*DEFAULT_ARMS, Arm("unused", ("spiral",)))
    paths = write_report(trials, tmp_path / "out", {"none": "timing"}, {"trials": 2}, arms)

    def no_nan(value: str) -> None:
        raise AssertionError(f"{value} in results.json")

    results = json.loads(paths["results"].read_text(), parse_constant=no_nan)
    assert results["summaries"]["vs"]["LED"]["centre_share"] == 0.5
    assert results["summaries"]["vs"]["LED"]["mean_time_ci"] == [2.0, 4.0]
    assert results["table_i"]["mean_time_s"]["vs"]["Avg"]["value"] == pytest.approx(2.0)
    assert results["intervals"] == stats.describe()
    assert [a["spec"] for a in results["arms"]][:2] == [a.spec() for a in DEFAULT_ARMS]
    assert len(results["trials"]) == len(trials)
    assert Trial.from_dict(results["trials"][3]) == trials[3]  # the failure, None kept
    image = cv2.imread(str(paths["fig7"]))
    assert image is not None and image.shape[0] > 200 and image.shape[1] > 300
    assert not list((tmp_path / "out").glob(".*"))  # no temp files left behind
