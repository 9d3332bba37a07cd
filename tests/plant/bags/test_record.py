"""Recording the simulated cell: the dataset built from the bag equals the sim source's, CLIs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plant.bags import build_dataset, read_bag
from plant.bags.record import record
from plant.bags.replay import replay, write_report
from plant.cell.controllers.servo import ServoGeometry
from plant.cell.servo_model import ServoModel
from plant.sim.physics import Plant
from plant.workflows.collect import collect
from vsdata import Dataset, DatasetInfo, load_card
from vsdata.cards import Card

pytestmark = pytest.mark.slow  # real MuJoCo physics and rendering

SEED, INSERTIONS, SAMPLES = 7, 2, 4
ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def assert_same_dataset(a: Dataset, b: Dataset) -> None:
    """Same insertions and splits, crops bit for bit, labels to 1e-9, same successes."""
    assert a.insertion_ids == b.insertion_ids
    assert a.splits == b.splits
    assert b.verify() == []
    np.testing.assert_allclose(b.info.U, a.info.U, atol=1e-12)
    np.testing.assert_allclose(b.info.f, a.info.f, rtol=1e-12)
    np.testing.assert_allclose(b.info.z, a.info.z, rtol=1e-12)
    np.testing.assert_array_equal(b.info.h, a.info.h)
    np.testing.assert_array_equal(b.info.l, a.info.l)
    for iid in a.insertion_ids:
        x, y = a.insertion(iid), b.insertion(iid)
        np.testing.assert_array_equal(y.crops, x.crops)
        np.testing.assert_allclose(y.labels, x.labels, atol=1e-9, rtol=0)
        np.testing.assert_allclose(y.offsets, x.offsets, atol=1e-12, rtol=0)
        np.testing.assert_array_equal(y.success_tcp, x.success_tcp)
        assert y.attempts == x.attempts
        assert sorted(y.extras) == sorted(x.extras)
        for key in x.extras:
            np.testing.assert_array_equal(y.extras[key], x.extras[key])
        assert y.source["seed"] == x.source["seed"] and y.source["kind"] == "bag"


@pytest.fixture(scope="module")
def sim_dataset(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    out = tmp_path_factory.mktemp("sim") / "ds"
    collect(
        load_card("LED"), out, insertions=INSERTIONS, samples=SAMPLES, seed=SEED, progress=False
    )
    return Dataset.open(out)


@pytest.mark.parametrize(
    ("fmt", "images"), [("ros2-mcap", "raw"), ("ros2-sqlite3", "png"), ("ros1", "raw")]
)
def test_a_recorded_bag_builds_the_sim_sources_dataset(
    sim_dataset: Dataset, tmp_path: Path, fmt: str, images: str
) -> None:
    card = load_card("LED")
    bag = tmp_path / ("run.bag" if fmt == "ros1" else "run")
    summary = record(
        card,
        bag,
        fmt,
        insertions=INSERTIONS,
        samples=SAMPLES,
        seed=SEED,
        compressed_images=images == "png",
        progress=False,
    )
    assert summary["insertions"] == sim_dataset.insertion_ids
    assert summary["images"] == INSERTIONS * SAMPLES * card.cameras.count
    log = read_bag(bag)
    assert [c.name for c in log.cameras] == ["cam0", "cam1"]
    assert log.session["seed"] == SEED and log.session["component"] == "LED"
    assert all(len(i.samples) == SAMPLES for i in log.successful)
    build_dataset(bag, tmp_path / "ds", card)
    assert_same_dataset(sim_dataset, Dataset.open(tmp_path / "ds"))


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [
            sys.executable,
            "-c",
            f"import sys; from {args[0]} import main; sys.exit(main())",
            *args[1:],
        ],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=600,
    )


def test_record_and_build_through_the_clis(sim_dataset: Dataset, tmp_path: Path) -> None:
    bag = tmp_path / "cli-run"
    rec = run_cli(
        "plant.cli",
        "record",
        "--card",
        "LED",
        "--controller",
        "spiral",
        "--insertions",
        str(INSERTIONS),
        "--samples",
        str(SAMPLES),
        "--seed",
        str(SEED),
        "--out",
        str(bag),
        "--format",
        "ros2-mcap",
        "--json",
        "--quiet",
    )
    assert rec.returncode == 0, rec.stderr
    summary = json.loads(rec.stdout)
    assert summary["format"] == "ros2-mcap" and summary["samples"] == INSERTIONS * SAMPLES
    build = run_cli(
        "vsdata.cli",
        "build",
        "--source",
        "bag",
        "--bag",
        str(bag),
        "--card",
        "LED",
        "--out",
        str(tmp_path / "ds"),
        "--json",
        "--quiet",
    )
    assert build.returncode == 0, build.stderr
    assert json.loads(build.stdout)["insertions"] == INSERTIONS
    assert_same_dataset(sim_dataset, Dataset.open(tmp_path / "ds"))
    verify = run_cli("vsdata.cli", "verify", str(tmp_path / "ds"))
    assert verify.returncode == 0, verify.stdout + verify.stderr

    again = run_cli(
        "plant.cli", "record", "--card", "LED", "--out", str(bag), "--insertions", "1", "--quiet"
    )
    assert again.returncode == 2
    assert "exists already" in again.stderr and "Traceback" not in again.stderr


def test_cli_errors_are_one_line_and_leave_nothing(tmp_path: Path) -> None:
    bag = tmp_path / "broken"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 9}\n")
    out = tmp_path / "ds"
    res = run_cli(
        "vsdata.cli",
        "build",
        "--source",
        "bag",
        "--bag",
        str(bag),
        "--card",
        "LED",
        "--out",
        str(out),
    )
    assert res.returncode == 2
    assert res.stderr.startswith("vsdata build: error: bag ") and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert not out.exists()
    res = run_cli(
        "plant.cli",
        "record",
        "--card",
        "LED",
        "--controller",
        "servo",
        "--out",
        str(tmp_path / "x"),
    )
    assert res.returncode == 2 and "needs --model" in res.stderr and "Traceback" not in res.stderr
    res = run_cli("plant.cli", "record", "--card", "LED", "--controller", "continuous")
    assert res.returncode == 2 and "--out" in res.stderr  # argparse: required
    res = run_cli(
        "plant.cli", "record", "--card", "LED", "--controller", "continuous", "--out", str(bag)
    )
    assert res.returncode == 2 and "continuous needs --model" in res.stderr
    res = run_cli(
        "plant.cli", "replay", "--bag", str(tmp_path / "absent"), "--model", "LED@deployed"
    )
    assert res.returncode == 2 and "no such file or directory" in res.stderr
    assert "Traceback" not in res.stderr


def _regressor(crops: np.ndarray) -> np.ndarray:
    """A deterministic stand-in for a trained model: small labels from the crops' brightness."""
    c = np.asarray(crops, dtype=np.float64)
    return 0.05 * (c.mean(axis=(1, 2, 3)) / 255.0 - 0.3)


