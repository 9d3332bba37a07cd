"""The dataset format through the public API: round trip, refusals, snapshots, recovery."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.vsdata._fixtures import insertion_arrays, make_info, tree, write_dataset
from vsdata import (
    FORMAT_NAME,
    Dataset,
    DatasetError,
    DatasetInfo,
    DatasetWriter,
    InsertionExistsError,
    SchemaError,
    error_from_offsets,
    labels_from_error,
)


def test_round_trip(tmp_path: Path) -> None:
    info = make_info()
    arrays = [insertion_arrays(info, 12, seed=s) for s in range(3)]
    with DatasetWriter.create(tmp_path / "ds", info) as writer:
        for k, a in enumerate(arrays):
            writer.add_insertion(
                f"b{2 - k}",  # written out of order: ids, not positions, are the keys
                crops=a["crops"],
                offsets=a["offsets"],
                success_tcp=np.array([0.1, 0.02, 0.003]),
                attempts=7 + k,
                source={"seed": k, "bag": None},
                extras={"true_hole": np.array([0.1, 0.02, 0.0])},
            )
    ds = Dataset.open(tmp_path / "ds")
    assert ds.info == info
    assert ds.insertion_ids == ["b0", "b1", "b2"]
    assert ds.num_samples() == 36 and len(ds) == 3
    for k, a in enumerate(arrays):
        ins = ds.insertion(f"b{2 - k}")
        assert isinstance(ins.crops, np.memmap) and not ins.crops.flags.writeable
        np.testing.assert_array_equal(ins.crops, a["crops"])
        np.testing.assert_array_equal(ins.offsets, a["offsets"])
        assert ins.crops.dtype == np.uint8 and ins.offsets.dtype == np.float64
        assert ins.labels.dtype == np.float32 and ins.labels.shape == (12, 2)
        want = labels_from_error(
            error_from_offsets(a["offsets"], info.l), info.U, info.f, info.z, info.resolution
        )
        np.testing.assert_allclose(ins.labels, want, rtol=1e-6, atol=1e-7)
        assert ins.attempts == 7 + k and ins.source == {"seed": k, "bag": None}
        np.testing.assert_array_equal(ins.success_tcp, [0.1, 0.02, 0.003])
        np.testing.assert_array_equal(ins.extras["true_hole"], [0.1, 0.02, 0.0])
    assert ds.verify() == []
    meta = json.loads((tmp_path / "ds" / "info.json").read_text())
    assert meta["format"] == FORMAT_NAME and meta["version"].count(".") == 2
    assert meta["arrays"]["crops"]["shape"] == ["N", 2, 16, 16, 3]
    assert "y_j = (e . u_j) f_j / (r z_j)" in meta["label_definition"]
    np.testing.assert_allclose(meta["derived"]["U"], info.U)


def test_arrays_open_with_plain_numpy(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "ds", insertions=1, samples=5)
    crops = np.load(root / "insertions" / "ins000" / "crops.npy", mmap_mode="r")
    assert crops.shape == (5, 2, 16, 16, 3) and isinstance(crops, np.memmap)


def test_given_labels_are_stored(tmp_path: Path) -> None:
    info = make_info()
    a = insertion_arrays(info, 4, seed=0)
    labels = np.arange(8, dtype=np.float32).reshape(4, 2)
    with DatasetWriter.create(tmp_path / "ds", info) as writer:
        writer.add_insertion(
            "x",
            crops=a["crops"],
            offsets=a["offsets"],
            success_tcp=np.zeros(3),
            attempts=1,
            source={},
            labels=labels,
        )
    ds = Dataset.open(tmp_path / "ds")
    np.testing.assert_array_equal(ds.insertion("x").labels, labels)
    assert ds.verify() == []


def test_fingerprint_identifies_content(tmp_path: Path) -> None:
    a = Dataset.open(write_dataset(tmp_path / "a", insertions=2))
    b = Dataset.open(write_dataset(tmp_path / "b", insertions=2))
    assert a.fingerprint() == b.fingerprint()
    with DatasetWriter.open(tmp_path / "b") as writer:
        writer.set_splits({"train": ["ins000"], "val": ["ins001"]})
    b.refresh()
    assert a.fingerprint() != b.fingerprint()


def _good(info: DatasetInfo) -> dict[str, object]:
    a = insertion_arrays(info, 6, seed=9)
    return {
        "crops": a["crops"],
        "offsets": a["offsets"],
        "success_tcp": np.zeros(3),
        "attempts": 2,
        "source": {"seed": 9},
    }


def _nan_row(o: np.ndarray) -> np.ndarray:
    o = o.copy()
    o[3, 1] = np.nan
    return o


def _inf_row(o: np.ndarray) -> np.ndarray:
    o = o.copy()
    o[0, 0] = np.inf
    return o


BAD = {
    "nan offsets": (
        {"offsets": _nan_row},
        SchemaError,
        "offsets: NaN or inf in 1 rows (first: row 3)",
    ),
    "inf offsets": ({"offsets": _inf_row}, SchemaError, "offsets: NaN or inf"),
    "float32 offsets": (
        {"offsets": lambda o: o.astype(np.float32)},
        SchemaError,
        "expected float64",
    ),
    "offsets rows": (
        {"offsets": lambda o: o[:5]},
        SchemaError,
        "offsets: shape (5, 3), expected (6, 3)",
    ),
    "crops dtype": ({"crops": lambda c: c.astype(np.float32)}, SchemaError, "crops: got float32"),
    "crops size": (
        {"crops": lambda c: c[:, :, :8, :8]},
        SchemaError,
        "expected (N>=1, 2, 16, 16, 3)",
    ),
    "camera count": (
        {"crops": lambda c: c[:, :1]},
        SchemaError,
        "crops: 1 cameras, the dataset has 2",
    ),
    "no samples": ({"crops": lambda c: c[:0]}, SchemaError, "crops: shape (0,"),
    "labels shape": (
        {"labels": lambda _: np.zeros((6, 3), np.float32)},
        SchemaError,
        "labels: shape",
    ),
    "labels dtype": ({"labels": lambda _: np.zeros((6, 2))}, SchemaError, "labels: got float64"),
    "labels nan": ({"labels": lambda _: np.full((6, 2), np.nan, np.float32)}, SchemaError, "NaN"),
    "tcp": ({"success_tcp": lambda _: np.array([0.0, np.nan, 0.0])}, SchemaError, "success_tcp"),
    "attempts": ({"attempts": lambda _: -1}, SchemaError, "attempts: expected an integer >= 0"),
    "source": ({"source": lambda _: {"x": object()}}, SchemaError, "source: not JSON-serialisable"),
    "extras nan": ({"extras": lambda _: {"true_hole": np.array([np.nan])}}, SchemaError, "extras"),
    "extras name": (
        {"extras": lambda _: {"../x": np.zeros(1)}},
        SchemaError,
        "must be an identifier",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_refuses_bad_input_and_writes_nothing(tmp_path: Path, case: str) -> None:
    root = write_dataset(tmp_path / "ds", insertions=1)
    info = Dataset.open(root).info
    before = tree(root)
    changes, error, message = BAD[case]
    kwargs = _good(info)
    for key, change in changes.items():
        kwargs[key] = change(kwargs.get(key))  # type: ignore[operator]
    with DatasetWriter.open(root) as writer, pytest.raises(error) as exc:
        writer.add_insertion("new", **kwargs)  # type: ignore[arg-type]
    assert message in str(exc.value) and "'new'" in str(exc.value)
    assert tree(root) == before
    assert Dataset.open(root).insertion_ids == ["ins000"]


def test_refuses_duplicate_and_bad_ids(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "ds", insertions=1)
    info = Dataset.open(root).info
    before = tree(root)
    with DatasetWriter.open(root) as writer:
        with pytest.raises(InsertionExistsError, match=r"'ins000': already in .*never overwritten"):
            writer.add_insertion("ins000", **_good(info))  # type: ignore[arg-type]
        for bad in ("", "a/b", "../up", ".hidden", "x" * 200):
            with pytest.raises(SchemaError, match="insertion id"):
                writer.add_insertion(bad, **_good(info))  # type: ignore[arg-type]
    assert tree(root) == before


def test_create_refuses_existing_dataset_or_files(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "ds", insertions=1)
    before = tree(root)
    with pytest.raises(DatasetError, match="exists and is not an empty directory"):
        DatasetWriter.create(root, make_info())
    assert tree(root) == before
    (tmp_path / "empty").mkdir()
    DatasetWriter.create(tmp_path / "empty", make_info()).close()  # an empty dir is fine


def test_one_writer_at_a_time(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "ds", insertions=1)
    with DatasetWriter.open(root), pytest.raises(DatasetError, match="another writer"):
        DatasetWriter.open(root)
    DatasetWriter.open(root).close()  # released


def test_info_validation() -> None:
    good = make_info()
    kw = {
        "component": "LED",
        "cameras": good.cameras,
        "l": good.l,
        "h": good.h,
        "resolution": 16,
        "crop_side": 0.008,
        "source": "test",
    }
    for change, message in [
        ({"l": np.array([0.0, 0.0, -2.0])}, "info.l: must be a unit vector"),
        ({"h": np.array([0.0, np.nan, 0.0])}, "info.h: contains NaN"),
        ({"resolution": 0}, "info.resolution: must be positive"),
        ({"resolution": 16.0}, "info.resolution: expected an integer"),
        ({"crop_side": -1.0}, "info.crop_side: must be positive"),
        ({"cameras": ()}, "info.cameras"),
        ({"cameras": (good.cameras[0], good.cameras[0])}, "camera names must be unique"),
        (
            {"l": np.array([0.0, 0.0, 1.0]), "h": good.cameras[0].position - [0, 0, 0.1]},
            "info.cameras",
        ),
        ({"component": ""}, "info.component"),
        ({"extra": {"x": float("nan")}}, "info.extra"),
    ]:
        with pytest.raises(SchemaError, match=message.replace("(", r"\(")):
            DatasetInfo(**{**kw, **change})  # type: ignore[arg-type]
    assert DatasetInfo(**kw) == DatasetInfo(**kw)  # type: ignore[arg-type]


def test_open_refuses_non_datasets(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no such dataset directory"):
        Dataset.open(tmp_path / "missing")
    (tmp_path / "plain").mkdir()
    with pytest.raises(DatasetError, match="not a pegvs dataset"):
        Dataset.open(tmp_path / "plain")
    root = write_dataset(tmp_path / "ds", insertions=1)
    info = json.loads((root / "info.json").read_text())
    info["version"] = "2.0.0"
    (root / "info.json").write_text(json.dumps(info))
    with pytest.raises(DatasetError, match=r"format version 2\.0\.0 is not readable"):
        Dataset.open(root)


def test_reader_snapshot_and_refresh(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "ds", insertions=2)
    reader = Dataset.open(root)
    fingerprint = reader.fingerprint()
    info = reader.info
    with DatasetWriter.open(root) as writer:
        writer.add_insertion("ins900", **_good(info))  # type: ignore[arg-type]
    assert reader.insertion_ids == ["ins000", "ins001"]  # the snapshot holds
    assert reader.fingerprint() == fingerprint
    with pytest.raises(DatasetError, match="no insertion 'ins900' in this snapshot"):
        reader.insertion("ins900")
    reader.refresh()
    assert reader.insertion_ids == ["ins000", "ins001", "ins900"]
    assert reader.insertion("ins900").num_samples == 6


def test_interrupted_commit_is_invisible_then_adopted(tmp_path: Path) -> None:
    """The state a kill between the group's rename and the index update leaves behind."""
    root = write_dataset(tmp_path / "ds", insertions=1)
    manifest_before = (root / "manifest.json").read_bytes()
    with DatasetWriter.open(root) as writer:
        writer.add_insertion("late", **_good(writer.info))  # type: ignore[arg-type]
    (root / "manifest.json").write_bytes(manifest_before)  # the index never got "late"
    (root / ".tmp" / "half.123.abcd").mkdir()  # and a group in flight
    (root / ".tmp" / "half.123.abcd" / "crops.npy").write_bytes(b"\x93NUMPY partial")
    ds = Dataset.open(root)
    assert ds.insertion_ids == ["ins000"] and ds.verify() == []
    with DatasetWriter.open(root) as writer:
        assert writer.recovered == ["late"]
    assert not any((root / ".tmp").iterdir())
    ds.refresh()
    assert ds.insertion_ids == ["ins000", "late"] and ds.verify() == []


