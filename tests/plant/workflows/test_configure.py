"""The autonomous configuration loop (Fig. 2): servoing switches on only after the deploy gate,
the trainer's report is read once and checked, and a drift switches servoing off within two
insertions beyond half the clearance."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import shutil
import subprocess
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest

from plant.cell.controllers import hex_spacing
from plant.errors import ExperimentError, TrainerOutputError
from plant.workflows.configure import (
    ConfigureSettings,
    DriftMonitor,
    TrainingOutcome,
    configure,
    default_max_insertions,
    default_min_insertions,
)
from vsdata.cards import load_card, resolve_card_path

LOOP = [
    "--min-insertions",
    "3",
    "--samples",
    "40",
    "--retrain-every",
    "50",
    "--train-arg=--epochs=2",
    "--json",
]


def _card(tmp_path: Path, name: str, hole_mm: float, gate: float) -> Path:
    text = resolve_card_path("LED").read_text()
    text = re.sub(r'^diameter = "0.8 mm".*$', f'diameter = "{hole_mm} mm"', text, flags=re.M)
    text = re.sub(r"^pad_diameter = .*$", f'pad_diameter = "{hole_mm + 0.8} mm"', text, flags=re.M)
    text = re.sub(r"^gate_fraction = .*$", f"gate_fraction = {gate}", text, flags=re.M)
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def _configure(tmp_path: Path, card: Path, *extra: str) -> tuple[int, dict[str, Any], str]:
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    where = ["--registry", str(tmp_path / "reg"), "--data", str(tmp_path / "data")]
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "plant.cli",
            "configure",
            "--card",
            str(card),
            *where,
            *LOOP,
            *extra,
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=900,
    )
    assert "Traceback" not in proc.stderr, proc.stderr
    return proc.returncode, json.loads(proc.stdout), proc.stderr


@pytest.mark.slow
def test_servo_stays_off_when_the_model_fails_the_gate(tmp_path: Path) -> None:
    card = _card(tmp_path, "strict", 0.8, 1e-6)
    code, report, stderr = _configure(tmp_path, card, "--max-insertions", "5")
    assert code == 1, stderr
    kinds = [e["kind"] for e in report["events"]]
    assert kinds[0] == "train" and "gate-failed" in kinds and "servo-on" not in kinds, kinds
    assert not any(r["servo"] for r in report["insertions"])
    assert report["deployed"] is None
    index = json.loads((tmp_path / "reg" / "index.json").read_text())
    entry = index["components"]["LED"]
    assert "deployed" not in entry.get("aliases", {})
    assert entry["versions"]["1"]["passes_gate"] is False
    assert "failed the gate" in stderr
    # the trainer's summary was read: its val and test figures are in the message, not "?"
    assert re.search(r"failed the gate \(val \d+\.\d{4} mm, test \d+\.\d{4} mm;", stderr), stderr


@pytest.mark.slow
def test_the_run_ends_with_a_training_on_all_it_collected(tmp_path: Path) -> None:
    # The first training starts at 3 insertions; whether it ends within the run or after,
    # the 2 collected later are trained on before the loop gives up (before, a run that
    # outran its first training ended with the data after it never trained on).
    card = _card(tmp_path, "strict", 0.8, 1e-6)
    code, report, stderr = _configure(
        tmp_path, card, "--max-insertions", "5", "--retrain-every", "2"
    )
    assert code == 1, stderr
    trainings = [e["message"] for e in report["events"] if e["kind"] == "train"]
    assert len(trainings) == 2, trainings
    assert "on 3 insertions" in trainings[0] and "on 5 insertions" in trainings[1], trainings
    assert [e["kind"] for e in report["events"]].count("gate-failed") == 2


@pytest.mark.slow
def test_servo_switches_on_after_the_gate(tmp_path: Path) -> None:
    # A wide hole and the loosest gate: a briefly trained model passes, so the
    # loop must deploy it and servo every insertion after the switch.
    card = _card(tmp_path, "lenient", 1.6, 1.0)
    code, report, stderr = _configure(
        tmp_path, card, "--max-insertions", "40", "--servo-insertions", "2", "--max-collected", "3"
    )
    assert code == 0, stderr
    kinds = [e["kind"] for e in report["events"]]
    assert kinds.index("train") < kinds.index("servo-on"), kinds
    switched = report["servo_switched_on_at"]
    rows = report["insertions"]
    first = rows[0]["index"]
    assert all(not r["servo"] for r in rows if r["index"] < switched)
    assert [r["servo"] for r in rows if r["index"] >= switched] == [True, True]
    assert switched - first >= 3  # never before the minimum collection and a training
    assert report["deployed"] == "LED/1"
    assert all(r["success"] for r in rows)
    served = [r for r in rows if r["servo"]]
    assert all(r["true_residual_mm"] is not None for r in served)
    assert "passed the gate" in stderr and "servoing switched on" in stderr
    assert re.search(
        r"passed the gate \(val in-plane RMSE \d+\.\d{4} mm, test \d+\.\d{4} mm;", stderr
    ), stderr


# --- the drift statistic --------------------------------------------------------------------

LED = load_card("LED")
HALF = LED.clearance / 2 * 1e3  # mm: the insertable region's radius
RING = hex_spacing(LED.collection.search_tolerance) * 1e3  # mm: a miss by one spiral ring


def _monitor() -> DriftMonitor:
    defaults = ConfigureSettings()
    return DriftMonitor.for_card(LED, defaults.drift_allowance, defaults.drift_level)


def _alarms(residuals: Sequence[float | None]) -> list[int]:
    monitor = _monitor()
    out = []
    for i, r in enumerate(residuals):
        if monitor.update(i, r):
            out.append(i)
            monitor.reset()
    return out


def test_two_residuals_beyond_half_the_clearance_are_drift() -> None:
    just = HALF * 1.01
    assert _alarms([0.0, just]) == []
    assert _alarms([0.0, just, just]) == [2]
    assert _alarms([just, 0.0, just]) == []  # not two in a row: a lone miss drains


def test_one_residual_beyond_three_quarters_of_the_clearance_or_a_failure_is_drift() -> None:
    assert _alarms([0.0, 1.5 * HALF * 1.01]) == [1]
    assert _alarms([1.5 * HALF * 0.99]) == []
    assert _alarms([0.0, None]) == [1]


def test_a_drift_free_servo_raises_no_alarm() -> None:
    # A drift-free model inserts at the first node (r ~ 0), now and then a ring or two out.
    ordinary = [0.0, 0.0, RING, 0.0, RING, RING, 0.0, 0.0, 2 * RING, 0.0] * 20
    assert _alarms(ordinary) == []
    assert _alarms([RING] * 12) == []  # even a dozen one-ring misses in a row
    assert _alarms([RING] * 40) != []  # but a servo that always misses is biased: drift


def test_the_onset_estimate_is_where_the_excursion_began() -> None:
    monitor = _monitor()
    for i, r in enumerate([0.0, RING, 0.0, 0.0, HALF * 1.2]):
        assert not monitor.update(i, r)
    assert monitor.onset == 4
    assert monitor.update(5, HALF * 1.2)
    assert monitor.statistic > monitor.level_mm
    assert monitor.onset == 4


def test_a_bad_monitor_is_refused() -> None:
    with pytest.raises(ExperimentError, match="allowance"):
        DriftMonitor.for_card(LED, 0.0, 0.5)


# --- the trainer's report, read once -------------------------------------------------------


def _summary(code: int = 0, **metrics: Any) -> str:
    m = {"val_rmse_mm": 0.041, "test_rmse_mm": 0.052, "gate_threshold_mm": 0.075}
    m["passes_gate"] = code == 0
    m.update(metrics)
    return json.dumps({"published": {"ref": "LED/2", "aliases": []}, "metrics": m})


def test_the_trainers_summary_becomes_a_typed_outcome() -> None:
    ok = TrainingOutcome.parse(0, _summary(0), "epoch 3\nsaved\n")
    assert (ok.kind, ok.ref, ok.val_rmse_mm, ok.test_rmse_mm) == ("deployed", "LED/2", 0.041, 0.052)
    assert ok.stderr_tail == "saved"
    failed = TrainingOutcome.parse(1, _summary(1, test_rmse_mm=None), "")
    assert (failed.kind, failed.test_rmse_mm, failed.passes_gate) == ("gate-failed", None, False)
    with pytest.raises(dataclasses.FrozenInstanceError):
        ok.ref = "LED/3"  # type: ignore[misc]


def test_a_failed_training_is_an_error_outcome_not_a_parse_error() -> None:
    crashed = TrainingOutcome.parse(1, "", "Traceback ...\nRuntimeError: out of memory\n")
    assert crashed.kind == "error" and crashed.ref is None
    assert crashed.stderr_tail == "RuntimeError: out of memory"
    assert TrainingOutcome.parse(2, "", "vszoo train: error: no such dataset\n").kind == "error"


@pytest.mark.parametrize(
    ("code", "stdout", "message"),
    [
        (0, "usage: vszoo train [-h] --data DIR\n", "no JSON summary"),
        (0, "", "no JSON summary"),
        (0, "[1, 2]", "summary is a list"),
        (0, json.dumps({"metrics": {}}), "lacks 'published'"),
        (0, json.dumps({"published": {"ref": ""}, "metrics": {}}), "published.ref"),
        (1, _summary(1, val_rmse_mm="0.04"), "metrics.val_rmse_mm"),
        (0, _summary(0, val_rmse_mm=None), "metrics.val_rmse_mm"),
        (0, _summary(0, test_rmse_mm=math.nan), "metrics.test_rmse_mm"),
        (0, _summary(0, passes_gate="yes"), "passes_gate"),
        (0, _summary(1), "disagree"),
    ],
)
def test_a_malformed_summary_is_a_specific_error(code: int, stdout: str, message: str) -> None:
    with pytest.raises(TrainerOutputError, match=re.escape(message)) as info:
        TrainingOutcome.parse(code, stdout, "")
    assert "\n" not in str(info.value)  # one line at the CLI


# --- the loop under drift, with a real (barely trained) deployed model ---------------------


@pytest.fixture(scope="module")
def deployed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 4-insertion LED dataset and a registry where a model of it (one epoch) is deployed,
    forced past the gate: it servoes through the real registry and network, not well."""
    from models import Registry, train
    from plant.workflows.collect import collect

    root = tmp_path_factory.mktemp("deployed")
    collect(LED, root / "data", insertions=4, samples=6, seed=11, progress=False)
    result = train(root / "data", max_epochs=1, leaky_contrast=False, progress=False)
    registry = Registry(root / "registry")
    registry.publish(result, alias="candidate")
    registry.promote("LED@candidate", "deployed", force=True, reason="drift tests")
    return root