@pytest.fixture(scope="module")
def stand_in() -> tuple[Card, DatasetInfo, ServoModel]:
    """LED, its plant's dataset geometry, and the stand-in regressor as a servo model."""
    card = load_card("LED")
    plant = Plant(card)
    info = plant.dataset_info()
    plant.close()
    geometry = ServoGeometry(info.U, info.f, info.z, info.resolution)
    return card, info, ServoModel(_regressor, geometry, ref="stand-in", component="LED")


def test_servo_recording_replays_to_the_logged_corrections(
    tmp_path: Path, stand_in: tuple[Card, DatasetInfo, ServoModel]
) -> None:
    card, info, setup = stand_in
    bag = tmp_path / "servo.bag"
    summary = record(
        card,
        bag,
        "ros1",
        insertions=2,
        samples=2,
        seed=1,
        servo=setup,
        servo_iters=3,
        progress=False,
    )
    assert summary["controller"] == "servo"
    # 3 servo captures and 2 samples per insertion
    assert summary["images"] == 2 * (3 + 2) * card.cameras.count
    report = replay(
        bag, card, _regressor, info.U, info.f, info.z, info.resolution, model="stand-in"
    )
    assert report["iterations"] == 6 and report["insertions"] == 2
    for row in report["rows"]:
        # the same model on bit-identical crops commands exactly what was logged
        assert row["commanded_vs_logged_mm"] == pytest.approx(0.0, abs=1e-9)
        assert row["commanded_vs_known_mm"] == pytest.approx(row["logged_vs_known_mm"], abs=1e-9)
        assert row["known_mm"][2] == pytest.approx(0.0, abs=1e-12)  # in the plane (l = -z)
    log = read_bag(bag)
    for row in report["rows"]:
        ins = next(i for i in log.insertions if i.insertion_id == row["insertion"])
        known = (ins.success_tcp - np.asarray(row["tcp_mm"]) * 1e-3)[:2] * 1e3
        np.testing.assert_allclose(row["known_mm"][:2], known, atol=1e-9)
    json_path, png_path = write_report(report, tmp_path / "replay")
    assert json.loads(json_path.read_text())["rms_mm"]["commanded_vs_logged"] == pytest.approx(0.0)
    assert png_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    on_samples = replay(
        bag, card, _regressor, info.U, info.f, info.z, info.resolution, on_samples=True
    )
    assert on_samples["iterations"] == 4
    assert all(
        r["logged_mm"] is None and r["commanded_vs_known_mm"] > 0 for r in on_samples["rows"]
    )


