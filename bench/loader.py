"""Benchmark: random-access training batches from a dataset on disk vs an in-memory array.

Writes a dataset of ``--samples`` samples (2 cameras, r = 128 by default) with
:class:`vsdata.DatasetWriter`, then times the same random batches of 64
samples (crops + labels) read

* from a fully loaded in-memory array (``array[idx]``, the baseline),
* through :class:`vsdata.SampleIndex` (copies from ``np.load(mmap_mode="r")`` maps),
* with ``os.preadv`` of each sample's bytes into the batch (the alternative design),

first with the files evicted from the page cache (``posix_fadvise(DONTNEED)``
with nothing mapped, a cold read that has to hit the disk), then warm.  Prints the figures and
writes ``bench/loader.json``.

    python bench/loader.py [--samples 20000] [--batches 400] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from vsdata import Dataset, DatasetInfo, DatasetWriter, SampleIndex, look_at
from vsdata.progress import Progress

HERE = Path(__file__).resolve().parent


def make_info(resolution: int) -> DatasetInfo:
    """Two cameras at the LED card's placement (35 deg elevation, 200 mm away)."""
    h = np.zeros(3)
    cameras = []
    for k, azimuth in enumerate((-45.0, -135.0)):
        a, el = np.deg2rad(azimuth), np.deg2rad(35.0)
        pos = h + 0.2 * np.array([np.cos(el) * np.cos(a), np.cos(el) * np.sin(a), np.sin(el)])
        cameras.append(look_at(f"cam{k}", pos, h, 256, 256, np.deg2rad(5.0)))
    return DatasetInfo(
        component="bench",
        cameras=tuple(cameras),
        l=np.array([0.0, 0.0, -1.0]),
        h=h,
        resolution=resolution,
        crop_side=0.008,
        source="bench",
    )


