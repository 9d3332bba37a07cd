"""PBVS against bags (issue 12 §5): ``vsplant record --controller pbvs`` logs a PBVS run of a
pose model (eye-in-hand images, the turning TCP's poses, each step), rosbags reads the bag
back, and ``vsplant replay --controller pbvs`` runs the same PoseServo on the logged images
and TCP poses and reproduces every logged estimate and step bit for bit.

The model is a real one of 2 epochs on 200 rendered views at 64 px (4-DOF), as the
experiment's test trains it.  It has learnt little, so the stop is tight (``--stop-mm
0.02 --stop-deg 0.01``): the run servos for its ``--max-steps`` instead of stopping at
once, which is what the replay needs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from models import Registry
from plant.bags.pbvs import replay_pbvs, rotation_of_quaternion
from plant.cli import main as vsplant
from tests.plant.pose_models import small_pose_registry

pytestmark = pytest.mark.slow

STEPS = 12


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A 64 px LED card and a registry holding a 2-epoch 4-DOF ``LED-pose/1``."""
    return small_pose_registry(tmp_path_factory.mktemp("pbvs-bag"))


def _record(card: Path, zoo: Path, out: Path, fmt: str, capsys: Any, *extra: str) -> dict[str, Any]:
    argv = ["record", "--card", str(card), "--controller", "pbvs", "--pose-model", "LED-pose/1",
            "--pose-registry", str(zoo), "--conditions", "none", "--insertions", "1",
            "--max-steps", str(STEPS), "--stop-mm", "0.02", "--stop-deg", "0.01",
            "--format", fmt, "--out", str(out), "--json", "--quiet", *extra]  # fmt: skip
    assert vsplant(argv) == 0
    summary: dict[str, Any] = json.loads(capsys.readouterr().out)
    return summary


def _messages(bag: Path) -> dict[str, list[tuple[int, Any]]]:
    out: dict[str, list[tuple[int, Any]]] = {}
    with AnyReader([bag]) as reader:
        for conn, stamp, raw in reader.messages():
            out.setdefault(conn.topic, []).append((stamp, reader.deserialize(raw, conn.msgtype)))
        types = {c.topic: c.msgtype for c in reader.connections}
    assert types["/pegvs/eye/image_raw"] == "sensor_msgs/msg/Image"
    assert types["/pegvs/eye/camera_info"] == "sensor_msgs/msg/CameraInfo"
    assert types["/pegvs/tcp/pose"] == "geometry_msgs/msg/PoseStamped"
    assert types["/pegvs/tcp/target"] == "geometry_msgs/msg/PoseStamped"
    assert types["/tf_static"] == "tf2_msgs/msg/TFMessage"
    return out