def test_a_continuous_servo_recording_logs_moving_captures_and_replays(
    tmp_path: Path, stand_in: tuple[Card, DatasetInfo, ServoModel]
) -> None:
    from plant.errors import BagError

    card, info, setup = stand_in
    bag = tmp_path / "continuous"
    summary = record(
        card,
        bag,
        "ros2-mcap",
        insertions=2,
        samples=2,
        seed=1,
        servo=setup,
        controller="continuous",
        progress=False,
    )
    assert summary["controller"] == "continuous"
    log = read_bag(bag)
    iterations = [
        (ins, e) for ins in log.insertions for e in ins.events if e.kind == "servo_iteration"
    ]
    assert len(iterations) >= 2 * 2  # the continuous servo looks at least twice per insertion
    half = 0.5 * card.robot.exposure_time * 1e9
    for ins, e in iterations:
        stamp = e.fields["capture_stamp"]
        assert e.fields["moving"] is True
        # every camera's image is stamped at the middle of the exposure, before the estimate
        for stream in log.streams:
            assert stamp in stream.stamps
        assert ins.start < stamp - half and stamp + half <= e.stamp
        # the TCP there lies between the poses logged around it (those of the sub-frames)
        k = int(np.searchsorted(log.pose_stamps, stamp))
        before, after = log.poses[k - 1], log.poses[k]
        tcp = np.asarray(e.fields["tcp"])
        lo, hi = np.minimum(before, after) - 1e-12, np.maximum(before, after) + 1e-12
        assert np.all(lo <= tcp) and np.all(tcp <= hi)
    report = replay(
        bag,
        card,
        _regressor,
        info.U,
        info.f,
        info.z,
        info.resolution,
        controller="continuous",
    )
    assert report["controller"] == "continuous" and report["iterations"] == len(iterations)
    used = [r for r in report["rows"] if r["commanded_mm"] is not None]
    # the replay along the logged robot takes each insertion's first capture at least
    assert {r["insertion"] for r in used if r["iteration"] == 1} == set(summary["insertions"])
    for row in used:
        # the crops cut from the logged (blurred) images are those the live servo had
        assert row["commanded_vs_logged_mm"] == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(BagError, match="replays servo iterations, not samples"):
        replay(
            bag,
            card,
            _regressor,
            info.U,
            info.f,
            info.z,
            64,
            controller="continuous",
            on_samples=True,
        )


def test_a_spiral_only_bag_has_nothing_to_replay_but_its_samples(tmp_path: Path) -> None:
    from plant.errors import BagError

    card = load_card("LED")
    bag = tmp_path / "spiral"
    record(card, bag, "ros2-mcap", insertions=1, samples=2, seed=2, progress=False)
    plant = Plant(card)
    info = plant.dataset_info()
    plant.close()
    with pytest.raises(BagError, match=r"no servo iterations .* replay a spiral-only recording"):
        replay(bag, card, _regressor, info.U, info.f, info.z, info.resolution)
    report = replay(bag, card, _regressor, info.U, info.f, info.z, info.resolution, on_samples=True)
    assert report["iterations"] == 2


def test_replay_cli_with_a_registry_model(sim_dataset: Dataset, tmp_path: Path) -> None:
    from models import Registry, train

    result = train(  # two insertions: train and val, no test split (the promotion is forced)
        sim_dataset, max_epochs=1, leaky_contrast=False, progress=False, test_fraction=0.0
    )
    registry = Registry(tmp_path / "registry")
    registry.publish(result, alias="candidate")
    registry.promote("LED@candidate", "deployed", force=True, reason="replay test, untrained")
    bag = tmp_path / "servo"
    common = ["--model", "LED@deployed", "--registry", str(tmp_path / "registry")]
    rec = run_cli(
        "plant.cli",
        "record",
        "--card",
        "LED",
        "--controller",
        "servo",
        *common,
        "--insertions",
        "1",
        "--samples",
        "2",
        "--seed",
        "3",
        "--out",
        str(bag),
        "--quiet",
    )
    assert rec.returncode == 0, rec.stderr
    out = tmp_path / "replay"
    rep = run_cli(
        "plant.cli",
        "replay",
        "--bag",
        str(bag),
        "--controller",
        "servo",
        *common,
        "--out",
        str(out),
        "--json",
    )
    assert rep.returncode == 0, rep.stderr
    report = json.loads(rep.stdout)
    assert report["model"] == "LED/1" and report["iterations"] == 3
    assert report["rms_mm"]["commanded_vs_logged"] == pytest.approx(0.0, abs=1e-9)
    assert report["rms_mm"]["commanded_vs_known"] > 0
    assert json.loads((out / "replay.json").read_text())["rows"] == report["rows"]
    assert (out / "replay.png").read_bytes()[:4] == b"\x89PNG"