def test_splits_are_stored_and_checked(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "ds", insertions=4)
    with DatasetWriter.open(root) as writer:
        writer.set_splits({"train": ["ins000", "ins001", "ins002"], "val": ["ins003"]})
        before = tree(root)
        with pytest.raises(
            DatasetError, match="'ins001' also in split 'train'; splits are disjoint"
        ):
            writer.set_splits({"train": ["ins000", "ins001"], "val": ["ins001"]})
        with pytest.raises(DatasetError, match="unknown insertion id 'nope'"):
            writer.set_splits({"train": ["nope"]})
        assert tree(root) == before
    ds = Dataset.open(root)
    assert ds.splits == {"train": ["ins000", "ins001", "ins002"], "val": ["ins003"]}
    assert ds.split("val") == ["ins003"]
    with pytest.raises(DatasetError, match="no split 'test'"):
        ds.split("test")


def test_write_failure_keeps_nothing(tmp_path: Path) -> None:
    """A write that fails at the OS level (here: a file-size limit) leaves the dataset as it was."""
    import subprocess
    import sys
    import textwrap

    root = write_dataset(tmp_path / "ds", insertions=1)
    before = tree(root)
    child = textwrap.dedent(
        f"""
        import resource, signal, numpy as np
        from vsdata import DatasetWriter, DatasetError
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000))
        with DatasetWriter.open({str(root)!r}) as w:
            try:
                w.add_insertion("big", crops=np.zeros((200, 2, 16, 16, 3), np.uint8),
                                offsets=np.zeros((200, 3)), success_tcp=np.zeros(3),
                                attempts=1, source={{}})
            except DatasetError as exc:
                print(exc)
        """
    )
    proc = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "insertion 'big': cannot write into" in proc.stdout
    assert "nothing of it was kept" in proc.stdout
    assert tree(root) == before
    assert Dataset.open(root).verify() == []
