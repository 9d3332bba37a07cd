"""The experiment's runner on the real plant, registry and (barely trained) networks.

Paired draws, the servo's inputs (the cell's beliefs, never the simulator's truth), failed
insertions, the timing model written from what the run builds, and ``vsplant experiment``
on two cards with three arms.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import ArrayLike

import plant.cell.controllers.spiral as spiral_module
from plant.cell.controllers.servo import VisualServo
from plant.cell.servo_model import ServoModel
from plant.cli import main as vsplant
from plant.sim.physics import Plant
from plant.sim.variation import Variation, sample_variation
from plant.workflows.experiment import (
    DEFAULT_ARMS,
    Arm,
    ExperimentSettings,
    load_models,
    run_component,
    summarise,
    table_markdown,
    timing_model,
    write_report,
)
from plant.workflows.experiment._arms import build_chain
from plant.workflows.experiment._run import TRIAL_SEED_BASE, draw_trial
from vsdata.cards import Card, load_card

pytestmark = pytest.mark.slow  # real MuJoCo physics and rendering, a trained network

ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
SMALL = ExperimentSettings(trials=3, initial_error_radius=0.3e-3, inference_time=1e-3)
VS, NO_VS = DEFAULT_ARMS


class WatchedPlant(Plant):
    """A plant that notes how many physics steps it had taken at every read of its truth."""

    def __init__(self, card: Card, variation: Variation) -> None:
        self.steps = 0
        self.truth_reads: list[int] = []
        super().__init__(card, variation)

    def step(self, n: int = 1) -> None:
        self.steps += n
        super().step(n)

    @property
    def true_hole(self) -> Any:
        self.truth_reads.append(self.steps)
        return super().true_hole

    @property
    def true_cameras(self) -> Any:
        self.truth_reads.append(self.steps)
        return super().true_cameras


class Spy:
    """The real regressor, with the crops of every call kept."""

    def __init__(self, model: ServoModel) -> None:
        self.model = model
        self.crops: list[np.ndarray] = []

    def __call__(self, crops: np.ndarray) -> ArrayLike:
        self.crops.append(np.array(crops))
        return self.model.regressor(crops)


def _models(model: ServoModel) -> dict[str, dict[str, Any]]:
    return {"vs": {"servo": model}, "no vs": {}}


def test_every_arm_inserts_on_the_same_draws_and_each_card_has_its_own(
    led_model: ServoModel,
) -> None:
    card = load_card("LED")
    trials = run_component(card, DEFAULT_ARMS, _models(led_model), SMALL)
    assert [(t.arm, t.index) for t in trials] == [
        (arm, i) for i in range(3) for arm in ("vs", "no vs")
    ]
    for i in range(3):
        vs, plain = (t for t in trials if t.index == i)
        assert vs.offset == plain.offset and vs.variation_seed == plain.variation_seed
        # the same plant: the simulator's truth is as far from the same start
        assert vs.true_initial_error == pytest.approx(plain.true_initial_error, abs=1e-15)
        assert vs.true_residual is not None and plain.true_residual is None
        assert len(vs.servo_corrections) == SMALL.n_iters and plain.servo_corrections == []
    offsets = {tuple(t.offset) for t in trials}
    seeds = {t.variation_seed for t in trials}
    assert len(offsets) == len(seeds) == 3 and min(seeds) >= TRIAL_SEED_BASE
    assert all(np.hypot(*t.offset[:2]) <= SMALL.initial_error_radius for t in trials)
    # the first trials of a longer run are the same draws
    longer = replace(SMALL, trials=10)
    assert [draw_trial(card, longer, i).variation_seed for i in range(3)] == [
        t.variation_seed for t in trials if t.arm == "vs"
    ]
    # another card draws other errors and variations
    c1 = load_card("C1")
    for i in range(3):
        mine, other = draw_trial(card, SMALL, i), draw_trial(c1, SMALL, i)
        assert not np.allclose(mine.offset, other.offset)
        assert mine.variation_seed != other.variation_seed


def test_the_draws_do_not_depend_on_the_process() -> None:
    code = (
        "import json; from vsdata.cards import load_card;"
        " from plant.workflows.experiment import ExperimentSettings;"
        " from plant.workflows.experiment._run import draw_trial;"
        " c = load_card('LED'); s = ExperimentSettings(seed=4);"
        " print(json.dumps([[*draw_trial(c, s, i).offset.tolist(),"
        " draw_trial(c, s, i).variation_seed] for i in range(3)]))"
    )
    runs = [
        subprocess.run(
            [sys.executable, "-c", code],
            capture_output=True,
            text=True,
            env={**ENV, "PYTHONHASHSEED": seed},
            check=True,
            timeout=120,
        ).stdout
        for seed in ("1", "2")
    ]
    draws = [draw_trial(load_card("LED"), ExperimentSettings(seed=4), i) for i in range(3)]
    here = [[*d.offset.tolist(), d.variation_seed] for d in draws]
    assert json.loads(runs[0]) == json.loads(runs[1]) == here


def test_the_servo_gets_the_cells_beliefs_never_the_truth(led_model: ServoModel) -> None:
    card = load_card("LED")
    settings = replace(SMALL, trials=2)
    spy = Spy(led_model)
    model = ServoModel(spy, led_model.geometry, led_model.ref, led_model.component)
    plants: list[WatchedPlant] = []

    def factory(c: Card, v: Variation) -> Plant:
        plants.append(WatchedPlant(c, v))
        return plants[-1]

    trials = run_component(card, DEFAULT_ARMS, _models(model), settings, plant_factory=factory)
    assert len(plants) == 4 and all(p.steps > 0 for p in plants)
    for p in plants:  # the truth is read for the evaluation only, once the run is over
        assert p.truth_reads and set(p.truth_reads) == {p.steps}
    # the network saw the crops of every servo iteration of the vs trials, and nothing else
    assert len(spy.crops) == settings.n_iters * settings.trials
    r = card.cameras.resolution
    assert all(c.shape == (card.cameras.count, r, r, 3) and c.dtype == np.uint8 for c in spy.crops)
    assert sum(len(t.servo_corrections) for t in trials) == len(spy.crops)

    # the controllers as a trial builds them: nominal hole, the model's nominal geometry
    draw = draw_trial(card, settings, 0)
    plant = Plant(card, sample_variation(card, draw.variation_seed))
    assert np.linalg.norm(plant.true_hole - plant.nominal_hole) > 1e-6
    nominal = Plant(card).dataset_info()
    chain = build_chain(VS, card, plant, settings, {"servo": model})
    ((name, servo),) = chain.stages
    assert name == "servo" and isinstance(servo, VisualServo)
    np.testing.assert_array_equal(servo.contact_plane, plant.nominal_hole)
    np.testing.assert_array_equal(servo.U, led_model.geometry.U)
    np.testing.assert_allclose(servo.U, nominal.U, atol=1e-12)
    np.testing.assert_allclose(servo.f, nominal.f, rtol=1e-12)
    np.testing.assert_allclose(servo.z, nominal.z, rtol=1e-12)
    true_positions = np.array([c.position for c in plant.true_cameras])
    nominal_positions = np.array([c.position for c in plant.nominal_cameras])
    assert not np.allclose(true_positions, nominal_positions, atol=1e-6)
    assert (servo.n_iters, servo.inference_time) == (settings.n_iters, settings.inference_time)
    # the spiral-only arm searches around where the cell believes the hole is: off by the error
    plain = build_chain(NO_VS, card, plant, settings, {})
    start = plant.nominal_hole + draw.offset - plant.l * card.robot.approach_height
    plain.reset(start)
    assert isinstance(plain.search, spiral_module.SpiralSearch)
    np.testing.assert_allclose(plain.search.hole_estimate, plant.nominal_hole + draw.offset)


def test_failed_insertions_are_recorded_and_counted(led_model: ServoModel, tmp_path: Path) -> None:
    card = load_card("LED")
    settings = ExperimentSettings(
        trials=2, initial_error_radius=1e-3, inference_time=1e-3, max_time=0.05
    )
    trials = run_component(card, DEFAULT_ARMS, _models(led_model), settings)
    assert len(trials) == 4
    for t in trials:  # nothing inserts in 50 ms: every trial is a timed-out failure
        assert not t.success and t.timed_out and not t.at_centre
        assert settings.max_time - 1e-9 <= t.insertion_time < settings.max_time + 0.01
        assert t.retrospective_initial_error is None and t.retrospective_residual is None
        assert t.true_initial_error > 0
    for arm in ("vs", "no vs"):
        s = summarise(trials, "LED", arm)
        assert (s.trials, s.successes, s.success_rate) == (2, 0, 0.0)
        assert s.success_ci.low == 0.0 and s.success_ci.high == pytest.approx(0.6576, abs=1e-4)
    table = table_markdown(trials, "t", DEFAULT_ARMS)
    assert "| LED | vs | 2 | 0% [0%, 66%] |" in table
    paths = write_report(trials, tmp_path, {settings.world: "t"}, {}, DEFAULT_ARMS)

    def no_nan(value: str) -> None:
        raise AssertionError(value)

    results = json.loads(paths["results"].read_text(), parse_constant=no_nan)
    assert [t["success"] for t in results["trials"]] == [False] * 4
    assert results["summaries"]["no vs"]["LED"]["successes"] == 0


def _models_of(*pairs: tuple[str, ServoModel]) -> dict[str, dict[str, dict[str, Any]]]:
    return {card: _models(model) for card, model in pairs}


def test_the_timing_model_is_written_from_what_the_run_uses(
    led_model: ServoModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    card = load_card("LED")
    settings = replace(SMALL, inference_time=2e-3)
    models = _models_of(("LED", led_model))
    text = timing_model([card], DEFAULT_ARMS, models, settings)
    assert "fifth" not in text
    assert f"then at {spiral_module.DESCENT_SPEED * 1e3:g} mm/s up to" in text
    assert f"stops on {card.robot.contact_force:g} N of contact force" in text
    assert f"up to {card.robot.max_speed * 1e3:g} mm/s" in text
    assert f"exposure of {card.robot.exposure_time * 1e3:g} ms" in text
    assert "2 ms per forward pass" in text and "runs 3 iterations" in text
    assert f"in a {settings.initial_error_radius * 1e3:g} mm disc" in text
    assert "the controllers tick every 5 ms" in text
    # change a constant of the spiral: the text follows
    monkeypatch.setattr(spiral_module, "DESCENT_SPEED", 2.5e-3)
    assert "then at 2.5 mm/s up to" in timing_model([card], DEFAULT_ARMS, models, settings)
    # change the card: the text follows; two cards that differ say which is which
    robot = replace(card.robot, contact_force=3.5, max_speed=0.04)
    other = replace(card, name="LEDX", robot=robot)
    text = timing_model([other], (NO_VS,), {}, settings)
    assert "stops on 3.5 N of contact force" in text and "up to 40 mm/s and" in text
    assert "servo" not in text  # no arm servos: no servo sentence
    both = timing_model([card, other], (NO_VS,), {}, settings)
    assert "stops on 2 N (LED), 3.5 N (LEDX) of contact force" in both


def _run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from plant.cli import main; sys.exit(main())",
            "experiment",
            *args,
        ],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=600,
    )


def test_vsplant_experiment_on_two_cards_with_three_arms(registry: Path, tmp_path: Path) -> None:
    out = tmp_path / "exp"
    proc = _run_cli(
        "--cards",
        "LED,C1",
        "--trials",
        "2",
        "--registry",
        str(registry),
        "--out",
        str(out),
        "--error-mm",
        "0.3",
        "--inference-ms",
        "1",
        "--arm",
        "vs: servo(CARD@deployed) > spiral",
        "--arm",
        "no vs: spiral",
        "--arm",
        "first: servo(CARD/1) > spiral",
        "--quiet",
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    results = json.loads(proc.stdout)
    assert results == json.loads((out / "results.json").read_text()) | {"files": results["files"]}
    assert results["config"]["models"] == {
        "LED": {"vs": {"servo": "LED/1"}, "no vs": {}, "first": {"servo": "LED/1"}},
        "C1": {"vs": {"servo": "C1/1"}, "no vs": {}, "first": {"servo": "C1/1"}},
    }
    table = results["table_i"]
    assert table["components"] == ["LED", "C1"] and table["arms"] == ["vs", "no vs", "first"]
    assert table["baseline_arm"] == "no vs" and list(table["speed_up"]) == ["vs", "first"]
    trials = results["trials"]
    assert len(trials) == 2 * 2 * 3
    by = {(t["component"], t["arm"], t["index"]): t for t in trials}
    for card in ("LED", "C1"):
        for i in range(2):
            vs, first = by[(card, "vs", i)], by[(card, "first", i)]
            # the same model on the same draw: the same insertion, bit for bit
            assert {**vs, "arm": "first"} == first
            assert by[(card, "no vs", i)]["offset"] == vs["offset"]
        # each card its own draws (they were shared across cards before)
        assert by[("LED", "no vs", 0)]["offset"] != by[("C1", "no vs", 0)]["offset"]
    md = (out / "table.md").read_text()
    for row in ("| vs (sim) |", "| no vs (sim) |", "| first (sim) |", "| vs (paper) |"):
        assert row in md
    assert "| speed-up of first over no vs (sim) |" in md and "## Timing model" in md
    assert (out / "fig7.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_continuous_trial_records_each_exposures_covered_fraction(registry: Path) -> None:
    card = load_card("LED")
    arms = (Arm.parse("c: continuous(CARD@deployed) > spiral"),)
    settings = ExperimentSettings(
        trials=1, initial_error_radius=0.3e-3, inference_time=1e-3, world="all"
    )
    (trial,) = run_component(card, arms, load_models(arms, card, registry), settings)
    # the continuous servo only captures while moving: each exposure has its fractions
    # (before, none was recorded), and under 'all' an occluder is in every view
    assert trial.success and len(trial.covered) >= 2
    assert all(len(c) == 2 and min(c) > 0 for c in trial.covered)


def test_vsplant_experiment_over_worlds_and_model_variants_writes_table_ii(
    registry: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "t2"
    proc = _run_cli(
        *("--cards", "LED", "--registry", str(registry), "--out", str(out)),
        *("--conditions", "none,occluders,all", "--trials", "1"),
        *("--trials-per-world", "all=2", "--models", "deployed,candidate"),
        *("--error-mm", "0.3", "--inference-ms", "1", "--jobs", "2", "--quiet", "--json"),
    )
    assert proc.returncode == 0, proc.stderr
    results = json.loads(proc.stdout)
    # two processes ran the trials that one process runs, bit for bit
    arms = tuple(Arm.parse(a["spec"]) for a in results["arms"])
    card = load_card("LED")
    settings = ExperimentSettings(
        trials=1, initial_error_radius=0.3e-3, inference_time=1e-3, world="occluders"
    )
    here = run_component(card, arms, load_models(arms, card, registry), settings)
    there = [t for t in results["trials"] if t["world"] == "occluders"]
    assert [t.to_dict() for t in here] == there
    assert [a["spec"] for a in results["arms"]] == [
        "deployed: servo(CARD@deployed) > spiral",
        "candidate: servo(CARD@candidate) > spiral",
    ]
    trials = results["trials"]
    assert len(trials) == (1 + 1 + 2) * 2
    by = {(t["world"], t["arm"], t["index"]): t for t in trials}
    for world in ("none", "occluders", "all"):
        # one model under two aliases, on the same draw: the same insertion, bit for bit
        assert {**by[(world, "deployed", 0)], "arm": "candidate"} == by[(world, "candidate", 0)]
        # every world inserts on the same draws
        assert by[(world, "deployed", 0)]["offset"] == by[("none", "deployed", 0)]["offset"]
    for t in trials:  # one covered fraction per camera of each of the servo's 3 captures
        assert len(t["covered"]) == 3 and all(len(c) == 2 for c in t["covered"])
    assert all(v == 0.0 for t in trials if t["world"] == "none" for c in t["covered"] for v in c)
    cells = results["table_ii"]["cells"]
    assert cells["LED"]["all"]["deployed"]["trials"] == 2
    assert cells["LED"]["none"]["candidate"]["trials"] == 1
    assert "occluders covering up to 0.15 of a crop" in results["worlds"]["all"]["timing_model"]
    assert "the clean one" in results["worlds"]["none"]["timing_model"]
    md = (out / "table2.md").read_text()
    assert md.startswith("# Table II") and "| LED | occluders | deployed | 1 |" in md
    assert (out / "covered.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for world in ("none", "occluders", "all"):
        assert (out / "worlds" / world / "table.md").is_file()

    # runs on different cards (e.g. on two machines) merge into one report: --from
    other = json.loads(json.dumps(results).replace('"LED"', '"C1"'))
    (tmp_path / "c1.json").write_text(json.dumps(other))
    merged = tmp_path / "merged"
    sources = ["--from", str(out / "results.json"), "--from", str(tmp_path / "c1.json")]
    assert vsplant(["experiment", *sources, "--out", str(merged), "--quiet"]) == 0
    both = json.loads((merged / "results.json").read_text())
    assert both["config"]["cards"] == ["LED", "C1"]
    assert both["trials"] == results["trials"] + other["trials"]
    assert both["config"]["models"]["C1"] == {
        "deployed": {"servo": "C1/1"},
        "candidate": {"servo": "C1/1"},
    }
    assert both["config"]["merged_from"] == sources[1::2]
    assert "| C1 | all | deployed | 2 |" in (merged / "table2.md").read_text()
    # the same card twice, other settings, not a results file: one line, exit 2
    again = [*sources[:2], *sources[:2]]
    changed = json.loads(json.dumps(other))
    changed["config"]["settings"][0]["seed"] = 7
    (tmp_path / "seed7.json").write_text(json.dumps(changed))
    (tmp_path / "junk.json").write_text("[1, 2]")
    for bad, message in [
        (again, "card LED is in two runs"),
        ([*sources[:2], "--from", str(tmp_path / "seed7.json")], "other arms or settings"),
        (["--from", str(tmp_path / "junk.json")], "not a results.json"),
    ]:
        capsys.readouterr()
        rc = vsplant(["experiment", *bad, "--out", str(tmp_path / "bad"), "--quiet"])
        err = capsys.readouterr().err
        assert rc == 2 and message in err and err.count("\n") == 1, err
        assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--arm", "vs: servo > spiral"], "needs a model"),
        (["--arm", "p: pose(CARD@pose) > spiral"], "unknown positioning stage 'pose'"),
        (["--arm", "vs: servo(CARD@nope) > spiral"], "C1@nope"),
        (["--arm", "vs: servo(LED/1) > spiral"], "LED/1 is a model of LED, not of C1"),
        (["--registry", "/nonexistent/registry"], "no registry at /nonexistent/registry"),
        (["--cards", "LED,LED"], "names a card twice"),
        (["--trials", "0"], "trials must be >= 1"),
        (["--conditions", "none,bogus"], "unknown condition 'bogus'"),
        (["--conditions", "none,none"], "world 'none' is given twice"),
        (["--conditions", "none,all", "--trials-per-world", "default=5"], "must be WORLD=N"),
        (["--conditions", "none,all", "--trials-per-world", "all=x"], "N must be an integer"),
        (["--conditions", "none,all", "--trials-per-world", "all=0"], "trials must be >= 1"),
        (["--servo", "warp"], "unknown servo 'warp'"),
        (["--models", "plain,,x"], "an empty item"),
        (["--models", "deployed,nope"], "C1@nope"),
        (["--jobs", "0"], "--jobs must be >= 1"),
    ],
)
def test_bad_runs_are_refused_with_one_line_before_any_trial(
    registry: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    args: list[str],
    message: str,
) -> None:
    out = tmp_path / "exp"
    base = ["experiment", "--cards", "C1", "--registry", str(registry), "--out", str(out)]
    rc = vsplant([*base, "--quiet", *args])
    err = capsys.readouterr().err
    assert rc == 2 and message in err, err
    assert err.startswith("vsplant experiment: error:") and err.count("\n") == 1
    assert not out.exists()