def _messages_of(bag: Path, topic: str) -> list[tuple[int, Any]]:
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return [(t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages(conns)]


@pytest.mark.parametrize("fmt", ["ros2-mcap", "ros1"])
def test_record_replay_reproduces_every_pbvs_step(
    setup: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str], fmt: str
) -> None:
    card, zoo = setup
    bag = tmp_path / ("run.bag" if fmt == "ros1" else "run")
    summary = _record(card, zoo, bag, fmt, capsys)
    (run,) = summary["runs"]
    assert summary["controller"] == "pbvs" and run["iterations"] == STEPS + 1
    assert run["status"] == "aborted" and f"{STEPS} steps" in run["reason"]

    # rosbags reads every message; the eye images, the turning TCP, the events
    msgs = _messages(bag)
    images = msgs["/pegvs/eye/image_raw"]
    assert len(images) == run["iterations"] + 1  # I* and one capture per tick
    assert all(m.encoding == "rgb8" and (m.height, m.width) == (384, 384) for _, m in images)
    assert len(msgs["/pegvs/eye/camera_info"]) == len(images)
    (tf,) = [t for _, m in msgs["/tf_static"] for t in m.transforms]
    assert (tf.header.frame_id, tf.child_frame_id) == ("tcp", "eye_optical_frame")
    orientations = [m.pose.orientation for _, m in msgs["/pegvs/tcp/pose"]]
    quats = np.array([[q.x, q.y, q.z, q.w] for q in orientations])
    np.testing.assert_allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-12)
    assert np.abs(quats[:, 2]).max() > 1e-3  # it turned about z
    for q in quats[:: max(1, len(quats) // 5)]:
        R = rotation_of_quaternion(q)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    events = [json.loads(m.data) for _, m in msgs["/pegvs/events"]]
    kinds = [e["event"] for e in events]
    assert kinds[:3] == ["session", "insertion_start", "pbvs_start"]
    assert kinds.count("pbvs_step") == run["iterations"] and kinds[-2:] == [
        "pbvs_end",
        "insertion_end",
    ]
    steps = [e for e in events if e["event"] == "pbvs_step"]
    image_stamps = {
        int(m.header.stamp.sec) * 10**9 + int(m.header.stamp.nanosec) for _, m in images
    }
    assert {s["capture_stamp"] for s in steps} <= image_stamps

    # the replay: every estimate and step as logged, bit for bit
    out = tmp_path / "replay"
    argv = ["replay", "--bag", str(bag), "--controller", "pbvs", "--pose-model", "LED-pose/1",
            "--pose-registry", str(zoo), "--out", str(out), "--json"]  # fmt: skip
    assert vsplant(argv) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["exact"] is True and report["steps"] == run["iterations"]
    (replayed,) = report["runs"]
    assert replayed["desired_exact"] and replayed["exact_steps"] == run["iterations"]
    assert (replayed["status"], replayed["logged_status"]) == ("aborted", "aborted")
    assert report["max_diff"] == {"estimate": 0.0, "v": 0.0, "w": 0.0}
    assert json.loads((out / "replay.json").read_text())["exact"] is True


def test_a_refined_recording_is_refined_alike_on_replay(
    setup: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--refine``: the refinement's settings, intrinsics and plane travel in ``pbvs_start``;
    the replay refines the logged (PNG, lossless) captures alike, every step bit for bit."""
    card, zoo = setup
    bag = tmp_path / "refined"
    summary = _record(card, zoo, bag, "ros2-mcap", capsys, "--refine", "--images", "png")
    (run,) = summary["runs"]
    events = [json.loads(m.data) for _, m in _messages_of(bag, "/pegvs/events")]
    (start,) = [e for e in events if e["event"] == "pbvs_start"]
    assert start["refine"]["settings"]["levels"] == [4, 2, 1] and len(start["refine"]["plane"]) == 4
    steps = [e for e in events if e["event"] == "pbvs_step"]
    assert len(steps) == run["iterations"] and all(isinstance(e["refined"], bool) for e in steps)
    assert sum(e["refined"] for e in steps) == run["refined"]
    report = replay_pbvs(bag, Registry(zoo).load_pose("LED-pose/1"), model="LED-pose/1")
    assert report["exact"] is True and report["steps"] == run["iterations"]


def test_a_different_model_is_not_reproduced(
    setup: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    card, zoo = setup
    bag = tmp_path / "run"
    _record(card, zoo, bag, "ros2-mcap", capsys)
    model = Registry(zoo).load_pose("LED-pose/1")

    class Nudged:
        resolution = model.resolution

        def predict(self, view: np.ndarray) -> np.ndarray:
            return np.asarray(model.predict(view), dtype=np.float64) + 1e-7

    report = replay_pbvs(bag, Nudged(), model="nudged")
    assert report["exact"] is False and report["runs"][0]["desired_exact"] is False
    assert 0 < report["max_diff"]["estimate"] < 1e-6


def test_bad_input_is_one_line(
    setup: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    card, zoo = setup
    cases = [
        (["record", "--card", str(card), "--controller", "pbvs", "--out", str(tmp_path / "a")],
         "needs --pose-model"),
        (["record", "--card", "PH", "--controller", "pbvs", "--pose-model", "LED-pose/1",
          "--pose-registry", str(zoo), "--out", str(tmp_path / "b")], "no [eye_in_hand]"),
        (["replay", "--bag", str(tmp_path / "none"), "--controller", "pbvs", "--pose-model",
          "LED-pose/1", "--pose-registry", str(zoo)], "no such file or directory"),
        (["replay", "--bag", str(tmp_path), "--controller", "pbvs"], "needs --pose-model"),
    ]  # fmt: skip
    for argv, message in cases:
        assert vsplant(argv) == 2
        err = capsys.readouterr().err
        lines = [line for line in err.splitlines() if line.strip()]
        assert len(lines) == 1 and message in lines[0], err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