def build(root: Path, samples: int, per_insertion: int, resolution: int) -> float:
    """Write the dataset; returns seconds taken."""
    info = make_info(resolution)
    rng = np.random.default_rng(0)
    block = rng.integers(0, 256, (per_insertion, 2, resolution, resolution, 3), dtype=np.uint8)
    n_ins = -(-samples // per_insertion)
    start = time.perf_counter()
    with DatasetWriter.create(root, info) as writer, Progress(n_ins, "write", unit="ins") as bar:
        for i in range(n_ins):
            offsets = rng.uniform(-1e-3, 1e-3, (per_insertion, 3))
            crops = block + np.uint8(i % 251)  # distinct content per insertion
            writer.add_insertion(
                f"ins{i:05d}",
                crops=crops,
                offsets=offsets,
                success_tcp=np.zeros(3),
                attempts=1,
                source={"bench": i},
            )
            bar.update(1)
    return time.perf_counter() - start


def evict(root: Path) -> None:
    """Drop the dataset's pages from the page cache (no root needed)."""
    for path in root.rglob("*.npy"):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(fd)


class PreadReader:
    """The alternative design: one ``os.preadv`` per sample into the batch buffer."""

    def __init__(self, root: Path, index: SampleIndex) -> None:
        self.index = index
        self.fds: list[int] = []
        self.data_offsets: list[int] = []
        for ident in index.insertion_ids:
            path = root / "insertions" / ident / "crops.npy"
            self.fds.append(os.open(path, os.O_RDONLY))
            self.data_offsets.append(int(np.load(path, mmap_mode="r").offset))

    def batch(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ins, rows = self.index.locate(idx)
        size = self.index.sample_bytes
        out = np.empty((len(idx), *self.index.sample_shape), np.uint8)
        flat = out.reshape(len(idx), size)
        for k in range(len(idx)):
            os.preadv(self.fds[ins[k]], [flat[k]], self.data_offsets[ins[k]] + int(rows[k]) * size)
        return out, self.index.labels[idx]

    def close(self) -> None:
        for fd in self.fds:
            os.close(fd)
        self.fds = []


Reader = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def rate(read: Reader, batches: list[np.ndarray]) -> float:
    """Samples per second of ``read(idx)`` over the batches."""
    start = time.perf_counter()
    total = 0
    for idx in batches:
        crops, labels = read(idx)
        total += len(idx)
    elapsed = time.perf_counter() - start
    assert crops.shape[0] == labels.shape[0] == len(batches[-1])
    return total / elapsed


def main() -> int:
    """Run the benchmark and write bench/loader.json."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--samples", type=int, default=20_000)
    parser.add_argument("--per-insertion", type=int, default=100)
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--batches", type=int, default=400, help="timed batches per variant")
    parser.add_argument("--repeats", type=int, default=5, help="warm repeats (best is kept)")
    parser.add_argument("--keep", type=Path, help="build (or reuse) the dataset here and keep it")
    parser.add_argument("--out", type=Path, default=HERE / "loader.json")
    args = parser.parse_args()

    tmp = None
    if args.keep is not None:
        root = args.keep
    else:
        tmp = Path(tempfile.mkdtemp(prefix="pegvs-bench-", dir=os.environ.get("TMPDIR")))
        root = tmp / "ds"
    try:
        write_s = None
        if not (root / "manifest.json").exists():
            write_s = build(root, args.samples, args.per_insertion, args.resolution)
        ds = Dataset.open(root)
        index = ds.samples()
        n = len(index)
        rng = np.random.default_rng(1)
        batches = [rng.integers(0, n, args.batch) for _ in range(args.batches)]
        reader = PreadReader(root, index)

        evict(root)
        cold_index = rate(index.batch, batches)
        index.close()
        evict(root)
        cold_pread = rate(reader.batch, batches)

        memory = np.empty((n, *index.sample_shape), np.uint8)
        for k, ident in enumerate(index.insertion_ids):
            memory[index.starts[k] : index.starts[k + 1]] = ds.insertion(ident).crops
        labels = index.labels

        def read_memory(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return memory[idx], labels[idx]

        # Interleaved repeats, best of each: the machine is shared, so load drifts.
        runs: dict[str, list[float]] = {"memory": [], "index": [], "pread": []}
        for _ in range(args.repeats):
            runs["memory"].append(rate(read_memory, batches))
            runs["index"].append(rate(index.batch, batches))
            runs["pread"].append(rate(reader.batch, batches))
        baseline, warm_index, warm_pread = (max(runs[k]) for k in ("memory", "index", "pread"))
        # the reads must agree with the in-memory copy
        check = batches[0]
        assert np.array_equal(index.batch(check)[0], memory[check])
        assert np.array_equal(reader.batch(check)[0], memory[check])

        reader.close()
        result = {
            "samples": n,
            "insertions": len(index.insertion_ids),
            "cameras": index.n_cameras,
            "resolution": index.resolution,
            "batch": args.batch,
            "batches": args.batches,
            "dataset_bytes": ds.disk_size(),
            "write_seconds": write_s,
            "in_memory_samples_per_s": baseline,
            "sample_index_warm_samples_per_s": warm_index,
            "sample_index_cold_samples_per_s": cold_index,
            "preadv_warm_samples_per_s": warm_pread,
            "preadv_cold_samples_per_s": cold_pread,
            "ratio_warm_vs_memory": warm_index / baseline,
            "target_samples_per_s": 20_000,
            "target_ratio": 0.5,
            "meets_target": bool(warm_index >= 20_000 and warm_index / baseline >= 0.5),
            "cpu_count": os.cpu_count(),
            "load_average_1min": os.getloadavg()[0],
            "warm_runs_samples_per_s": runs,
        }
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)

    gb = result["dataset_bytes"] / 1e9
    wrote = f", written in {write_s:.1f} s" if write_s else ""
    print(f"dataset: {n} samples, {result['insertions']} insertions, {gb:.2f} GB{wrote}")
    rows = [
        ("in-memory array (baseline)", baseline, True),
        ("SampleIndex warm", warm_index, True),
        ("SampleIndex cold", cold_index, False),
        ("os.preadv warm", warm_pread, True),
        ("os.preadv cold", cold_pread, False),
    ]
    for label, value, ratio in rows:
        extra = f"  ({value / baseline:.2f}x memory)" if ratio and value is not baseline else ""
        print(f"{label:<28}{value:12,.0f} samples/s{extra}")
    verdict = "met" if result["meets_target"] else "NOT met"
    print(f"target: >= 20,000 samples/s and >= 0.5x memory (warm): {verdict}")
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
