"""Benchmark: training batches from a dataset on disk, cold and warm, against baselines.

Writes a dataset of ``--samples`` samples (2 cameras, r = 128 by default) with
:class:`vsdata.DatasetWriter`, then reads epochs of shuffled batches of 64
samples (crops + labels; every sample once, in a random order, as a trainer's
epoch does):

* through :class:`vsdata.SampleIndex` (copies from ``np.load(mmap_mode="r")`` maps),
* with ``os.preadv`` of each sample's bytes into the batch (the alternative design),

**cold** (the dataset's pages evicted from the page cache before each epoch,
checked with ``fincore``: the trainer's first epoch, which has to hit the disk)
against the cold baseline of the same run, a sequential read of the same crop
files (the disk's streaming rate in samples/s), in ``--cold-rounds`` rounds
interleaved with it (the disk is shared: its speed drifts); and **warm** (later
epochs) against the warm baseline, a fully loaded in-memory array
(``array[idx]``).

Targets: warm >= 20,000 samples/s and >= 0.5x the in-memory array; cold
>= 5,000 samples/s (over 6x what training here consumes: ~1,600 images/s, i.e.
~800 samples of 2 cameras per second, ``bench/train.json``) and >= 0.5x the
sequential read of the same files.  The warm 20,000 is not a cold target: a
cold epoch is bound by the disk.  Prints the figures and writes
``bench/loader.json`` (with the machine's load average).

    python bench/loader.py [--samples 20000] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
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
    """Drop the dataset's pages from the page cache: ``posix_fadvise(DONTNEED)`` on its own
    files (no root needed, and unlike ``/proc/sys/vm/drop_caches`` it leaves the other
    processes of this shared machine their caches)."""
    for path in root.rglob("*.npy"):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(fd)


def resident_bytes(root: Path) -> int | None:
    """Bytes of the dataset's crop files in the page cache (``fincore``; None without it)."""
    files = [str(p) for p in root.glob("insertions/*/crops.npy")]
    if not files or shutil.which("fincore") is None:
        return None
    out = subprocess.run(
        ["fincore", "--bytes", "--noheadings", "--raw", "--output", "RES", *files],
        capture_output=True,
        text=True,
        check=True,
    )
    return sum(int(line) for line in out.stdout.split())


def cold(root: Path) -> int | None:
    """Evict the dataset and return what is still resident (0: a cold read follows)."""
    evict(root)
    left = resident_bytes(root)
    if left:
        raise SystemExit(f"bench/loader.py: {left} bytes of the dataset stayed in the page cache")
    return left


def sequential_samples_per_s(root: Path, sample_bytes: int) -> float:
    """The cold baseline: every crop file read front to back (8 MiB reads), in samples/s."""
    buf = bytearray(8 << 20)
    view = memoryview(buf)
    total = 0
    start = time.perf_counter()
    for path in sorted(root.glob("insertions/*/crops.npy")):
        with open(path, "rb", buffering=0) as f:
            while n := f.readinto(view):
                total += n
    return total / sample_bytes / (time.perf_counter() - start)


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


