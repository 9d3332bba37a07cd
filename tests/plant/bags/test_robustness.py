"""Bad bags: each problem is one clear message naming what is missing, and no dataset is left."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from plant.bags import BagWriter, build_dataset
from plant.errors import BagError
from tests.plant.bags.synthetic import SyntheticRun, rename_topics, synthetic_run, write_bag
from vsdata import load_card
from vsdata.errors import SourceError

FORMATS = ("ros2-mcap", "ros2-sqlite3", "ros1")


@pytest.fixture(scope="module")
def run() -> SyntheticRun:
    return synthetic_run(load_card("LED"), insertions=2, samples=2, seed=5, image_size=64)


def name(fmt: str) -> str:
    return "run.bag" if fmt == "ros1" else "run"


def storage_file(bag: Path) -> Path:
    if bag.is_file():
        return bag
    return next(p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))


def assert_refused(bag: Path, card: object, tmp_path: Path, match: str) -> None:
    out = tmp_path / "ds"
    with pytest.raises((BagError, SourceError), match=match):
        build_dataset(bag, out, card)  # type: ignore[arg-type]
    assert not out.exists(), "a refused build must leave no dataset"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("fraction", [0.02, 0.5, 0.97])
def test_truncated_bag(run: SyntheticRun, tmp_path: Path, fmt: str, fraction: float) -> None:
    bag = write_bag(run, tmp_path / name(fmt), fmt)
    f = storage_file(bag)
    with f.open("r+b") as fh:
        fh.truncate(int(f.stat().st_size * fraction))
    assert_refused(bag, run.card, tmp_path, f"bag {bag}.*(truncated|corrupted)")


@pytest.mark.parametrize("fmt", FORMATS)
def test_corrupted_bag(run: SyntheticRun, tmp_path: Path, fmt: str) -> None:
    bag = write_bag(run, tmp_path / name(fmt), fmt)
    f = storage_file(bag)
    data = bytearray(f.read_bytes())
    data[8:4096] = bytes((i * 37 + 11) % 256 for i in range(4088))  # headers and first records
    f.write_bytes(bytes(data))
    assert_refused(bag, run.card, tmp_path, f"bag {bag}.*(truncated|corrupted)")


def test_ros2_bag_without_metadata(run: SyntheticRun, tmp_path: Path) -> None:
    bag = write_bag(run, tmp_path / "run", "ros2-sqlite3")
    (bag / "metadata.yaml").unlink()
    assert_refused(bag, run.card, tmp_path, "metadata.yaml, which is missing")


def test_absent_bag(run: SyntheticRun, tmp_path: Path) -> None:
    assert_refused(tmp_path / "nothing", run.card, tmp_path, "no such file or directory")


@pytest.mark.parametrize(
    ("drop", "match"),
    [
        ("pose", r"no topic /pegvs/tcp/pose \(TCP poses\)"),
        ("tf", r"no topic /tf_static \(camera extrinsics\)"),
        ("images", r"no topic /pegvs/cam0/camera_info \(calibration of camera 'cam0'\)"),
        ("hole", "no nominal hole: no topic /pegvs/hole"),
    ],
)
def test_missing_topic(run: SyntheticRun, tmp_path: Path, drop: str, match: str) -> None:
    bag = write_bag(run, tmp_path / "run", "ros2-mcap", drop=(drop,))
    assert_refused(bag, run.card, tmp_path, match)


def test_missing_image_topic(run: SyntheticRun, tmp_path: Path) -> None:
    bag = write_bag(run, tmp_path / "ours", "ros2-mcap")
    bag = rename_topics(bag, tmp_path / "run", {"/pegvs/cam1/image_raw": "/somewhere/else"})
    shutil.rmtree(tmp_path / "ours")
    assert_refused(
        bag,
        run.card,
        tmp_path,
        r"no image topic for camera 'cam1' \(looked for /pegvs/cam1/image_raw or "
        r"/pegvs/cam1/image_raw/compressed\)",
    )


def test_missing_event_topic(run: SyntheticRun, tmp_path: Path) -> None:
    bag = tmp_path / "run"
    with BagWriter(bag, "ros2-mcap") as w:
        w.set_cameras(0, run.cameras)
        w.write_pose(0, run.h)
    assert_refused(bag, run.card, tmp_path, r"no topic /pegvs/events \(insertion events\)")


def test_images_without_a_matching_pose(run: SyntheticRun, tmp_path: Path) -> None:
    bag = write_bag(run, tmp_path / "run", "ros2-sqlite3", pose_shift_ns=15_000_000)
    assert_refused(
        bag,
        run.card,
        tmp_path,
        r"sample 0: the image of camera 'cam0' at .* has no matching TCP pose on /pegvs/tcp/pose "
        r"within 5 ms \(nearest is 15.000 ms away\)",
    )


@pytest.mark.parametrize("fmt", ["ros2-mcap", "ros1"])
def test_unknown_image_encoding(run: SyntheticRun, tmp_path: Path, fmt: str) -> None:
    bag = write_bag(run, tmp_path / name(fmt), fmt, encoding="bayer_rggb8")
    assert_refused(bag, run.card, tmp_path, "unknown image encoding 'bayer_rggb8'")


def test_sample_without_its_end(run: SyntheticRun, tmp_path: Path) -> None:
    bag = write_bag(run, tmp_path / "run", "ros2-mcap", cut_last_sample=True)
    assert_refused(
        bag, run.card, tmp_path, r"insertion 'ins-001': sample\(s\) 1 have no sample_end"
    )


def test_bag_of_another_component(run: SyntheticRun, tmp_path: Path) -> None:
    bag = write_bag(run, tmp_path / "run", "ros2-mcap")
    assert_refused(
        bag, load_card("PH"), tmp_path, "recorded for component 'LED', not for card 'PH'"
    )


def test_existing_output_is_never_overwritten(run: SyntheticRun, tmp_path: Path) -> None:
    bag = write_bag(run, tmp_path / "run", "ros2-mcap")
    out = tmp_path / "ds"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(SourceError, match="refusing to overwrite"):
        build_dataset(bag, out, run.card)
    assert (out / "keep.txt").read_text() == "mine"


def test_writer_refuses_to_overwrite_and_leaves_nothing_on_error(
    run: SyntheticRun, tmp_path: Path
) -> None:
    bag = write_bag(run, tmp_path / "run", "ros2-mcap")
    with pytest.raises(BagError, match="exists already"):
        BagWriter(bag, "ros2-mcap")
    with pytest.raises(BagError, match=r"ends in \.bag"):
        BagWriter(tmp_path / "x", "ros1")
    with pytest.raises(BagError, match="unknown bag format"):
        BagWriter(tmp_path / "x", "ros3")
    target = tmp_path / "failed"
    with pytest.raises(RuntimeError), BagWriter(target, "ros2-mcap") as w:
        w.set_cameras(0, run.cameras)
        raise RuntimeError("recording interrupted")
    assert not target.exists()
    shutil.rmtree(bag)
    assert sorted(p.name for p in tmp_path.iterdir()) == []