def _copy(root: Path, tmp_path: Path) -> tuple[Path, Path]:
    shutil.copytree(root / "data", tmp_path / "data")
    shutil.copytree(root / "registry", tmp_path / "reg")
    return tmp_path / "data", tmp_path / "reg"


@pytest.mark.slow
def test_drift_at_counts_the_runs_insertions_not_the_datasets(tmp_path: Path) -> None:
    data, registry = tmp_path / "data", tmp_path / "reg"  # no model: spiral-only, collecting
    quiet = ConfigureSettings(max_insertions=2, min_insertions=50, samples=4)
    first = configure(LED, registry, data, quiet, log=lambda _m: None)
    assert [r["index"] for r in first.insertions] == [0, 1]
    settings = ConfigureSettings(max_insertions=3, min_insertions=50, samples=4, drift_at=1)
    second = configure(LED, registry, data, settings, log=lambda _m: None)
    rows = second.insertions
    assert [r["index"] for r in rows] == [2, 3, 4]  # the dataset's indices go on
    assert [r["run_insertion"] for r in rows] == [0, 1, 2]
    assert [r["drifted"] for r in rows] == [False, True, True]
    assert not any(r["servo"] for r in rows) and second.drift_events == []


@pytest.mark.slow
def test_a_drift_switches_the_servo_off_and_is_timed(deployed: Path, tmp_path: Path) -> None:
    data, registry = _copy(deployed, tmp_path)
    settings = ConfigureSettings(
        max_insertions=4, servo_insertions=4, min_insertions=3, samples=4, drift_at=0
    )
    messages: list[str] = []
    report = configure(LED, registry, data, settings, log=messages.append)
    rows = report.insertions
    served = [r for r in rows if r["servo"]]
    assert rows[: len(served)] == served  # servoing from the start, off after the detection
    assert len(report.drift_events) == 1, messages
    event = report.drift_events[0]
    assert (event.onset, event.onset_source) == (rows[0]["index"], "injected")
    assert event.detected_at == served[-1]["index"]
    assert event.servoed == len(served) <= 4
    assert event.time_s == pytest.approx(sum(r["time"]["total"] for r in served))
    # The CUSUM needs no more than two residuals beyond half the clearance (a failure is one).
    beyond = [
        r["retrospective_residual_mm"] is None or r["retrospective_residual_mm"] > HALF
        for r in served
    ]
    assert sum(beyond[:-1]) <= 1 and beyond[-1], [r["retrospective_residual_mm"] for r in served]
    # No normal servoed insertion in the run: the time lost against one is unknown; the
    # spiral-only insertions after the detection give the other figure.
    plain = [r for r in rows if not r["servo"]]
    assert event.reference_s is None and event.time_lost_s is None
    if plain:
        assert event.spiral_reference_s is not None and event.over_spiral_s is not None
    # The data the deployed model was trained on does not start a retraining at once.
    assert "train" not in [e.kind for e in report.events]
    assert report.deployed is None
    assert report.as_dict()["drift_events"][0]["servoed"] == event.servoed


