"""Benchmark: ROS bags of the simulated cell — recording, and building datasets from them.

Per storage format (ros2-mcap, ros2-sqlite3, ros1; raw ``rgb8`` images, and
PNG for mcap), measured in one run on the same insertions:

1. images/s recorded by ``record`` end to end (physics, rendering and bag
   writing), and images/s of the bag writing alone (the same images written
   again through :class:`plant.bags.BagWriter`);
2. images/s turned into dataset samples by the ``bag`` source
   (:func:`plant.bags.build_dataset`: both reading passes, decoding, cropping,
   the dataset writes);
3. the baseline: the sim source (:func:`plant.workflows.collect.collect`) writing the
   same samples, in the same run.  Figure to reach: building from a bag at
   >= 0.5x the sim source's samples/s.

Every built dataset is checked against the sim source's (crops bit-identical).
Prints the figures and writes ``bench/bags.json`` (with the load average before
and after: the machine is shared, so the figures to read are the ratios to the
sim source of the same run).

    python bench/bags.py [--card LED] [--insertions 3] [--samples 30]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from plant.bags import BagWriter, build_dataset, iter_sample_images, read_bag
from plant.bags.record import record
from plant.workflows.collect import collect
from vsdata import Dataset
from vsdata.cards import load_card

HERE = Path(__file__).resolve().parent
VARIANTS = (("ros2-mcap", "raw"), ("ros2-mcap", "png"), ("ros2-sqlite3", "raw"), ("ros1", "raw"))


def same_dataset(a: Dataset, b: Dataset) -> bool:
    """Crops bit-identical, labels within 1e-9."""
    if a.insertion_ids != b.insertion_ids:
        return False
    for iid in a.insertion_ids:
        x, y = a.insertion(iid), b.insertion(iid)
        if not np.array_equal(x.crops, y.crops) or np.abs(x.labels - y.labels).max() > 1e-9:
            return False
    return True


def write_only(bag: Path, tmp: Path, fmt: str, png: bool) -> float:
    """Images/s of writing the bag's sample images again, nothing else."""
    log = read_bag(bag)
    frames: dict[tuple[int, int], dict[str, np.ndarray]] = {}
    for i, s, c, rgb in iter_sample_images(log):
        frames.setdefault((i, s), {})[log.cameras[c].name] = rgb
    target = tmp / (f"rewrite-{fmt}-{'png' if png else 'raw'}" + (".bag" if fmt == "ros1" else ""))
    began = time.perf_counter()
    with BagWriter(target, fmt, compressed_images=png) as w:
        w.set_cameras(0, log.cameras)
        for k, images in enumerate(frames.values()):
            w.write_images(1_000_000 * (k + 1), images)
    seconds = time.perf_counter() - began
    return sum(len(v) for v in frames.values()) / seconds


def disk_size(path: Path) -> int:
    """Bytes of a bag file or directory."""
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def main() -> None:
    """Run the benchmark, print the figures, write bench/bags.json."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--card", default="LED")
    parser.add_argument("--insertions", type=int, default=3)
    parser.add_argument("--samples", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    card = load_card(args.card)
    load_before = list(os.getloadavg())
    tmp = Path(tempfile.mkdtemp(prefix="bench_bags_"))
    try:
        began = time.perf_counter()
        sim = collect(
            card,
            tmp / "sim",
            insertions=args.insertions,
            samples=args.samples,
            seed=args.seed,
            progress=False,
        )
        sim_seconds = time.perf_counter() - began
        sim_rate = sim["samples"] / sim_seconds
        reference = Dataset.open(tmp / "sim")
        print(
            f"sim source: {sim['samples']} samples in {sim_seconds:.1f} s = "
            f"{sim_rate:.1f} samples/s"
            f" ({sim_rate * card.cameras.count:.1f} images/s)"
        )
        results = []
        for fmt, images in VARIANTS:
            name = f"{fmt}-{images}" + (".bag" if fmt == "ros1" else "")
            bag = tmp / name
            began = time.perf_counter()
            rec = record(
                card,
                bag,
                fmt,
                insertions=args.insertions,
                samples=args.samples,
                seed=args.seed,
                compressed_images=images == "png",
                progress=False,
            )
            record_seconds = time.perf_counter() - began
            began = time.perf_counter()
            built = build_dataset(bag, tmp / f"{name}.ds", card)
            build_seconds = time.perf_counter() - began
            equal = same_dataset(reference, Dataset.open(tmp / f"{name}.ds"))
            writes = write_only(bag, tmp, fmt, images == "png")
            row: dict[str, Any] = {
                "format": fmt,
                "images": images,
                "bag_bytes": disk_size(bag),
                "messages": rec["messages"],
                "images_recorded": rec["images"],
                "record_images_per_second": rec["images"] / record_seconds,
                "write_only_images_per_second": writes,
                "build_images_per_second": built["images"] / build_seconds,
                "build_samples_per_second": built["samples"] / build_seconds,
                "build_vs_sim_source": (built["samples"] / build_seconds) / sim_rate,
                "dataset_equals_sim_source": equal,
            }
            results.append(row)
            print(
                f"{fmt:13s} {images:3s}: record {row['record_images_per_second']:7.1f} img/s "
                f"(writing alone {writes:7.1f} img/s), build {row['build_images_per_second']:7.1f}"
                f" img/s = {row['build_samples_per_second']:6.1f} samples/s = "
                f"{row['build_vs_sim_source']:.2f}x the sim source; "
                f"{row['bag_bytes'] / 1e6:.1f} MB;"
                f" equal dataset: {equal}"
            )
        worst = min(r["build_vs_sim_source"] for r in results)
        report = {
            "card": card.name,
            "insertions": args.insertions,
            "samples_per_insertion": args.samples,
            "cameras": card.cameras.count,
            "image_size": list(card.cameras.image_size),
            "resolution": card.cameras.resolution,
            "baseline_sim_source_samples_per_second": sim_rate,
            "variants": results,
            "target": "build from a bag >= 0.5x the sim source's samples/s",
            "worst_build_vs_sim_source": worst,
            "target_met": worst >= 0.5,
            "all_datasets_equal": all(r["dataset_equals_sim_source"] for r in results),
            "cpu_count": os.cpu_count(),
            "load_average_before": load_before,
            "load_average_after": list(os.getloadavg()),
        }
        (HERE / "bags.json").write_text(json.dumps(report, indent=2) + "\n")
        print(
            f"worst build/sim ratio {worst:.2f}x (target >= 0.5x): "
            f"{'met' if worst >= 0.5 else 'NOT met'}; load average {load_before[0]:.1f} ->"
            f" {report['load_average_after'][0]:.1f}; wrote {HERE / 'bags.json'}"
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
