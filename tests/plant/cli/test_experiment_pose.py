"""``vsplant experiment --coarse pose`` (issue 12 §6): PBVS alone for a pose model in two
worlds from the training draw and the paper's large displacement, the report files, and the
refusals (one line, exit 2, nothing written).  The model is a real one of 2 epochs on 200
rendered views at 64 px: the test checks the experiment's bookkeeping, not its figures."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from plant.cli import main as vsplant
from tests.plant.pose_models import small_pose_registry


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A 64 px LED card and a registry holding a 2-epoch 4-DOF ``LED-pose/1``."""
    return small_pose_registry(tmp_path_factory.mktemp("pose-exp"))


def test_pbvs_alone_table_in_two_worlds(
    setup: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    card, zoo = setup
    out = tmp_path / "pose"
    argv = ["experiment", "--coarse", "pose", "--cards", str(card), "--pose-registry", str(zoo),
            "--pose-models", "LED-pose/1", "--conditions", "none,occluders", "--trials", "2",
            "--large-trials", "1", "--inference-ms", "1", "--out", str(out), "--json",
            "--quiet"]  # fmt: skip
    assert vsplant(argv) == 0
    printed = json.loads(capsys.readouterr().out)
    assert sorted(p.name for p in out.iterdir()) == ["pbvs.png", "results.json", "table.md"]
    report = json.loads((out / "results.json").read_text())
    assert report["models"]["LED-pose/1"]["dof"] == 4
    rows = [(r["world"], r["starts"], len(r["runs"])) for r in report["rows"]]
    assert rows == [("none", "draw", 2), ("none", "large", 1), ("occluders", "draw", 2),
                    ("occluders", "large", 1)]  # fmt: skip
    for row in report["rows"]:
        s = row["summary"]
        assert s["starts"] == len(row["runs"]) and s["converged"]["of"] == s["starts"]
        # every run ends converged, aborted or timed out, and the shares count them
        assert s["converged"]["count"] + sum(s["stopped_otherwise"].values()) == s["starts"]
    # the large displacement starts 60 mm away (the paper's 24 cm at 80 cm, at 200 mm)
    large = next(r for r in report["rows"] if r["starts"] == "large")
    assert large["summary"]["final"]["final_lateral_mm"]["max"] > 0
    assert printed[card.stem]["rows"][0]["summary"] == report["rows"][0]["summary"]
    table = (out / "table.md").read_text()
    assert table.count("| LED-pose/1 (LED-pose/1) | 4 |") == 4


def test_refined_pbvs_records_its_settings_and_each_runs_refinements(
    setup: tuple[Path, Path], tmp_path: Path
) -> None:
    card, zoo = setup
    out = tmp_path / "refined"
    argv = ["experiment", "--coarse", "pose", "--cards", str(card), "--pose-registry", str(zoo),
            "--pose-models", "LED-pose/1", "--conditions", "none", "--trials", "2",
            "--large-trials", "0", "--inference-ms", "1", "--refine", "--out", str(out),
            "--quiet"]  # fmt: skip
    assert vsplant(argv) == 0
    report = json.loads((out / "results.json").read_text())
    assert report["settings"]["refine"] is True
    assert report["settings"]["refine_settings"]["levels"] == [4, 2, 1]
    runs = report["rows"][0]["runs"]
    assert all(0 <= r["refined"] <= r["iterations"] for r in runs)


def test_bad_input_is_one_line_and_writes_nothing(
    setup: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    card, zoo = setup
    out = tmp_path / "none"
    base = ["experiment", "--coarse", "pose", "--out", str(out), "--quiet"]
    model = ["--pose-registry", str(zoo), "--pose-models", "LED-pose/1"]
    cases = [
        (["--cards", str(card), "--pose-registry", str(zoo)], "needs --pose-models"),
        (["--cards", "PH", *model], "none has an [eye_in_hand] section"),
        (["--cards", str(card), *model[:3], "LED-pose/9"], "LED-pose has no version 9"),
        (["--cards", str(card), *model, "--conditions", "rain"], "rain"),
        (["--cards", str(card), *model, "--chain", "x"], "--chain: expected mm values"),
        (["--cards", str(card), *model, "--chain", "5", "--refine"], "--refine: PBVS alone"),
        (
            ["--cards", str(card), *model, "--chain", "5", "--registry", str(tmp_path / "no")],
            "LED@deployed",
        ),
    ]
    for extra, message in cases:
        assert vsplant(base + extra) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err
        assert not out.exists()
