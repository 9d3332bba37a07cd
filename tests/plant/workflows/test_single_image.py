"""The eye-in-hand reference image and ``vsdata build --source single-image`` (real MuJoCo
rendering): the homography's views against the plant's own renders of the same virtual
cameras, the CLI build, verify and inspect, and bad input (one line, exit 2, nothing
written)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from plant.sim.eye_in_hand import EyeRenderer, reference_tcp
from vsdata._pose_store import PoseDataset
from vsdata.cards import load_card
from vsdata.cli import main
from vsdata.pose import pose_from_vector, pose_vector
from vsdata.single_image import ViewSynth

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def eye() -> EyeRenderer:
    renderer = EyeRenderer(load_card("LED"))
    yield renderer
    renderer.close()


def test_reference_pose_and_board_look(eye: EyeRenderer) -> None:
    card = eye.card
    ref = eye.render(reference_tcp(card))
    assert ref.image.shape == (384, 384, 3)
    np.testing.assert_allclose(ref.camera.position, [0.0, 0.08, 0.2], atol=1e-9)
    np.testing.assert_allclose(ref.n, [0.0, 0.0, 1.0], atol=1e-9)
    assert ref.d == pytest.approx(0.2)
    u, v = ref.camera.project(np.zeros(3))  # the hole: 80 mm towards the image bottom
    assert u == pytest.approx(191.5) and v == pytest.approx(191.5 + ref.camera.fy * 0.4)
    # the board has structure across the whole view: every 48 px tile holds edges
    gray = cv2.cvtColor(ref.image, cv2.COLOR_RGB2GRAY)
    edges = cv2.Canny(gray, 40, 120) > 0
    tiles = edges.reshape(8, 48, 8, 48).mean(axis=(1, 3))
    assert (tiles > 0.005).mean() >= 0.9


@pytest.mark.parametrize(
    "vector",
    [
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.006, -0.004, 0.008, 0.0, 0.0, 0.0],
        [0.005, -0.004, 0.006, 0.05, -0.04, 0.2],
        [-0.01, 0.01, -0.01, -0.12, 0.1, -0.3],
    ],
)
def test_homography_views_match_the_plants_renders(eye: EyeRenderer, vector: list) -> None:
    ref = eye.render(reference_tcp(eye.card))
    synth = ViewSynth(ref.image, ref.camera.K, ref.n, ref.d, 128)
    T = pose_from_vector(vector)
    warped = synth.view(T).astype(float)
    valid = warped.sum(axis=-1) > 0
    assert valid.mean() > 0.5

    def rendered(pose: np.ndarray) -> np.ndarray:
        img = eye.render_at(pose)
        return cv2.resize(img, (128, 128), interpolation=cv2.INTER_AREA).astype(float)

    err = np.abs(warped - rendered(T))[valid].mean()
    off = np.abs(warped - rendered(pose_from_vector(np.add(vector, [1e-3, 0, 0, 0, 0, 0.005]))))
    assert err < 2.5, err
    assert off[valid].mean() > 2.0 * err


def _build(out: Path, *extra: str) -> int:
    return main(["build", "--source", "single-image", "--card", "LED", "--out", str(out),
                 "--quiet", *extra])  # fmt: skip


def test_build_verify_inspect(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "D"
    assert _build(out, "--views", "66", "--shard", "25", "--json") == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["views"] == 66 and [d["count"] for d in summary["draws"]] == [60, 6]
    ds = PoseDataset.open(out)
    assert len(ds) == 66 and len(ds.manifest["shards"]) == 3
    assert ds.info.d == pytest.approx(0.2) and ds.info.resolution == 128
    fine = {f"v{k:05d}" for k in range(60, 66)}
    assert fine & set(ds.splits["val"]) and fine & set(ds.splits["test"])
    assert sorted(v for ids in ds.splits.values() for v in ids) == ds.view_ids
    # labels are (c0tc, thetau) of the stored poses
    poses = np.load(out / "views" / "s0000" / "poses.npy")
    np.testing.assert_allclose(ds.labels[3], pose_vector(poses[3]), atol=1e-6)
    assert main(["verify", str(out), "--quiet"]) == 0
    assert main(["inspect", str(out)]) == 0
    assert "pose dataset of LED" in capsys.readouterr().out
    # the perturbed build: same poses and labels, other pixels
    assert _build(tmp_path / "P", "--views", "66", "--perturb", "glow,noise:5") == 0
    pert = PoseDataset.open(tmp_path / "P")
    np.testing.assert_array_equal(pert.labels, ds.labels)
    assert np.abs(pert.images(range(66)).astype(int) - ds.images(range(66))).mean() > 1.0
    assert pert.info.extra["perturb"]["spec"] == "glow:1,noise:5"


def _png(path: Path, image: np.ndarray) -> Path:
    cv2.imwrite(str(path), image)
    return path


def _bad_inputs(tmp: Path) -> list[tuple[list[str], str]]:
    nan = np.zeros((4, 6))
    nan[2, 1] = math.nan
    np.save(tmp / "nan.npy", nan)
    return [
        (["--reference", str(_png(tmp / "small.png", np.zeros((300, 300, 3), np.uint8)))],
         "300x300 px"),
        (["--reference", str(_png(tmp / "grey.png", np.zeros((384, 384), np.uint8)))],
         "expected 8-bit RGB"),
        (["--reference", str(_png(tmp / "deep.png", np.zeros((384, 384, 3), np.uint16)))],
         "expected 8-bit RGB"),
        (["--reference", str(tmp / "missing.png")], "not a readable image"),
        (["--poses", str(tmp / "nan.npy")], "NaN or inf in 1 rows (first: row 2)"),
        (["--plane", "0,0,-1,0.2"], "not lie in front"),
        (["--plane", "0,0,1,-0.2"], "in front of the camera"),
        (["--views", "40", "--perturb", "sparkle"], "unknown perturbation"),
        (["--views", "40", "--render-views", "--margin", "2"], "not with --reference or --margin"),
    ]  # fmt: skip


def test_bad_input_is_one_line_exit_2_and_nothing_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for k, (extra, message) in enumerate(_bad_inputs(tmp_path)):
        out = tmp_path / f"out{k}"
        assert _build(out, *extra) == 2, extra
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, (extra, err)
        assert not out.exists(), extra
    # a camera whose views would look from beyond the plane
    np.save(tmp_path / "deep.npy", np.array([[0, 0, 0, 0, 0, 0], [0, 0, 0.25, 0, 0, 0]]))
    assert _build(tmp_path / "o", "--poses", str(tmp_path / "deep.npy")) == 2
    assert "pose 1" in capsys.readouterr().err and not (tmp_path / "o").exists()
    # a card without [eye_in_hand]
    code = main(["build", "--source", "single-image", "--card", "PH", "--out",
                 str(tmp_path / "ph")])  # fmt: skip
    assert code == 2 and "no [eye_in_hand]" in capsys.readouterr().err
    assert not (tmp_path / "ph").exists()


def test_in_plane_commands_refuse_a_pose_dataset(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from models.cli import main as vszoo

    out = tmp_path / "D"
    assert _build(out, "--views", "22") == 0
    capsys.readouterr()
    assert main(["split", str(out), "--val", "0.2"]) == 2
    assert "views, not insertions" in capsys.readouterr().err
    # vszoo train trains a pose model on it (tests/models/test_pose_model.py); sweep is in-plane
    code = vszoo(["sweep", "--data", str(out), "--registry", str(tmp_path / "zoo")])
    assert code == 2
    assert "not an in-plane one" in capsys.readouterr().err
    assert not (tmp_path / "zoo").exists() or not any((tmp_path / "zoo").rglob("*.onnx"))


def test_views_rendered_by_the_plant_are_its_eye_views(tmp_path: Path) -> None:
    from plant.cell.pbvs_loop import camera_truth
    from plant.sim.eye_plant import EyePlant

    vectors = np.array([[0.0] * 6, [0.004, -0.003, 0.002, 0.0, 0.0, 0.1]])
    np.save(tmp_path / "p.npy", vectors)
    out = tmp_path / "R"
    assert _build(out, "--poses", str(tmp_path / "p.npy"), "--render-views") == 0
    ds = PoseDataset.open(out)
    assert ds.info.extra["views"] == "rendered by the plant"
    plant = EyePlant(load_card("LED"))
    wTc0 = camera_truth(plant)
    for k, vector in enumerate(vectors):
        tcp = plant.tcp_pose_of_camera(wTc0 @ pose_from_vector(vector))
        plant.place_pose(tcp[:3, 3], tcp[:3, :3])
        np.testing.assert_array_equal(ds.images([k])[0], plant.eye_view())
        np.testing.assert_allclose(ds.labels[k], vector, atol=1e-6)
    # the views differ from the homography's where the scene is not the board's plane
    warped = tmp_path / "W"
    assert _build(warped, "--poses", str(tmp_path / "p.npy")) == 0
    assert not np.array_equal(PoseDataset.open(warped).images([1]), ds.images([1]))
