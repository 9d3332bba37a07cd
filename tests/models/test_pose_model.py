"""The pose regressor (issue 12 §4, §8) through the public API, on real rendered one-image
datasets (``vsdata build --source single-image``, 200 views at 64 px): the 6-output head,
the loss and the figures against hand computations, training, publish / load round trips
with every hash checked, the pose gate from the card, and the refusals of a model of the
other task (one line, exit 2, nothing written)."""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from models import (
    PoseRegressor,
    Registry,
    TaskError,
    TrainResult,
    build_model,
    model_config,
    model_from_config,
    pose_loss,
    train_pose,
)
from models._gate import pose_gate
from models._modelcard import parse_header
from models.architectures import PoseDeployModule
from models.cli import main as vszoo
from models.errors import ArchitectureError, GateError, IntegrityError, TrainingError
from models.pose import PoseTrainResult, pose_figures
from tests.models.conftest import LED_CARD
from vsdata import PoseDataset

VIEWS, RES = 200, 64


def _card(folder: Path, translation: str, rotation: str) -> Path:
    """The LED card with 64 px eye-in-hand views and the given pose gate."""
    text = LED_CARD.read_text()
    eye = text.index("[eye_in_hand]")
    head, tail = text[:eye], text[eye:]
    tail = re.sub(r"(?m)^resolution = \d+", f"resolution = {RES}", tail, count=1)
    tail = re.sub(r'(?m)^gate_translation = "[^"]*"', f'gate_translation = "{translation}"', tail)
    tail = re.sub(r'(?m)^gate_rotation = "[^"]*"', f'gate_rotation = "{rotation}"', tail)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "LED.toml"
    path.write_text(head + tail)
    return path