@pytest.mark.slow
def test_the_cli_summary_reports_each_drift_and_its_cost(deployed: Path, tmp_path: Path) -> None:
    data, registry = _copy(deployed, tmp_path)
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    cmd = [sys.executable, "-m", "plant.cli", "configure", "--card", "LED"]
    cmd += ["--registry", str(registry), "--data", str(data), "--samples", "4"]
    # As the in-process test: up to 4 servoed insertions for the barely trained model's
    # residuals to cross (3 left it undetected in 1 run of 5).
    cmd += ["--max-insertions", "4", "--min-insertions", "3", "--drift-at", "0"]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 1, proc.stderr  # servoing is off at the end
    line = next(x for x in proc.stdout.splitlines() if x.startswith("drift detected"))
    assert re.search(r"onset 0 \(injected\): [1-4] servoed insertion\(s\) to detect", line), line
    assert "s of cell time" in line
    assert (
        "--drift-at N"
        in subprocess.run([*cmd[:4], "--help"], capture_output=True, text=True, env=env).stdout
    )


@pytest.mark.slow
def test_a_malformed_trainer_output_is_one_line_and_exit_2(deployed: Path, tmp_path: Path) -> None:
    # A real trainer that prints no summary: `vszoo train ... --help` prints usage, exits 0.
    shutil.copytree(deployed / "data", tmp_path / "data")
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    cmd = [sys.executable, "-m", "plant.cli", "configure", "--card", "LED"]
    cmd += ["--registry", str(tmp_path / "reg"), "--data", str(tmp_path / "data")]
    cmd += ["--min-insertions", "3", "--max-collected", "4", "--max-insertions", "3"]
    cmd += ["--train-arg=--help"]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("vsplant configure: error: vszoo train (exit 0) printed no JSON"), last


