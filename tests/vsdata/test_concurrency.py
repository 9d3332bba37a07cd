"""A writer in another process: killed with SIGKILL mid-insertion, or appending while we read."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import numpy as np
import pytest

from tests.vsdata._fixtures import REPO, write_dataset
from vsdata import Dataset, DatasetWriter

# The child appends insertions whose crops are all equal to (index % 250) + 1,
# so a reader can tell a whole insertion from a torn one.  Given a pause point, the
# writer of insertion PAUSE_AT announces "paused POINT" when it reaches that point of
# its write and then waits to be killed; the real writer runs throughout (the hooks
# call through to it):
#   array   - crops.npy, the first of the group's files, is in the group's temp dir
#   group   - the group is complete in .tmp, its own manifest written, not yet renamed
#   renamed - the group is renamed into insertions/, the top-level manifest not updated
WRITER = textwrap.dedent(
    """
    import sys, time, numpy as np
    from vsdata import DatasetWriter, _store, _writer
    root, n, samples, r = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    point, pause_at = sys.argv[5], f"w{int(sys.argv[6]):04d}"

    def pause(where):
        print(f"paused {where}", flush=True)
        time.sleep(600)

    save_array, fsync_dir, commit = _writer._save_array, _store.fsync_dir, DatasetWriter._commit

    def save_after(path, array):
        save_array(path, array)
        if point == "array" and path.parent.name.startswith(pause_at + "."):
            pause("array")

    def fsync_before(path):
        complete = path.name.startswith(pause_at + ".") and (path / "manifest.json").exists()
        if point == "group" and complete:
            pause("group")
        fsync_dir(path)

    def commit_before(self, manifest):
        if point == "renamed" and pause_at in manifest["insertions"]:
            pause("renamed")
        commit(self, manifest)

    _writer._save_array, _store.fsync_dir, DatasetWriter._commit = (
        save_after, fsync_before, commit_before
    )
    with DatasetWriter.open(root) as writer:
        info = writer.info
        rng = np.random.default_rng(0)
        for k in range(n):
            crops = np.full((samples, info.n_cameras, r, r, 3), k % 250 + 1, np.uint8)
            print(f"start {k}", flush=True)
            writer.add_insertion(
                f"w{k:04d}", crops=crops, offsets=rng.uniform(-1e-3, 1e-3, (samples, 3)),
                success_tcp=np.zeros(3), attempts=1, source={"k": k},
            )
            print(f"done {k}", flush=True)
    """
)


def _spawn(
    root: Path, n: int, samples: int, r: int, point: str = "none", pause_at: int = -1
) -> subprocess.Popen[str]:
    args = [str(root), str(n), str(samples), str(r), point, str(pause_at)]
    return subprocess.Popen(
        [sys.executable, "-c", WRITER, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
    )


def _check_whole(ds: Dataset) -> None:
    for ident in ds.insertion_ids:
        if not ident.startswith("w"):
            continue
        ins = ds.insertion(ident)
        value = int(ident[1:]) % 250 + 1
        assert ins.crops.min() == ins.crops.max() == value, ident
        assert np.isfinite(ins.labels).all()


@pytest.mark.parametrize("point", ["array", "group", "renamed"])
def test_sigkill_mid_insertion_leaves_a_valid_dataset(tmp_path: Path, point: str) -> None:
    root = write_dataset(tmp_path / "ds", insertions=1, samples=5, r=32)
    proc = _spawn(root, n=10, samples=20, r=32, point=point, pause_at=3)
    watchdog = threading.Timer(120, proc.kill)  # a child that never pauses fails, not hangs
    watchdog.start()
    try:
        assert proc.stdout is not None
        lines = []
        for line in proc.stdout:
            lines.append(line.strip())
            if line.startswith("paused"):
                break
        # the writer is inside insertion 3's write, at the known point, when the kill lands
        assert lines[-2:] == ["start 3", f"paused {point}"], lines
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        watchdog.cancel()
    assert proc.returncode == -signal.SIGKILL

    # what the kill left: part of the insertion in flight, never listed
    in_flight = list((root / ".tmp").iterdir())
    placed = root / "insertions" / "w0003"
    if point == "renamed":
        assert in_flight == [] and (placed / "manifest.json").is_file()
    else:
        assert len(in_flight) == 1 and in_flight[0].name.startswith("w0003.")
        assert not placed.exists()
        files = sorted(p.name for p in in_flight[0].iterdir())
        if point == "array":
            assert files == ["crops.npy"]  # a partial group
        else:
            arrays = ["crops.npy", "labels.npy", "offsets.npy", "success_tcp.npy"]
            assert files == sorted([*arrays, "manifest.json", "meta.json"])  # whole, not in place

    # a reader sees the insertions before it, whole, and a clean dataset
    ds = Dataset.open(root)
    assert ds.insertion_ids == ["ins000", "w0000", "w0001", "w0002"]
    assert ds.verify() == []
    _check_whole(ds)

    # the next writer clears what was in flight, adopts a complete group, and appends
    with DatasetWriter.open(root) as writer:
        assert not any((root / ".tmp").iterdir())
        assert writer.recovered == (["w0003"] if point == "renamed" else [])
        writer.add_insertion(
            "w0009",
            crops=np.full((2, 2, 32, 32, 3), 9 % 250 + 1, np.uint8),
            offsets=np.zeros((2, 3)),
            success_tcp=np.zeros(3),
            attempts=1,
            source={},
        )
    ds.refresh()
    adopted = ["w0003"] if point == "renamed" else []
    assert ds.insertion_ids == ["ins000", "w0000", "w0001", "w0002", *adopted, "w0009"]
    assert ds.verify() == []
    _check_whole(ds)


def test_concurrent_reader_sees_only_whole_insertions(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "ds", insertions=1, samples=5, r=64)
    reader = Dataset.open(root)
    proc = _spawn(root, n=25, samples=40, r=64)
    seen: list[int] = []
    try:
        while proc.poll() is None or len(seen) < 2:
            reader.refresh()
            _check_whole(reader)
            seen.append(len(reader))
            if proc.poll() is not None:
                break
    finally:
        proc.wait(timeout=60)
    assert proc.returncode == 0, proc.stderr.read() if proc.stderr else ""
    reader.refresh()
    _check_whole(reader)
    assert len(reader) == 26 and reader.verify() == []
    assert seen == sorted(seen)  # snapshots only move forward
    assert len(set(seen)) >= 2  # the reader did observe the dataset growing
