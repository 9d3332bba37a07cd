"""Benchmark: training throughput and wall time to the deploy gate for one card's dataset.

Builds (or takes with ``--data``) the card's default simulated dataset — 10
insertions x 100 samples for LED, through ``vsdata build --source sim`` — and
trains the card's default architecture with its settings, then, as the
baseline measured in the same run, the same without augmentation.  Reports
training images/s, the wall time until the val error first passed the card's
gate (against the self-supervised labels, the deploy figure; and, for
simulated data, against the simulator's truth), and the final figures.  Also
times ResNet50 training steps for comparison.  The paper: 15 min on an RTX
2080 for ResNet50; the figure to reach here: <= 5 min for the default.
Prints the figures and writes ``bench/train.json``.

    python bench/train.py [--card LED] [--data DIR] [--no-baseline]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from models import AugmentConfig, build_model, train
from vsdata import Dataset, load_card

TARGET_S = 300.0


def _build(card: str, out: Path) -> float:
    start = time.monotonic()
    cmd = [
        sys.executable,
        "-m",
        "vsdata.cli",
        "build",
        "--source",
        "sim",
        "--card",
        card,
        "--out",
        str(out),
        "--quiet",
    ]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
    return time.monotonic() - start


def _first(history: list[dict[str, float]], key: str, below: float) -> float | None:
    return next((h["seconds"] for h in history if key in h and h[key] < below), None)


def _run(data: Path, card: str, label: str, **overrides: Any) -> dict[str, Any]:
    start = time.monotonic()
    result = train(data, card=card, leaky_contrast=False, progress=True, **overrides)
    wall = time.monotonic() - start
    m = result.metrics
    gate = m["gate_threshold_mm"]
    out = {
        "run": label,
        "arch": result.config.arch,
        "augment": result.config.augment.to_dict(),
        "wall_seconds": wall,
        "epochs": m["epochs"],
        "best_epoch": m["best_epoch"],
        "stop_reason": m["stop_reason"],
        "train_images_per_second": m["train_images_per_second"],
        "val_rmse_mm": m["val_rmse_mm"],
        "test_rmse_mm": m.get("test_rmse_mm"),  # the gate's figure (test insertions)
        "val_zero_rmse_mm": m["val_zero_rmse_mm"],
        "val_true_rmse_mm": m.get("val_true_rmse_mm"),
        "val_label_noise_rms_mm": m.get("val_label_noise_rms_mm"),
        "gate_threshold_mm": gate,
        "passes_gate": m["passes_gate"],
        "seconds_to_gate": _first(result.history, "val_rmse_mm", gate),
        "seconds_to_gate_vs_truth": _first(result.history, "val_true_rmse_mm", gate),
        "history": result.history,
    }
    print(
        f"{label:<22} {wall:6.1f} s, {m['epochs']} epochs,"
        f" {m['train_images_per_second']:6.0f} img/s; "
        f"val {m['val_rmse_mm']:.4f} mm (truth {m.get('val_true_rmse_mm', float('nan')):.4f} mm,"
        f" label noise {m.get('val_label_noise_rms_mm', float('nan')):.4f} mm, zero "
        f"{m['val_zero_rmse_mm']:.4f} mm), test {m.get('test_rmse_mm', float('nan')):.4f} mm;"
        f" gate {gate:.4f} mm {'passed' if m['passes_gate'] else 'failed'} on test, met by val at "
        f"{out['seconds_to_gate']} s (labels), {out['seconds_to_gate_vs_truth']} s (truth)",
        flush=True,
    )
    return out


def _resnet50_images_per_second(resolution: int, batch: int = 32, steps: int = 4) -> float:
    net, _ = build_model("resnet50", y_scale=0.05)
    net.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
    x = torch.rand(batch, 3, resolution, resolution).contiguous(memory_format=torch.channels_last)
    y = torch.zeros(batch)
    for k in range(steps + 1):
        if k == 1:
            start = time.perf_counter()
        loss = torch.nn.functional.mse_loss(net(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return batch * steps / (time.perf_counter() - start)


def main() -> None:
    """Run the benchmark."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--card", default="LED")
    parser.add_argument("--data", type=Path, default=None, help="dataset (default: build one)")
    parser.add_argument("--epochs", type=int, default=None, help="max epochs (default: card)")
    parser.add_argument("--no-baseline", action="store_true", help="skip the no-augmentation run")
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("train.json"))
    args = parser.parse_args()
    torch.set_num_threads(min(2, os.cpu_count() or 1))
    card = load_card(args.card)
    with tempfile.TemporaryDirectory(prefix="pegvs-bench-") as tmp:
        data = args.data
        build_seconds = None
        if data is None:
            data = Path(tmp) / args.card
            build_seconds = _build(args.card, data)
        ds = Dataset.open(data)
        print(
            f"dataset {data}: {len(ds)} insertions, {ds.num_samples()} samples"
            + (f" (built in {build_seconds:.1f} s)" if build_seconds else ""),
            flush=True,
        )
        runs = [_run(data, args.card, "default", max_epochs=args.epochs)]
        if not args.no_baseline:
            runs.append(
                _run(
                    data,
                    args.card,
                    "baseline: no augment",
                    max_epochs=args.epochs,
                    augment=AugmentConfig(),
                )
            )
        fingerprint = ds.fingerprint()
        n_ins, n_samples = len(ds), ds.num_samples()
    r50 = _resnet50_images_per_second(card.cameras.resolution)
    default = runs[0]
    to_gate = default["seconds_to_gate"]
    summary = {
        "benchmark": "training images/s and wall time to the deploy gate",
        "card": args.card,
        "dataset": {
            "insertions": n_ins,
            "samples": n_samples,
            "fingerprint": fingerprint,
            "build_seconds": build_seconds,
        },
        "threads": torch.get_num_threads(),
        "load_average_1min": os.getloadavg()[0],
        "runs": runs,
        "resnet50_train_images_per_second": r50,
        "target_seconds": TARGET_S,
        "default_wall_seconds": default["wall_seconds"],
        "default_seconds_to_gate": to_gate,
        "default_seconds_to_gate_vs_truth": default["seconds_to_gate_vs_truth"],
        "meets_target": to_gate is not None and to_gate <= TARGET_S,
        "paper": "ResNet50, 15 min on an RTX 2080",
    }
    args.out.write_text(json.dumps(summary, indent=1) + "\n")
    print(
        f"default: {default['train_images_per_second']:.0f} img/s (ResNet50: {r50:.0f} img/s); "
        f"wall {default['wall_seconds']:.0f} s; to the gate: {to_gate} s on the labels, "
        f"{default['seconds_to_gate_vs_truth']} s against the simulator truth "
        f"(target <= {TARGET_S:.0f} s); load average {summary['load_average_1min']:.1f}; "
        f"wrote {args.out}"
    )


if __name__ == "__main__":
    main()