def test_the_default_cap_leaves_room_for_the_cards_own_collection() -> None:
    # DSUB collects 50 insertions: the old fixed cap of 40 never let the loop reach them
    dsub, led = load_card("DSUB"), load_card("LED")
    assert dsub.collection.insertions == 50 and led.collection.insertions == 20
    assert default_max_insertions(dsub, ConfigureSettings()) == 60  # + 10 servoed
    assert default_max_insertions(dsub, ConfigureSettings(servo_insertions=1)) == 51
    assert default_max_insertions(led, ConfigureSettings()) == 40  # never below 40


def test_the_first_training_waits_for_half_the_cards_collection_or_its_own_count() -> None:
    # the paper's ten of a card of 20; DSUB, which generalises from about 30 of its 50, says
    # 30, LED, PH and C2 (whose first models from 10 failed the gate at one seed) all 20
    assert load_card("C1").collection.first_training is None
    assert default_min_insertions(load_card("C1")) == 10
    assert {default_min_insertions(load_card(c)) for c in ("LED", "PH", "C2")} == {20}
    dsub = load_card("DSUB")
    assert default_min_insertions(dsub) == dsub.collection.first_training == 30


class _StartRecorder:
    """A trainer that records when the loop starts it and never finishes."""

    def __init__(self, *_: Any) -> None:
        self.process: object | None = None
        self.trained_on = 0
        self.started: list[int] = []

    def start(self, insertions: int) -> None:
        self.started.append(insertions)
        self.trained_on, self.process = insertions, object()

    def reap(self, wait: bool = False) -> None:
        return None

    def stop(self) -> None:
        self.process = None


