"""A writer in another process: killed with SIGKILL mid-insertion, or appending while we read."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

from tests.vsdata._fixtures import REPO, write_dataset
from vsdata import Dataset, DatasetWriter

# The child appends insertions whose crops are all equal to (index % 250) + 1,
# so a reader can tell a whole insertion from a torn one.
WRITER = textwrap.dedent(
    """
    import sys, numpy as np
    from vsdata import DatasetWriter
    root, n, samples, r = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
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


def _spawn(root: Path, n: int, samples: int, r: int) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", WRITER, str(root), str(n), str(samples), str(r)],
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


def test_sigkill_mid_insertion_leaves_a_valid_dataset(tmp_path: Path) -> None:
    # r = 128, 2 cameras, 150 samples: ~15 MB per insertion, so the kill lands inside a write.
    root = write_dataset(tmp_path / "ds", insertions=1, samples=5, r=128)
    proc = _spawn(root, n=100, samples=150, r=128)
    assert proc.stdout is not None
    started = 0
    for line in proc.stdout:
        if line.startswith("start"):
            started = int(line.split()[1])
            if started == 3:
                time.sleep(0.01)  # the 4th insertion is being written
                break
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL

    in_flight = [p.name for p in (root / ".tmp").iterdir()]
    assert len(in_flight) <= 1 and all(p.startswith("w") for p in in_flight)
    ds = Dataset.open(root)
    assert ds.verify() == []
    ids = ds.insertion_ids
    assert ids[0] == "ins000"
    written = [i for i in ids if i.startswith("w")]
    assert written == [f"w{k:04d}" for k in range(len(written))]
    assert 3 <= len(written) <= 5  # at most the insertion in flight is lost
    _check_whole(ds)
    # the next writer cleans up what was in flight and appends again
    with DatasetWriter.open(root) as writer:
        assert not any((root / ".tmp").iterdir())
        writer.add_insertion(
            "after",
            crops=np.zeros((2, 2, 128, 128, 3), np.uint8),
            offsets=np.zeros((2, 3)),
            success_tcp=np.zeros(3),
            attempts=1,
            source={},
        )
    ds.refresh()
    assert "after" in ds.insertion_ids and ds.verify() == []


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
