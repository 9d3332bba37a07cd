"""Benchmark: perturbed training crops per second against plain ones, and the epoch cost.

Two figures, each against its baseline in the same run, in alternating rounds (the
machine is shared: its speed drifts between readings):

* **crops/s** (one torch thread, as the perturbations run on one): batches of 64 training
  crops of the dataset through the trainer's plain augmentation path (uint8 -> float, the
  card's ``models.augment.Augmenter``: shift, mirror, colour gain) against the same path
  with the perturbations first (:class:`vsdata.perturb.Perturber`, ``--perturb``, each
  item on a crop with probability ``--share``); and every perturbation alone
  (:meth:`Chain.apply`, on every crop of the batch), so the expensive one shows;
* **seconds per epoch**: ``models.train`` on the dataset's training insertions for
  ``--epochs`` epochs without and with the perturbations (the card's settings
  otherwise, no leaky contrast), ``--rounds`` times each; the wall time per epoch
  (training plus the epoch's validation) from the run's history.

Target: training with the perturbations at most 1.5x slower per epoch.  Prints the
figures and writes ``bench/augment.json`` with the machine's load average.

    python bench/augment.py --data out/data/LED [--perturb glow,patch:0.1,noise:5]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from models import AugmentConfig, Augmenter, train
from models._data import choose_split, load_samples
from vsdata import Dataset, Perturber, PerturbSettings, load_card
from vsdata.perturb import ORDER, load_photos, parse_chain

HERE = Path(__file__).resolve().parent
TARGET_RATIO = 1.5
BATCH = 64


def _plain_step(batch: torch.Tensor, augmenter: Augmenter, labels: torch.Tensor) -> None:
    x = batch.float().div_(255.0)
    augmenter(x, labels)


def _perturbed_step(
    batch: torch.Tensor,
    augmenter: Augmenter,
    labels: torch.Tensor,
    perturber: Perturber,
    rng: np.random.Generator,
) -> None:
    crops = perturber(batch.permute(0, 2, 3, 1).numpy(), rng)
    x = torch.from_numpy(crops).permute(0, 3, 1, 2).float().div_(255.0)
    augmenter(x, labels)


def crop_rates(
    images: torch.Tensor, settings: PerturbSettings, augment: AugmentConfig, crop_side: float,
    rounds: int, seconds: float,
) -> dict[str, Any]:  # fmt: skip
    """Crops/s of the plain path and the perturbed one, alternating; each perturbation alone."""
    gen = torch.Generator().manual_seed(0)
    augmenter = Augmenter(augment, crop_side, gen)
    perturber = Perturber(settings)
    rng = np.random.default_rng(0)
    labels = torch.zeros(BATCH)
    n = len(images) // BATCH

    def rate(step: Any) -> float:
        count, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            k = count % n
            step(images[k * BATCH : (k + 1) * BATCH])
            count += 1
        return count * BATCH / (time.perf_counter() - start)

    plain, perturbed = [], []
    for _ in range(rounds):
        plain.append(rate(lambda b: _plain_step(b, augmenter, labels)))
        perturbed.append(rate(lambda b: _perturbed_step(b, augmenter, labels, perturber, rng)))
    photos = load_photos(settings.photos)
    alone = {}
    for name in ORDER:
        chain = parse_chain(name)
        alone[str(chain)] = rate(
            lambda b, c=chain: c.apply(b.permute(0, 2, 3, 1).numpy(), rng, photos)
        )
    return {
        "plain_crops_per_second": statistics.median(plain),
        "perturbed_crops_per_second": statistics.median(perturbed),
        "plain_rounds": plain,
        "perturbed_rounds": perturbed,
        "each_alone_on_every_crop": alone,
    }


def epoch_times(
    data: Path, card: str, settings: PerturbSettings, epochs: int, rounds: int
) -> dict[str, Any]:
    """Seconds per epoch of training without and with the perturbations, alternating."""
    runs: dict[str, list[dict[str, float]]] = {"plain": [], "perturbed": []}
    for _ in range(rounds):
        for name, perturb in (("plain", False), ("perturbed", settings)):
            result = train(
                data, card=card, max_epochs=epochs, patience=epochs, leaky_contrast=False,
                progress=False, perturb=perturb,
            )  # fmt: skip
            times = [h["seconds"] for h in result.history]
            per_epoch = np.diff([0.0, *times])
            runs[name].append(
                {
                    # the first epoch also pays for the model's set-up: left out of the median
                    "seconds_per_epoch": float(
                        np.median(per_epoch[1:] if epochs > 1 else per_epoch)
                    ),
                    "train_images_per_second": result.metrics["train_images_per_second"],
                    "epochs": len(times),
                    "val_rmse_mm": result.metrics["val_rmse_mm"],
                }
            )
    med = {k: statistics.median(r["seconds_per_epoch"] for r in v) for k, v in runs.items()}
    return {
        "plain_seconds_per_epoch": med["plain"],
        "perturbed_seconds_per_epoch": med["perturbed"],
        "ratio": med["perturbed"] / med["plain"],
        "target_ratio": TARGET_RATIO,
        "meets_target": med["perturbed"] / med["plain"] <= TARGET_RATIO,
        "runs": runs,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, required=True, help="a dataset (e.g. out/data/LED)")
    parser.add_argument("--card", default=None, help="card (default: the dataset's component)")
    parser.add_argument("--perturb", default="glow,patch:0.1,noise:5")
    parser.add_argument("--share", type=float, default=0.5)
    parser.add_argument("--epochs", type=int, default=5, help="epochs per training run")
    parser.add_argument("--rounds", type=int, default=2, help="alternating rounds of each")
    parser.add_argument("--seconds", type=float, default=3.0, help="per crops/s reading")
    parser.add_argument("--out", type=Path, default=HERE / "augment.json")
    args = parser.parse_args()
    torch.set_num_threads(min(2, os.cpu_count() or 1))
    load_before = list(os.getloadavg())
    dataset = Dataset.open(args.data)
    info = dataset.info
    card = load_card(args.card or info.component)
    t = card.training
    settings = PerturbSettings.parse(args.perturb, args.share)
    augment = AugmentConfig(t.augment.translate, t.augment.mirror, t.augment.colour_gain)
    split = choose_split(dataset, t.val_fraction, t.seed, t.test_fraction)
    samples = load_samples(dataset, split.train)
    r = info.resolution
    crops = torch.from_numpy(np.ascontiguousarray(samples.crops)).reshape(-1, r, r, 3)
    images = crops.permute(0, 3, 1, 2).contiguous()
    start = time.perf_counter()
    load_photos(settings.photos)
    segment_seconds = time.perf_counter() - start
    # one torch thread for the crop rates: the perturbations run on one (numpy), and with two
    # a busy second core stalls torch's pool, so the plain path's reading swings ~10x
    torch.set_num_threads(1)
    rates = crop_rates(images, settings, augment, info.crop_side, args.rounds, args.seconds)
    torch.set_num_threads(min(2, os.cpu_count() or 1))
    epochs = epoch_times(args.data, card.name, settings, args.epochs, args.rounds)
    summary = {
        "benchmark": "perturbed training crops per second and the epoch cost of perturbations",
        "card": card.name,
        "dataset": {
            "root": str(args.data),
            "fingerprint": dataset.fingerprint(),
            "train_insertions": len(split.train),
            "train_crops": len(images),
            "resolution": r,
        },
        "perturb": settings.to_dict(),
        "augment": augment.to_dict(),
        "batch": BATCH,
        "threads": {"crop_rates": 1, "training": torch.get_num_threads()},
        "photo_segmentation_seconds": segment_seconds,
        "crops": rates,
        "epochs": epochs,
        "load_average_before": load_before,
        "load_average_after": list(os.getloadavg()),
        "load_average_1min": os.getloadavg()[0],
    }
    print(
        f"crops/s (batches of {BATCH}, r {r}): plain {rates['plain_crops_per_second']:.0f},"
        f" perturbed ({settings.spec}, share {settings.share:g})"
        f" {rates['perturbed_crops_per_second']:.0f}"
        f" ({rates['plain_crops_per_second'] / rates['perturbed_crops_per_second']:.1f}x slower)"
    )
    for name, value in rates["each_alone_on_every_crop"].items():
        print(f"  {name:<14} alone on every crop: {value:.0f} crops/s")
    print(
        f"seconds per epoch ({len(images)} training crops): plain"
        f" {epochs['plain_seconds_per_epoch']:.2f}, perturbed"
        f" {epochs['perturbed_seconds_per_epoch']:.2f}: {epochs['ratio']:.2f}x"
        f" (target <= {TARGET_RATIO}x: {'met' if epochs['meets_target'] else 'MISSED'})"
    )
    print(f"photographs segmented in {segment_seconds:.2f} s; load {load_before[0]:.1f}"
          f" -> {summary['load_average_1min']:.1f}")  # fmt: skip
    args.out.write_text(json.dumps(summary, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