@pytest.mark.slow
def test_without_min_insertions_the_loop_trains_at_half_the_cards_collection(
    tmp_path: Path,
) -> None:
    text = resolve_card_path("LED").read_text().replace("insertions = 20", "insertions = 6")
    text = text.replace("first_training = 20\n", "")  # the rule's default, not LED's own
    (tmp_path / "LED6.toml").write_text(text)
    card = load_card(tmp_path / "LED6.toml")
    trainers: list[_StartRecorder] = []

    def make(*args: Any) -> _StartRecorder:
        trainers.append(_StartRecorder(*args))
        return trainers[-1]

    settings = ConfigureSettings(max_insertions=4, samples=4)
    configure(card, tmp_path / "reg", tmp_path / "data", settings, lambda _m: None, make)
    assert trainers[0].started == [3]  # half of 6, not the paper's 10


@pytest.mark.slow
def test_eye_in_hand_configures_in_the_coarse_stages_cell(tmp_path: Path) -> None:
    """``--eye-in-hand``: the loop collects in EyePlant (the dataset says so); with
    ``--cards`` or a card without ``[eye_in_hand]`` it is one line, exit 2, nothing written."""
    from vsdata import Dataset

    card = _card(tmp_path, "strict", 0.8, 1e-6)
    code, report, stderr = _configure(
        tmp_path, card, "--max-insertions", "3", "--eye-in-hand", "--conditions", "none"
    )
    assert code == 1, stderr  # the strict gate: collected and trained, never deployed
    assert report["deployed"] is None and not any(r["servo"] for r in report["insertions"])
    dataset = Dataset.open(tmp_path / "data")
    assert dataset.info.extra["eye_in_hand"] is True and len(dataset.insertion_ids) == 3
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    for args, message in (
        (["--cards", "LED,C1"], "--eye-in-hand configures one card in one process"),
        (["--card", "PH"], "card 'PH' has no [eye_in_hand] section"),
    ):
        out = tmp_path / "refused"
        where = ["--registry", str(out / "reg"), "--data", str(out / "data")]
        cmd = [sys.executable, "-m", "plant.cli", "configure", *args, *where, "--eye-in-hand"]
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
        lines = [line for line in proc.stderr.splitlines() if line.strip()]
        assert proc.returncode == 2 and len(lines) == 1 and message in lines[0], proc.stderr
        assert not out.exists()


def _own_niceness() -> int:
    return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())


@pytest.mark.skipif(sys.platform != "linux", reason="a thread's own nice value is Linux's")
def test_the_cell_yields_the_cores_and_the_trainer_keeps_the_callers_priority(
    tmp_path: Path,
) -> None:
    caller = _own_niceness()
    at_start: list[int] = []

    class Recorder(_StartRecorder):
        def start(self, insertions: int) -> None:
            at_start.append(_own_niceness())  # what a trainer forked here inherits
            super().start(insertions)

    settings = ConfigureSettings(max_insertions=3, min_insertions=3, samples=4)
    card = load_card("LED")
    report = configure(
        card, tmp_path / "reg", tmp_path / "data", settings, lambda _m: None, Recorder
    )
    assert report.cell_niceness == max(caller, 19) == report.as_dict()["cell_niceness"]
    assert at_start == [caller] and _own_niceness() == caller
    assert len(report.insertions) == 3
