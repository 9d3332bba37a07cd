"""Issue 12 §6a's runner: the 4-DOF draws, the summary's shares and intervals, the command line.

The servo runs here with the simulator's truth as its estimator (the check of the loop);
the pose net's run is the experiment's, recorded in the report."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from plant.errors import ExperimentError
from plant.sim.conditions import parse_world
from plant.workflows.pbvs_alone import (
    FIGURES_4DOF,
    draw_starts,
    four_dof_poses,
    four_dof_sigma,
    main,
    run_starts,
    summarise,
)
from vsdata.cards import load_card


def test_four_dof_draw_has_no_tilt_and_the_paper_spread() -> None:
    poses = four_dof_poses(1100, 0.2, seed=3)
    assert poses.shape == (1100, 6)
    assert not poses[:, 3:5].any()
    coarse = poses[:1000]
    assert np.std(coarse[:, 0]) == pytest.approx(0.01, rel=0.1)
    assert np.std(coarse[:, 5]) == pytest.approx(math.radians(20.0), rel=0.1)
    assert np.std(poses[1000:, 0]) == pytest.approx(0.001, rel=0.25)
    assert np.array_equal(poses, four_dof_poses(1100, 0.2, seed=3))
    assert four_dof_sigma(0.1)[0] == pytest.approx(0.005)


def test_starts_are_their_own_stream_and_bad_ones_refused() -> None:
    sigma = four_dof_sigma(0.2)
    starts = draw_starts(sigma, 20, seed=0)
    assert starts.shape == (20, 6) and not starts[:, 3:5].any()
    assert not np.array_equal(starts[:, :3], four_dof_poses(20, 0.2)[:, :3])
    with pytest.raises(ExperimentError, match="need at least 1"):
        draw_starts(sigma, 0)
    with pytest.raises(ExperimentError, match="6 numbers >= 0"):
        draw_starts((1.0, -1.0, 0, 0, 0, 0), 3)


def test_truth_in_the_loop_converges_from_the_training_draw() -> None:
    card = load_card("LED")
    sigma = four_dof_sigma(card.eye_in_hand.height)  # type: ignore[union-attr]
    starts = draw_starts(np.asarray(sigma) * 0.5, 3, seed=1)
    outcomes = run_starts(card, starts, sigma)
    summary = summarise(outcomes)
    assert summary["converged"]["count"] == 3
    assert summary["within_4dof_figures"]["count"] == 3
    low, high = summary["converged"]["wilson95"]
    assert 0.4 < low < 1.0 and high == 1.0  # Wilson at 3/3: [0.438, 1]
    assert summary["final"]["final_lateral_mm"]["max"] < FIGURES_4DOF["lateral_mm"]
    assert summary["estimate_vs_truth_at_start"]["lateral_rmse_mm"] < 1e-9  # the truth itself


def test_command_line_writes_a_report_and_refuses_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "r.json"
    assert main(["run", "--truth", "--starts", "2", "--scale", "0.3", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["estimator"] == "simulator truth" and len(report["runs"]) == 2
    capsys.readouterr()
    assert main(["run", "--starts", "2"]) == 2
    assert capsys.readouterr().err.strip() == "pbvs_alone: give --registry and --ref, or --truth"
    assert main(["run", "--truth", "--card", "PH"]) == 2
    assert "no [eye_in_hand] section" in capsys.readouterr().err
    npy = tmp_path / "p.npy"
    assert main(["poses", "--views", "22", "--out", str(npy)]) == 0
    assert np.load(npy).shape == (22, 6)


def test_each_start_draws_its_own_captures_in_a_world_with_occluders() -> None:
    card = load_card("LED")
    sigma = four_dof_sigma(card.eye_in_hand.height)  # type: ignore[union-attr]
    starts = np.repeat(draw_starts(np.asarray(sigma) * 0.3, 1), 3, axis=0)  # one start, 3 times
    runs = run_starts(card, starts, sigma, world=parse_world("occluders"))
    covered = [tuple(t.covered for t in o.ticks) for o in runs]
    assert len(set(covered)) == 3  # the same start, three different sequences of occluders
    assert any(c > 0 for seq in covered for c in seq)
    assert all(o.converged for o in runs)  # the simulator's truth does not see them


def test_poses_with_their_draws_build_a_dataset_whose_gate_reads_the_fine_draw(
    tmp_path: Path,
) -> None:
    from vsdata._pose_store import PoseDataset
    from vsdata.cli import main as vsdata

    npz = tmp_path / "p.npz"
    assert main(["poses", "--views", "33", "--wide", "4", "--out", str(npz)]) == 0
    with np.load(npz) as z:
        assert list(z["names"]) == ["coarse", "fine", "wide"]
        assert np.bincount(z["draw"]).tolist() == [30, 3, 4] and z["poses"].shape == (37, 6)
    out = tmp_path / "D"
    argv = ["build", "--source", "single-image", "--card", "LED", "--poses", str(npz)]
    assert vsdata([*argv, "--out", str(out), "--quiet"]) == 0
    info = PoseDataset.open(out).info
    assert [(d["name"], d["count"]) for d in info.draws] == [
        ("coarse", 30),
        ("fine", 3),
        ("wide", 4),
    ]
    assert info.draws[1]["sigma"][0] < info.draws[0]["sigma"][0] < info.draws[2]["sigma"][0]
