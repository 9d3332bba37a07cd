"""The experiment's statistics and report against a hand-checked small case."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import pytest

from plant.workflows.experiment._records import Trial, summarise, summarise_all
from plant.workflows.experiment._report import table_markdown, write_report


def _trial(
    component: str, method: str, i: int, success: bool, attempts: int, time: float, **kw: float
) -> Trial:
    return Trial(
        component=component,
        method=method,
        index=i,
        success=success,
        attempts=attempts,
        insertion_time=time,
        breakdown={
            "capture": kw.get("capture", 0.0),
            "inference": 0.0,
            "motion": 0.1,
            "search": time - 0.1,
        },
        retrospective_initial_error=kw.get("retro", 0.5e-3),
        true_initial_error=kw.get("true", 0.5e-3),
        retrospective_residual=kw.get("rres"),
        true_residual=kw.get("tres"),
    )


@pytest.fixture
def trials() -> list[Trial]:
    return [
        _trial("LED", "vs", 0, True, 1, 2.0, capture=0.5, rres=0.02e-3, tres=0.03e-3),
        _trial("LED", "vs", 1, True, 3, 4.0, capture=0.5, rres=0.06e-3, tres=0.05e-3),
        _trial("LED", "no vs", 0, True, 40, 20.0),
        _trial("LED", "no vs", 1, False, 300, 100.0),
        _trial("PH", "vs", 0, True, 1, 1.0, rres=0.0, tres=0.01e-3),
        _trial("PH", "no vs", 0, True, 1, 1.0),
    ]


def test_summary_matches_hand_computation(trials: list[Trial]) -> None:
    s = summarise(trials, "LED", "vs")
    assert s.trials == 2
    assert s.success_rate == 1.0
    assert s.centre_share == 0.5  # one of two at the first attempt
    assert s.mean_time == pytest.approx(3.0)
    assert s.mean_attempts == pytest.approx(2.0)
    assert s.breakdown["capture"] == pytest.approx(0.5)
    assert s.mean_true_residual == pytest.approx(0.04e-3)
    assert s.mean_retrospective_residual == pytest.approx(0.04e-3)
    n = summarise(trials, "LED", "no vs")
    assert n.success_rate == 0.5
    assert n.centre_share == 0.0
    assert n.mean_time == pytest.approx(60.0)
    assert n.mean_true_residual is None
    with pytest.raises(ValueError, match="no trials"):
        summarise(trials, "C2", "vs")


def test_table_has_paper_rows_and_speedup(trials: list[Trial]) -> None:
    table = table_markdown(trials, "timing model text")
    lines = table.splitlines()
    assert "| | LED | PH | Avg |" in lines
    assert "| vs (sim) | 3.00 | 1.00 | 2.00 |" in lines
    assert "| no vs (sim) | 60.00 | 1.00 | 30.50 |" in lines
    assert "| vs (paper) | 1.8 | 1.7 | 1.9 |" in lines
    # speed-up per component and of the averages: 60/3 = 20, 1/1, 30.5/2 = 15.25
    assert "| speed-up (sim) | 20.0x | 1.0x | 15.2x |" in lines
    assert "timing model text" in table
    assert set(summarise_all(trials)) == {"vs", "no vs"}


def test_write_report_files(trials: list[Trial], tmp_path: Path) -> None:
    paths = write_report(trials, tmp_path / "out", "timing", {"trials": 2})
    results = json.loads(paths["results"].read_text())
    assert results["summaries"]["vs"]["LED"]["centre_share"] == 0.5
    assert len(results["trials"]) == len(trials)
    assert Trial.from_dict(results["trials"][0]) == trials[0]
    image = cv2.imread(str(paths["fig7"]))
    assert image is not None and image.shape[0] > 200 and image.shape[1] > 300
    assert not list((tmp_path / "out").glob(".*"))  # no temp files left behind
