"""``vsdata inspect`` and ``vsdata montage`` and the CLI's handling of bad usage."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.vsdata._fixtures import assert_clean_error, run_cli, tree, write_dataset
from vsdata import Dataset, DatasetWriter


@pytest.fixture
def root(tmp_path: Path) -> Path:
    path = write_dataset(tmp_path / "ds", insertions=5, samples=6)
    with DatasetWriter.open(path) as writer:
        writer.set_splits({"train": ["ins000", "ins001", "ins002"], "val": ["ins003"]})
    return path


def test_inspect_text(root: Path) -> None:
    proc = run_cli("inspect", root)
    assert proc.returncode == 0, proc.stderr
    text = proc.stdout
    assert "component   LED" in text
    assert "cameras     2" in text and "cam0" in text and "cam1" in text
    assert "insertions  5, samples 30 (per insertion: min 6, mean 6.0, max 6)" in text
    assert "ins004:6" in text
    assert "splits      train 3 (18 samples), val 1 (6 samples); unassigned 1" in text
    assert "|in-plane|" in text and "along l" in text and "labels y" in text
    assert any(ch in text for ch in "▁▂▃▄▅▆▇█")  # the text histograms
    assert "disk " in text and " kB" in text


def test_inspect_json_is_stdout_only_and_consistent(root: Path) -> None:
    proc = run_cli("inspect", root, "--json")
    assert proc.returncode == 0 and proc.stderr == ""
    s = json.loads(proc.stdout)
    ds = Dataset.open(root)
    assert s["component"] == "LED" and s["insertions"] == 5 and s["samples"] == 30
    assert s["fingerprint"] == ds.fingerprint()
    assert s["splits"] == {
        "train": {"insertions": 3, "samples": 18},
        "val": {"insertions": 1, "samples": 6},
    }
    offsets = np.concatenate([ds.insertion(i).offsets for i in ds.insertion_ids])
    in_plane = np.linalg.norm(offsets[:, :2], axis=1) * 1e3
    st = s["offsets_mm"]["in_plane"]
    assert st["min"] == pytest.approx(in_plane.min()) and st["max"] == pytest.approx(in_plane.max())
    assert st["mean"] == pytest.approx(in_plane.mean()) and sum(st["histogram"]["counts"]) == 30
    y0 = np.concatenate([ds.insertion(i).labels[:, 0] for i in ds.insertion_ids])
    assert s["labels"]["cam0"]["mean"] == pytest.approx(y0.astype(np.float64).mean())
    assert s["disk_bytes"] > 30 * 2 * 16 * 16 * 3
    assert [c["name"] for c in s["cameras"]] == ["cam0", "cam1"]


def test_montage(tmp_path: Path, root: Path) -> None:
    out = tmp_path / "grid.png"
    proc = run_cli("montage", root, "--out", out, "--samples", "4", "--tile", "96", "--json")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    image = cv2.imread(str(out))
    assert image.shape == (40 + 4 * 96, 320, 3)  # 2 x 96 px tiles, widened for the legend
    assert len(result["samples"]) == 4 and result["cameras"] == ["cam0", "cam1"]
    # red (l), white (q.u) and black (u) arrows are drawn on the random-noise crops
    tile = image[40:136, 0:96].astype(int)
    red = (tile[:, :, 2] > 200) & (tile[:, :, 1] < 50) & (tile[:, :, 0] < 50)
    assert red.sum() > 10
    again = tmp_path / "again.png"
    run_cli("montage", root, "--out", again, "--samples", "4", "--tile", "96")
    assert again.read_bytes() == out.read_bytes()  # seeded: the same samples, the same picture
    proc = run_cli("montage", root, "--out", tmp_path / "one.png", "--insertion", "ins002")
    assert proc.returncode == 0, proc.stderr


def test_montage_bad_input_writes_nothing(tmp_path: Path, root: Path) -> None:
    before = tree(tmp_path)
    assert_clean_error(run_cli("montage", root, "--out", tmp_path / "x.jpg"), "must end in .png")
    assert_clean_error(
        run_cli("montage", root, "--out", tmp_path / "no" / "x.png"), "no such directory"
    )
    assert_clean_error(
        run_cli("montage", root, "--out", tmp_path / "x.png", "--insertion", "zzz"),
        "no insertion 'zzz'",
    )
    assert_clean_error(
        run_cli("montage", root, "--out", tmp_path / "x.png", "--samples", "0"), "positive"
    )
    assert tree(tmp_path) == before


@pytest.mark.parametrize(
    "args,needle",
    [
        (["inspect", "/nonexistent/ds"], "no such dataset directory"),
        (["inspect"], "the following arguments are required: DIR"),
        (["frobnicate"], "invalid choice: 'frobnicate'"),
        (["verify", "/nonexistent/ds"], "no such dataset directory"),
        (["montage", "/nonexistent/ds", "--out", "/tmp/x.png"], "no such dataset directory"),
        (["split", "/nonexistent/ds", "--val", "0.2"], "no such dataset directory"),
    ],
)
def test_bad_usage_is_one_line(args: list[str], needle: str) -> None:
    assert_clean_error(run_cli(*args), needle)


def test_not_a_dataset(tmp_path: Path) -> None:
    (tmp_path / "folder").mkdir()
    assert_clean_error(run_cli("inspect", tmp_path / "folder"), "not a pegvs dataset")


def test_no_command_and_help() -> None:
    assert_clean_error(run_cli(), "a command is required (build, inspect, verify, split, montage")
    proc = run_cli("--help")
    assert proc.returncode == 0
    for command in ("build", "inspect", "verify", "split", "montage"):
        assert command in proc.stdout
