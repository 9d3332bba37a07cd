"""The pose task of the dataset format: views by homography, the writer, reader and verify,
and the in-plane datasets of format 1.0.0 (written by the code before the pose task) that
must still read and verify."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.vsdata._fixtures import REPO, insertion_arrays, make_info
from vsdata import Dataset, DatasetWriter, verify_dataset
from vsdata._pose_info import PoseInfo, reference_camera
from vsdata._pose_store import PoseDataset, PoseDatasetWriter, view_id
from vsdata.errors import DatasetError, PoseError, SchemaError
from vsdata.pose import intrinsics, pose_from_vector, pose_vector
from vsdata.single_image import ViewSynth, draw_poses, paper_draws, poses_from_vectors

SIDE = 96
K0 = intrinsics(SIDE, SIDE, math.radians(60))
PRE_POSE_COMMIT = "629c8d6"  # the last commit before the pose task (format 1.0.0)


def _reference() -> np.ndarray:
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (SIDE // 8, SIDE // 8, 3), dtype=np.uint8)
    return np.kron(img, np.ones((8, 8, 1), np.uint8))


def _info(r: int = 32) -> PoseInfo:
    cam = reference_camera(K0, SIDE, SIDE, np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.2])
    draws = tuple(d.to_dict() for d in paper_draws(22, 0.2))
    return PoseInfo("LED", cam, np.array([0.0, 0.0, 1.0]), 0.2, r, "test", draws)


def test_paper_draws_scale_with_the_working_distance() -> None:
    coarse, fine = paper_draws(11000, 0.3)
    assert (coarse.count, fine.count) == (10000, 1000)
    assert coarse.sigma[:3] == pytest.approx((0.015,) * 3)
    assert coarse.sigma[3:] == pytest.approx(tuple(math.radians(a) for a in (10, 10, 20)))
    assert fine.sigma == pytest.approx(tuple(s / 10 for s in coarse.sigma))
    poses = draw_poses(coarse, np.random.default_rng(1))
    spread = np.std([pose_vector(T) for T in poses], axis=0)
    np.testing.assert_allclose(spread, coarse.sigma, rtol=0.05)


def test_identity_view_is_the_reference_downsampled() -> None:
    synth = ViewSynth(_reference(), K0, [0, 0, 1], 0.2, 48)
    view = synth.view(np.eye(4)).astype(int)
    want = _reference().reshape(48, 2, 48, 2, 3).mean(axis=(1, 3))
    assert np.abs(view - want).max() <= 1


def test_a_translated_view_is_shifted_by_f_t_over_d() -> None:
    # t to the right at 0.2 m: the scene moves left by f t / d px (here 4 px)
    synth = ViewSynth(_reference(), K0, [0, 0, 1], 0.2, SIDE // 2)
    f = K0[0, 0] / 2  # the view's focal length
    k = 4
    view = synth.view(pose_from_vector([k * 0.2 / f, 0, 0, 0, 0, 0])).astype(int)
    base = synth.view(np.eye(4)).astype(int)
    assert np.abs(view[:, : -k - 1] - base[:, k:-1]).mean() < 1.0
    assert np.abs(view[:, : -k - 1] - base[:, k - 1 : -2]).mean() > 10.0


def test_nan_poses_and_planes_behind_are_refused() -> None:
    with pytest.raises(PoseError, match="NaN"):
        poses_from_vectors([[0, 0, 0, 0, 0, 0], [0, math.nan, 0, 0, 0, 0]])
    synth = ViewSynth(_reference(), K0, [0, 0, 1], 0.2, 32)
    with pytest.raises(PoseError, match="pose 1"):
        synth.views([np.eye(4), pose_from_vector([0, 0, 0.3, 0, 0, 0])])
    with pytest.raises(PoseError, match="in front"):
        _info().__class__(**{**_info().__dict__, "d": -0.2})


def test_write_read_verify_and_detect_damage(tmp_path: Path) -> None:
    info = _info()
    synth = ViewSynth(_reference(), K0, info.n, info.d, info.resolution)
    poses = np.concatenate([draw_poses(d, np.random.default_rng(2)) for d in paper_draws(22, 0.2)])
    draw = np.array([0] * 20 + [1] * 2, np.uint8)
    with PoseDatasetWriter.create(tmp_path / "D", info, _reference()) as writer:
        assert writer.add_shard(synth.views(poses[:15]), poses[:15], draw[:15])[0] == "v00000"
        assert writer.add_shard(synth.views(poses[15:]), poses[15:], draw[15:])[-1] == "v00021"
        writer.set_splits({"val": [view_id(3), view_id(21)], "train": [view_id(0)]})
    ds = PoseDataset.open(tmp_path / "D")
    assert len(ds) == 22 and ds.splits["val"] == ["v00003", "v00021"]
    np.testing.assert_allclose(ds.labels[7], pose_vector(poses[7]), atol=1e-6)
    np.testing.assert_array_equal(ds.images([16]), synth.views(poses[16:17]))
    np.testing.assert_array_equal(ds.reference, _reference())
    assert verify_dataset(tmp_path / "D") == []
    with pytest.raises(DatasetError, match="pose"):
        Dataset.open(tmp_path / "D")  # not an in-plane dataset
    labels = tmp_path / "D" / "views" / "s0001" / "labels.npy"
    arr = np.load(labels)
    arr[0, 0] += 0.01
    np.save(labels, arr)
    problems = verify_dataset(tmp_path / "D")
    assert any("s0001/labels.npy: sha256 mismatch" in p for p in problems)


def test_bad_reference_and_shards_write_nothing(tmp_path: Path) -> None:
    with pytest.raises(SchemaError, match="reference image"):
        PoseDatasetWriter.create(tmp_path / "D", _info(), _reference()[:, :80])
    assert not (tmp_path / "D").exists()
    with PoseDatasetWriter.create(tmp_path / "E", _info(), _reference()) as writer:
        bad = np.stack([np.eye(4), np.full((4, 4), np.nan)])
        with pytest.raises(SchemaError, match="poses"):
            writer.add_shard(np.zeros((2, 32, 32, 3), np.uint8), bad, np.zeros(2, np.uint8))
    assert not any((tmp_path / "E" / "views").iterdir())


def _old_code(tmp_path: Path) -> Path:
    if shutil.which("git") is None:
        pytest.skip("git is needed to fetch the pre-pose-task code")
    dest = tmp_path / "old"
    dest.mkdir()
    archive = subprocess.run(
        ["git", "-C", str(REPO), "archive", PRE_POSE_COMMIT, "vsdata"],
        capture_output=True,
        check=False,
    )
    if archive.returncode != 0:
        pytest.skip(f"commit {PRE_POSE_COMMIT} is not in this checkout")
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive.stdout, check=True)
    return dest


def test_in_plane_datasets_of_format_1_0_0_still_read_and_verify(tmp_path: Path) -> None:
    old = _old_code(tmp_path)
    script = (
        "import sys, numpy as np; sys.path.insert(0, sys.argv[1]);"
        "import vsdata; assert vsdata.FORMAT_VERSION == '1.0.0';"
        "from tests.vsdata._fixtures import make_info, insertion_arrays;"
        "info = make_info(); w = vsdata.DatasetWriter.create(sys.argv[2], info);"
        "a = insertion_arrays(info, 5, 0);"
        "w.add_insertion('i0', success_tcp=np.zeros(3), attempts=1, source={}, **a);"
        "w.set_splits({'train': ['i0']}); w.close()"
    )
    subprocess.run(
        [sys.executable, "-c", script, str(old), str(tmp_path / "D")],
        check=True,
        cwd=REPO,
    )
    assert json.loads((tmp_path / "D" / "info.json").read_text())["version"] == "1.0.0"
    ds = Dataset.open(tmp_path / "D")
    assert ds.insertion_ids == ["i0"] and ds.insertion("i0").num_samples == 5
    assert verify_dataset(tmp_path / "D") == []
    # and today's writer appends to it
    with DatasetWriter.open(tmp_path / "D") as writer:
        writer.add_insertion(
            "i1",
            success_tcp=np.zeros(3),
            attempts=1,
            source={},
            **insertion_arrays(make_info(), 3, 1),
        )
    assert verify_dataset(tmp_path / "D") == []
