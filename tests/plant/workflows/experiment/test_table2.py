"""Table II over several worlds: the cells, the covered-fraction bins, the files written."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import pytest

from plant.workflows.experiment import Arm, Trial, stats, table_ii
from plant.workflows.experiment._report import report_markdown, write_report
from plant.workflows.experiment._table2 import POOLED, covered_bins, covered_groups, plot_covered

ARMS = (
    Arm("plain", ("servo", "spiral"), {"servo": "CARD@plain"}),
    Arm("perturbed", ("servo", "spiral"), {"servo": "CARD@perturbed"}),
)


def _trial(
    card: str, arm: str, world: str, i: int, attempts: int, residual: float, covered: float
) -> Trial:
    return Trial(
        component=card,
        arm=arm,
        index=i,
        offset=[0.1e-3 * i, 0.0, 0.0],
        variation_seed=100 + i,
        success=attempts > 0,
        timed_out=attempts == 0,
        attempts=max(attempts, 1),
        insertion_time=1.0 if attempts == 1 else 10.0,
        breakdown={"capture": 0.2, "inference": 0.0, "motion": 0.3, "search": 0.5},
        retrospective_initial_error=0.5e-3,
        true_initial_error=0.5e-3,
        retrospective_residual=residual,
        true_residual=residual,
        world=world,
        covered=[[covered, covered]] * 3,
    )


@pytest.fixture
def trials() -> list[Trial]:
    out = []
    for card in ("LED", "C1"):
        for i in range(4):
            out.append(_trial(card, "plain", "none", i, 1, 0.02e-3, 0.0))
            out.append(_trial(card, "perturbed", "none", i, 1, 0.03e-3, 0.0))
            # in `all` the plain model misses on half the draws
            out.append(_trial(card, "plain", "all", i, 1 if i % 2 else 5, 0.2e-3, 0.12))
            out.append(_trial(card, "perturbed", "all", i, 1, 0.04e-3, 0.03 * i))
    return out


def test_table_ii_cells_match_hand_counts(trials: list[Trial]) -> None:
    t = table_ii(trials)
    assert t["worlds"] == ["none", "all"] and t["arms"] == ["plain", "perturbed"]
    led = t["cells"]["LED"]["all"]["plain"]
    assert (led["trials"], led["inserted"], led["centre"]) == (4, 4, 2)
    assert led["centre_ci"] == stats.wilson(2, 4).as_list()
    assert led["mean_time"] == pytest.approx(5.5)
    assert led["true_residual"] == pytest.approx(0.2e-3)
    assert led["mean_covered"] == pytest.approx(0.12)
    pooled = t["cells"][POOLED]["all"]["perturbed"]
    assert (pooled["trials"], pooled["centre"]) == (8, 8)
    assert pooled["mean_covered"] == pytest.approx(0.045)


def test_covered_bins_split_trials_by_their_mean_covered_fraction(trials: list[Trial]) -> None:
    bins = {tuple(b["bin"]): b for b in covered_bins(trials, "perturbed")}
    # covered 0 (4 none + 2 all), 0.03, 0.06, 0.09: bins [0, 1e-6), [0.02, 0.05), [0.05, 0.1)
    assert bins[(0.0, 1e-6)]["trials"] == 10
    assert bins[(0.02, 0.05)]["trials"] == 2
    assert bins[(0.05, 0.1)]["trials"] == 4
    assert bins[(0.05, 0.1)]["mean_covered"] == pytest.approx(0.075)
    plain = {tuple(b["bin"]): b for b in covered_bins(trials, "plain")}
    assert plain[(0.1, 0.15)]["centre_share"] == 0.5


def test_a_run_over_worlds_writes_table_ii_and_each_worlds_table_i(
    trials: list[Trial], tmp_path: Path
) -> None:
    trials = [*trials, _trial("LED", "plain", "occluders:0.5", 0, 1, 0.02e-3, 0.05)]
    trials += [_trial("LED", "perturbed", "occluders:0.5", 0, 1, 0.02e-3, 0.05)]
    trials += [
        _trial("C1", arm, "occluders:0.5", 0, 1, 0.02e-3, 0.05) for arm in ("plain", "perturbed")
    ]
    timing = {w: f"timing of {w}" for w in ("none", "all", "occluders:0.5")}
    out = tmp_path / "t2"
    paths = write_report(trials, out, timing, {"worlds": 3}, ARMS)
    assert set(paths) == {"results", "table2", "covered"}
    md = paths["table2"].read_text()
    assert md == report_markdown(trials, timing, ARMS)
    assert "| LED | all | plain | 4 | 100% [51%, 100%] | 50% [15%, 85%] |" in md
    assert "**occluders:0.5.** timing of occluders:0.5" in md
    results = json.loads(paths["results"].read_text())
    assert results["table_ii"]["cells"]["C1"]["occluders:0.5"]["plain"]["trials"] == 1
    assert results["worlds"]["all"]["timing_model"] == "timing of all"
    assert results["worlds"]["all"]["summaries"]["plain"]["LED"]["centre"] == 2
    for world in ("none", "all", "occluders-0.5"):
        assert (out / "worlds" / world / "table.md").read_text().startswith("# Table I")
        assert cv2.imread(str(out / "worlds" / world / "fig7.png")) is not None
    image = cv2.imread(str(paths["covered"]))
    assert image is not None and image.shape[0] > 300
    assert not list(out.rglob(".*"))


def test_the_figure_draws_shares_of_n_out_of_n(tmp_path: Path) -> None:
    # 13/13 at the centre: an interval whose bound once rounded past its share broke the plot
    trials = [_trial("LED", "plain", "all", i, 1, 0.03e-3, 0.12) for i in range(13)]
    trials += [_trial("LED", "plain", "none", i, 1, 0.02e-3, 0.0) for i in range(13)]
    plot_covered(trials, tmp_path / "covered.png")
    assert cv2.imread(str(tmp_path / "covered.png")) is not None


def test_the_figure_keeps_worlds_at_their_maximum_apart(trials: list[Trial]) -> None:
    groups = covered_groups(trials)
    assert list(groups) == [
        "plain",
        "plain, every condition at its maximum",
        "perturbed",
        "perturbed, every condition at its maximum",
    ]
    assert {t.world for t in groups["plain"]} == {"none"}
    assert {t.world for t in groups["perturbed, every condition at its maximum"]} == {"all"}