@pytest.fixture(scope="module")
def cards(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """``strict``: the card's own gate (0.3 mm, 0.3 deg); ``loose``: 500 mm, 90 deg."""
    root = tmp_path_factory.mktemp("cards")
    return {
        "strict": _card(root / "strict", "0.3 mm", "0.3 deg"),
        "loose": _card(root / "loose", "500 mm", "90 deg"),
    }


@pytest.fixture(scope="module")
def pose_data(tmp_path_factory: pytest.TempPathFactory, cards: dict[str, Path]) -> Path:
    """200 rendered views (182 coarse, 18 fine) of the LED board at 64 px."""
    out = tmp_path_factory.mktemp("pose") / "LED-pose"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    cmd = [sys.executable, "-m", "vsdata.cli", "build", "--source", "single-image", "--card",
           str(cards["strict"]), "--views", str(VIEWS), "--out", str(out), "--quiet"]  # fmt: skip
    subprocess.run(cmd, check=True, env=env, capture_output=True)
    return out


@pytest.fixture(scope="module")
def loose_model(pose_data: Path, cards: dict[str, Path]) -> PoseTrainResult:
    """A compact pose model of 2 epochs, gated by the loose card (it passes)."""
    return train_pose(pose_data, card=cards["loose"], max_epochs=2, progress=False)


def _tree(root: Path) -> dict[str, tuple[int, int]]:
    """Every file under ``root`` with its size and mtime (to see that nothing was written)."""
    return {
        str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns)
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


# --- the head, the loss, the figures, the gate rule -------------------------------------------
@pytest.mark.parametrize(
    ("arch", "options"),
    [("compact", {}), ("compact", {"grid": 4}), ("compact", {"keypoints": 8}), ("resnet18", {})],
)
def test_six_output_head_on_the_zoos_backbones(arch: str, options: dict) -> None:
    scale = (0.01, 0.01, 0.01, 0.17, 0.17, 0.35)
    net, config = build_model(arch, options, y_scale=scale, outputs=6)
    if options.get("grid"):  # a 4 x 4 map of the last conv's 160 channels, flattened
        assert net.backbone.out_features == 160 * 16 and net.head[0].in_features == 160 * 16
    if options.get("keypoints"):  # the pooled 160 channels and (x, y) of 8 keypoints
        assert net.head[0].in_features == 160 + 2 * 8
    net.eval()
    assert net.head[-1].out_features == 6
    images = torch.rand(3, 3, RES, RES)
    with torch.inference_mode():
        out = net(images)
    assert out.shape == (3, 6)
    # the config rebuilds the same network
    rebuilt = model_from_config(config)
    rebuilt.load_state_dict(net.state_dict())
    rebuilt.eval()
    with torch.inference_mode():
        torch.testing.assert_close(rebuilt(images), out)
    np.testing.assert_allclose(net.y_scale.numpy(), scale, rtol=1e-6)
    # the deployment form: uint8 views [B, r, r, 3] -> [B, 6]
    views = torch.randint(0, 256, (2, RES, RES, 3), dtype=torch.uint8)
    with torch.inference_mode():
        assert PoseDeployModule(net).eval()(views).shape == (2, 6)
    # the in-plane head is unchanged: one y per crop, a scalar scale, no "outputs" key
    plain, plain_config = build_model(arch, options, y_scale=0.5)
    assert plain.eval()(images).shape == (3,) and "outputs" not in plain_config
    with pytest.raises(ArchitectureError, match="grid must be an integer"):
        build_model("compact", {"grid": 0})
    with pytest.raises(ArchitectureError, match="keypoints must be an integer"):
        build_model("compact", {"keypoints": -1})
    with pytest.raises(ArchitectureError, match="6 outputs need as many label scales"):
        build_model(arch, y_scale=0.5, outputs=6)
    assert model_config(arch, y_scale=scale, outputs=6)["y_scale"] == list(scale)


def test_soft_argmax_keypoints_follow_a_shift_of_the_view() -> None:
    """Each keypoint is the softmax-weighted mean position of its map: a peak at a cell gives
    that cell's coordinates in [-1, 1], and moving the peak moves the keypoint with it."""
    from models._compact import SpatialSoftArgmax

    head = SpatialSoftArgmax()
    maps = torch.full((1, 2, 8, 8), -30.0)
    maps[0, 0, 2, 5] = 30.0  # row y = 2, column x = 5
    maps[0, 1, 7, 0] = 30.0
    out = head(maps)[0]
    torch.testing.assert_close(out, torch.tensor([5 / 3.5 - 1, -1.0, 2 / 3.5 - 1, 1.0]))
    between = torch.full((1, 1, 8, 8), -30.0)
    between[0, 0, 4, 3] = between[0, 0, 4, 4] = 30.0  # two equal peaks: their midpoint, 0
    torch.testing.assert_close(head(between)[0], torch.tensor([0.0, 4 / 3.5 - 1]))


def test_loss_against_a_hand_computation() -> None:
    target = torch.zeros(2, 6)
    pred = torch.tensor(
        [
            [0.003, 0.004, 0.0, 0.0, 0.0, math.radians(2.0)],  # 5 mm, 2 deg
            [0.0, 0.0, -0.001, *np.radians([1.0, 2.0, 2.0]).tolist()],  # 1 mm, 3 deg
        ]
    )
    # beta 10 mm/deg (the paper's 0.01 m/deg): ((5 + 20) + (1 + 30)) / 2
    assert float(pose_loss(pred, target)) == pytest.approx(28.0, rel=1e-5)
    assert float(pose_loss(pred, target, beta=0.5)) == pytest.approx((6.0 + 2.5) / 2, rel=1e-5)
    # the norms are of the differences, not of each term
    shifted = target + torch.tensor([0.01, 0.0, 0.0, 0.0, 0.1, 0.0])
    moved = pred + torch.tensor([0.01, 0.0, 0.0, 0.0, 0.1, 0.0])
    assert float(pose_loss(moved, shifted)) == pytest.approx(28.0, rel=1e-4)
    # at zero error the gradient is finite (zero)
    p = torch.zeros(2, 6, requires_grad=True)
    pose_loss(p, torch.zeros(2, 6)).backward()
    assert p.grad is not None and torch.all(p.grad == 0)


def test_figures_against_a_hand_computation() -> None:
    labels = np.zeros((2, 6))
    pred = np.array(
        [
            [0.0003, 0.0004, 0.001, 0.0, 0.0, math.radians(0.3)],
            [0.0, 0.0, -0.001, 0.0, math.radians(0.4), 0.0],
        ]
    )
    f = pose_figures(pred, labels)
    assert f["lateral_rmse_mm"] == pytest.approx(math.sqrt(0.25 / 2))  # 0.5 mm and 0
    assert f["depth_rmse_mm"] == pytest.approx(1.0)
    assert f["translation_rmse_mm"] == pytest.approx(math.sqrt((0.25 + 1 + 1) / 2))
    assert f["rz_rmse_deg"] == pytest.approx(math.sqrt(0.09 / 2))
    assert f["tilt_rmse_deg"] == pytest.approx(math.sqrt(0.16 / 2))
    assert f["rotation_rmse_deg"] == pytest.approx(math.sqrt((0.09 + 0.16) / 2), rel=1e-6)
    assert f["lateral_zero_rmse_mm"] == 0.0 and f["views"] == 2.0
    # the zero baseline is the labels' own spread
    g = pose_figures(np.zeros((2, 6)), pred)
    assert g["lateral_zero_rmse_mm"] == pytest.approx(g["lateral_rmse_mm"])


def test_gate_rule_4_and_6_dof() -> None:
    figures = {"lateral_rmse_mm": 0.2, "rz_rmse_deg": 0.1, "rotation_rmse_deg": 0.6}
    six = pose_gate(figures, 0.3, 0.3, dof=6)
    four = pose_gate(figures, 0.3, 0.3, dof=4)
    assert not six.passed and four.passed and six.passed_4dof and not six.passed_6dof
    assert not pose_gate({**figures, "lateral_rmse_mm": 0.3}, 0.3, 0.3, dof=4).passed  # strict <
    assert not pose_gate({}, 0.3, 0.3).passed  # no figures: never
    with pytest.raises(TrainingError, match="dof must be 4 or 6"):
        pose_gate(figures, 0.3, 0.3, dof=5)


# --- training, publish, load ---------------------------------------------------------------
@pytest.mark.slow
def test_train_publish_load_round_trip(
    loose_model: PoseTrainResult, pose_data: Path, tmp_path: Path
) -> None:
    result = loose_model
    m = result.metrics
    data = PoseDataset.open(pose_data)
    fine_test = [i for i in data.splits["test"] if data.draw[int(i[1:])] == 1]
    assert result.model.outputs == 6 and result.registry_name == "LED-pose"
    assert m["gate_draw"] == "fine" and m["gate_views"] == len(fine_test) > 0
    assert m["epochs"] == 2 and m["train_samples"] == len(data.splits["train"])
    for key in ("test_lateral_rmse_mm", "test_depth_rmse_mm", "test_rz_rmse_deg",
                "test_rotation_rmse_deg", "val_lateral_rmse_mm"):  # fmt: skip
        assert math.isfinite(m[key]) and m[key] > 0
    # the figures are those of the trained net on the fine draw's test views
    idx = data.indices(fine_test)
    with torch.inference_mode():
        pred = result.deploy_module()(torch.from_numpy(data.images(idx))).numpy()
    assert pose_figures(pred, data.labels[idx])["lateral_rmse_mm"] == pytest.approx(
        m["test_lateral_rmse_mm"], rel=1e-4
    )

    registry = Registry(tmp_path / "zoo")
    row = registry.publish(result)
    assert (row.ref, row.task, row.aliases) == ("LED-pose/1", "pose", ("candidate",))
    assert row.test_rmse_mm == pytest.approx(m["test_lateral_rmse_mm"])
    assert registry.verify() == []
    onnx = registry.load_pose("LED-pose@candidate")
    eager = registry.load_pose("LED-pose/1", form="eager")
    assert isinstance(onnx, PoseRegressor) and onnx.form == "onnx" and eager.form == "eager"
    views = data.images(idx)
    np.testing.assert_allclose(onnx(views), pred, atol=1e-5)
    np.testing.assert_allclose(eager(views), pred, atol=1e-5)
    assert onnx(views[0]).shape == (6,) and onnx.pose(views[0]).shape == (4, 4)
    header = parse_header((tmp_path / "zoo" / "LED-pose" / "1" / "MODEL_CARD.md").read_text())
    assert header["task"] == "pose" and header["test_lateral_rmse_mm"] == pytest.approx(
        m["test_lateral_rmse_mm"]
    )
    # the exported TorchScript form gives the same poses
    out = tmp_path / "pose.pt"
    assert vszoo(["export", "LED-pose/1", "--format", "torchscript", "--out", str(out),
                  "--registry", str(tmp_path / "zoo")]) == 0  # fmt: skip
    from models.export import load_torchscript

    with torch.inference_mode():
        scripted = load_torchscript(out.read_bytes())(torch.from_numpy(views)).numpy()
    np.testing.assert_allclose(scripted, pred, atol=1e-5)
    # a tampered weights file is refused by its hash
    weights = tmp_path / "zoo" / "LED-pose" / "1" / "weights.pt"
    weights.chmod(0o644)
    raw = bytearray(weights.read_bytes())
    raw[-10] ^= 0xFF
    weights.write_bytes(bytes(raw))
    with pytest.raises(IntegrityError, match="sha256"):
        registry.load_pose("LED-pose/1", form="eager")
    assert any("weights.pt" in p for p in registry.verify())


@pytest.mark.slow
def test_gate_decision_from_the_card(
    loose_model: PoseTrainResult, cards: dict[str, Path], tmp_path: Path
) -> None:
    registry = Registry(tmp_path / "zoo")
    assert loose_model.passes_gate and loose_model.metrics["passes_gate_4dof"]
    row = registry.publish(loose_model)
    decision = registry.gate(row.ref)
    assert decision.passed and decision.task == "pose" and decision.dof == 6
    assert decision.threshold_mm == pytest.approx(500.0)
    assert decision.rotation_threshold_deg == pytest.approx(90.0)
    assert registry.promote(row.ref, "deployed").version == 1
    assert isinstance(registry.load_pose("LED-pose"), PoseRegressor)  # LED-pose@deployed
    # the card's gate is re-read: tightened to 0.3 mm / 0.3 deg, the same model fails
    loose = cards["loose"]
    text = loose.read_text()
    try:
        loose.write_text(
            text.replace('gate_translation = "500 mm"', 'gate_translation = "0.3 mm"').replace(
                'gate_rotation = "90 deg"', 'gate_rotation = "0.3 deg"'
            )
        )
        tight = registry.gate(row.ref)
        assert not tight.passed and tight.threshold_mm == pytest.approx(0.3)
        with pytest.raises(GateError, match="fails the pose gate"):
            registry.promote(row.ref, "deployed")
        forced = registry.promote(row.ref, "deployed", force=True, reason="test")
        assert forced.forced
    finally:
        loose.write_text(text)


@pytest.mark.slow
def test_cli_trains_a_pose_dataset_and_gates_it(
    pose_data: Path, cards: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    zoo = tmp_path / "zoo"
    code = vszoo(["train", "--data", str(pose_data), "--card", str(cards["strict"]),
                  "--registry", str(zoo), "--epochs", "1", "--quiet", "--deploy",
                  "--arch-option", "keypoints=4", "--warmup-epochs", "0.5"])  # fmt: skip
    captured = capsys.readouterr()
    # 1 epoch of 160 views is far from 0.3 mm / 0.3 deg: published, not deployed, exit 1
    assert code == 1, captured.err
    assert "LED-pose/1:" in captured.out and "fails the gate 0.3000 mm / 0.3000 deg" in captured.out
    assert "fails the pose gate; not deployed" in captured.err
    rows = Registry(zoo).list_versions()
    assert [(r.ref, r.task, r.passes_gate) for r in rows] == [("LED-pose/1", "pose", False)]
    assert "deployed" not in Registry(zoo).aliases("LED-pose")
    meta = Registry(zoo).metadata("LED-pose/1")
    assert meta["model_config"]["options"]["keypoints"] == 4
    assert meta["training"]["warmup_epochs"] == 0.5


def test_the_cards_pose_training_keys(
    loose_model: PoseTrainResult, pose_data: Path, cards: dict[str, Path]
) -> None:
    """``[eye_in_hand] keypoints`` and ``learning_rate`` train the pose model where nothing
    else is given; an explicit architecture option or rate replaces them."""
    assert loose_model.model_config["options"]["keypoints"] == 32
    assert loose_model.config.learning_rate == pytest.approx(3e-3)
    assert loose_model.config.warmup_epochs == 1
    assert loose_model.model.head[0].in_features == 160 + 2 * 32
    other = train_pose(pose_data, card=cards["loose"], max_epochs=1, progress=False,
                       arch_options={"grid": 2}, learning_rate=1e-3,
                       warmup_epochs=0.5)  # fmt: skip
    assert other.model_config["options"] == {"widths": [32, 48, 64, 96, 160], "grid": 2,
                                             "keypoints": 0}  # fmt: skip
    assert other.config.learning_rate == pytest.approx(1e-3)
    assert other.config.warmup_epochs == 0.5 and other.history[0]["learning_rate"] < 1e-3


# --- the other task: one line, exit 2, nothing written ----------------------------------------
@pytest.mark.slow
def test_a_model_of_the_other_task_is_refused(
    loose_model: PoseTrainResult,
    trained: TrainResult,
    synth_root: Path,
    pose_data: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from plant.cell.servo_model import load_servo
    from plant.errors import ServoModelError

    zoo = tmp_path / "zoo"
    registry = Registry(zoo)
    registry.publish(loose_model)  # LED-pose/1
    registry.publish(trained)  # LED/1, in-plane
    with pytest.raises(TaskError, match="LED-pose/1 is a pose model"):
        registry.load("LED-pose/1")
    with pytest.raises(TaskError, match="LED/1 is an in-plane regressor"):
        registry.load_pose("LED/1")
    with pytest.raises(ServoModelError, match="is a pose model"):
        load_servo("LED-pose@candidate", zoo)
    with pytest.raises(TaskError, match="gives \\(c0tc, thetau\\), no in-plane error"):
        registry.load_pose("LED-pose/1").in_plane_error(np.zeros((1, RES, RES, 3), np.uint8))
    before = _tree(zoo)
    data_before = _tree(pose_data)
    r = str(zoo)
    cases = [
        (["eval", "LED-pose/1", "--data", str(synth_root), "--registry", r], "is a pose model"),
        (["eval", "LED/1", "--data", str(pose_data), "--registry", r], "is an in-plane regressor"),
        (["train", "--data", str(pose_data), "--registry", r, "--refresh"], "do not apply"),
        (["train", "--data", str(synth_root), "--registry", r, "--beta", "3"], "pose dataset only"),
        (["train", "--data", str(pose_data), "--registry", r, "--arch-option", "zoom=2"],
         "unknown option 'zoom'"),
    ]  # fmt: skip
    for argv, message in cases:
        assert vszoo(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err and "Traceback" not in err, err
    assert _tree(zoo) == before and _tree(pose_data) == data_before
    assert [r.ref for r in registry.list_versions()] == ["LED/1", "LED-pose/1"]