WARM_TARGET = 20_000
WARM_RATIO = 0.5
COLD_TARGET = 5_000
COLD_RATIO = 0.5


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
    parser.add_argument("--repeats", type=int, default=5, help="warm epochs (best is kept)")
    parser.add_argument("--cold-rounds", type=int, default=3, help="cold epochs per reader")
    parser.add_argument("--keep", type=Path, help="build (or reuse) the dataset here and keep it")
    parser.add_argument("--out", type=Path, default=HERE / "loader.json")
    args = parser.parse_args()

    tmp = None
    if args.keep is not None:
        root = args.keep
    else:
        tmp = Path(tempfile.mkdtemp(prefix="pegvs-bench-", dir=os.environ.get("TMPDIR")))
        root = tmp / "ds"
    load_before = list(os.getloadavg())
    try:
        write_s = None
        if not (root / "manifest.json").exists():
            write_s = build(root, args.samples, args.per_insertion, args.resolution)
        ds = Dataset.open(root)
        index = ds.samples()
        n = len(index)
        # One epoch: every sample once, shuffled, as SampleIndex.batches gives a trainer.
        order = np.random.default_rng(1).permutation(n)
        batches = [order[k : k + args.batch] for k in range(0, n, args.batch)]
        reader = PreadReader(root, index)

        # Cold, interleaved with its baseline (the disk is shared too, its speed drifts):
        # rounds of sequential, index, pread, closed by a last sequential read; each
        # reader's ratio is to the mean of the sequential reads around it, medians kept.
        resident = cold(root)
        sequential = [sequential_samples_per_s(root, index.sample_bytes)]
        cold_runs: dict[str, list[float]] = {"index": [], "pread": []}
        cold_ratios: dict[str, list[float]] = {"index": [], "pread": []}
        for _ in range(args.cold_rounds):
            cold(root)
            cold_runs["index"].append(rate(index.batch, batches))
            index.close()
            cold(root)
            cold_runs["pread"].append(rate(reader.batch, batches))
            cold(root)
            sequential.append(sequential_samples_per_s(root, index.sample_bytes))
            around = (sequential[-2] + sequential[-1]) / 2
            for name in cold_ratios:
                cold_ratios[name].append(cold_runs[name][-1] / around)
        cold_baseline = float(np.median(sequential))
        cold_index, cold_pread = (float(np.median(cold_runs[k])) for k in ("index", "pread"))
        index_ratio, pread_ratio = (float(np.median(cold_ratios[k])) for k in ("index", "pread"))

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
        warm_ok = warm_index >= WARM_TARGET and warm_index / baseline >= WARM_RATIO
        cold_ok = cold_index >= COLD_TARGET and index_ratio >= COLD_RATIO
        result = {
            "samples": n,
            "insertions": len(index.insertion_ids),
            "cameras": index.n_cameras,
            "resolution": index.resolution,
            "sample_bytes": index.sample_bytes,
            "batch": args.batch,
            "batches_per_epoch": len(batches),
            "dataset_bytes": ds.disk_size(),
            "write_seconds": write_s,
            "cold_method": "posix_fadvise(POSIX_FADV_DONTNEED) on the dataset's files,"
            " checked with fincore; the disk is a VM's virtual disk whose host may cache it",
            "resident_bytes_before_cold": resident,
            "cold": {
                "rounds": args.cold_rounds,
                "baseline_sequential_samples_per_s": cold_baseline,
                "sequential_runs_samples_per_s": sequential,
                "sample_index_samples_per_s": cold_index,
                "preadv_samples_per_s": cold_pread,
                "runs_samples_per_s": cold_runs,
                "sample_index_vs_sequential": index_ratio,
                "preadv_vs_sequential": pread_ratio,
                "ratios_by_round": cold_ratios,
                "target_samples_per_s": COLD_TARGET,
                "target_ratio": COLD_RATIO,
                "meets_target": bool(cold_ok),
                "meets_warm_target_20k": bool(cold_index >= WARM_TARGET),
            },
            "warm": {
                "baseline_in_memory_samples_per_s": baseline,
                "sample_index_samples_per_s": warm_index,
                "preadv_samples_per_s": warm_pread,
                "sample_index_vs_memory": warm_index / baseline,
                "preadv_vs_memory": warm_pread / baseline,
                "target_samples_per_s": WARM_TARGET,
                "target_ratio": WARM_RATIO,
                "meets_target": bool(warm_ok),
                "runs_samples_per_s": runs,
            },
            "meets_targets": bool(warm_ok and cold_ok),
            "cpu_count": os.cpu_count(),
            "load_average_before": load_before,
            "load_average_after": list(os.getloadavg()),
        }
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)

    gb = result["dataset_bytes"] / 1e9
    wrote = f", written in {write_s:.1f} s" if write_s else ""
    print(f"dataset: {n} samples, {result['insertions']} insertions, {gb:.2f} GB{wrote}")
    rows = [
        ("cold: sequential read (baseline)", cold_baseline, None, ""),
        ("cold: SampleIndex", cold_index, index_ratio, "sequential"),
        ("cold: os.preadv", cold_pread, pread_ratio, "sequential"),
        ("warm: in-memory array (baseline)", baseline, None, ""),
        ("warm: SampleIndex", warm_index, warm_index / baseline, "memory"),
        ("warm: os.preadv", warm_pread, warm_pread / baseline, "memory"),
    ]
    print(f"medians of {args.cold_rounds} cold rounds (ratios to the sequential reads around each)")
    for label, value, ratio, name in rows:
        extra = f"  ({ratio:.2f}x {name})" if ratio is not None else ""
        print(f"{label:<34}{value:12,.0f} samples/s{extra}")
    print(
        f"target warm: >= {WARM_TARGET:,} samples/s and >= {WARM_RATIO}x memory:"
        f" {'met' if warm_ok else 'NOT met'}; cold: >= {COLD_TARGET:,} samples/s and"
        f" >= {COLD_RATIO}x sequential: {'met' if cold_ok else 'NOT met'}"
        f" (cold against the warm {WARM_TARGET:,}:"
        f" {'met' if cold_index >= WARM_TARGET else 'NOT met'});"
        f" load average {load_before[0]:.1f} -> {result['load_average_after'][0]:.1f}"
    )
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
