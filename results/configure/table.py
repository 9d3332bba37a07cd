"""Print the tables of results/configure/README.md from the summaries in its folders.

Each summary is the ``--json`` output of one ``vszoo train`` run (``RUNS`` gives its
arguments) on the first insertions of one configure run's data (``snapshot.py``).

    python results/configure/table.py c1-schedule|dsub-schedule|first20|c1-bars
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
COMMON = "--no-leaky-contrast --quiet --json"
OLD = "--lr 1e-3 --epochs 60 --patience 60"  # C1's and DSUB's schedule before 259167e
RUNS = {  # folder: {summary: (card, insertions, the arguments beside COMMON)}
    "c1-schedule": {
        "base": ("C1", 10, OLD),
        "e120": ("C1", 10, "--lr 1e-3 --epochs 120 --patience 120"),
        "lr3": ("C1", 10, "--lr 3e-3 --epochs 60 --patience 60"),
        "lr3s1": ("C1", 10, "--lr 3e-3 --epochs 60 --patience 60 --seed 1"),
        "lr3e120": ("C1", 10, "--lr 3e-3 --epochs 120 --patience 120"),  # the card's now
        "lr3e120s1": ("C1", 10, "--lr 3e-3 --epochs 120 --patience 120 --seed 1"),
        "b32lr3": ("C1", 10, "--lr 3e-3 --epochs 60 --patience 60 --batch-size 32"),
        "b32lr3s1": ("C1", 10, "--lr 3e-3 --epochs 60 --patience 60 --batch-size 32 --seed 1"),
        "kp16": ("C1", 10, OLD + " --arch-option keypoints=16"),
        "noaug": ("C1", 10, OLD + " --no-augment"),
        "base-20": ("C1", 20, OLD),
        "lr3-20": ("C1", 20, "--lr 3e-3 --epochs 60 --patience 60"),
    },
    "first20": {  # seed-1 data: the bench's configure runs at 1e1985c; s0: c1-schedule's
        "LED-s1": ("LED", 20, "--lr 1e-3 --epochs 60 --patience 60"),
        "C1-s1-lr3": ("C1", 20, "--lr 3e-3 --epochs 60 --patience 60"),
        "C1-s0-lr3": ("C1", 20, "--lr 3e-3 --epochs 60 --patience 60"),
    },
    "c1-bars": {  # s1: the first 10 of seed 1's collection (first20's C1-s1); s0: c1-10
        "s1-base": ("C1 s1", 10, "(the card's)"),
        "s1-bars15": ("C1 s1", 10, "--perturb bars:0.15"),
        "s0-base": ("C1 s0", 10, "(the card's)"),
        "s0-bars15": ("C1 s0", 10, "--perturb bars:0.15"),
        # before f53e828: the initial weights unseeded, each row one draw of them
        "unseeded-s1-10-base": ("C1 s1", 10, "(the card's)"),
        "unseeded-s1-10-base-again": ("C1 s1", 10, "(the card's)"),
        "unseeded-s1-10-bars15": ("C1 s1", 10, "--perturb bars:0.15"),
        "unseeded-s1-10-bars15q": ("C1 s1", 10, "--perturb bars:0.15 --perturb-share 0.25"),
        "unseeded-s1-10-mix": ("C1 s1", 10, "--perturb bars:0.03,bars:0.15"),
        "unseeded-s0-10-bars15": ("C1 s0", 10, "--perturb bars:0.15"),
        "unseeded-s1-10-base-s1": ("C1 s1", 10, "--seed 1"),
        "unseeded-s1-10-bars15-s1": ("C1 s1", 10, "--perturb bars:0.15 --seed 1"),
        "unseeded-s1-20-base": ("C1 s1", 20, "(the card's)"),
        "unseeded-s1-20-bars15": ("C1 s1", 20, "--perturb bars:0.15"),
    },
    "dsub-schedule": {
        "base": ("DSUB", 30, OLD + " --deploy"),
        "bases1": ("DSUB", 30, OLD + " --seed 1"),
        "lr3e40": ("DSUB", 30, "--lr 3e-3 --epochs 40 --patience 40"),  # the card's now
        "lr3e40s1": ("DSUB", 30, "--lr 3e-3 --epochs 40 --patience 40 --seed 1"),
    },
}


def main() -> None:
    """Print the markdown table of the folder named on the command line."""
    folder = sys.argv[1]
    print(
        "| run | card, insertions | arguments | train / val / test RMSE (mm) | test p95 (mm)"
        " | passes (gate, mm) | training s |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, (card, insertions, args) in RUNS[folder].items():
        m = json.loads((HERE / folder / f"{name}.json").read_text())["metrics"]
        keys = ("train_rmse_mm", "val_rmse_mm", "test_rmse_mm")
        figures = " / ".join(f"{m[k]:.4f}" for k in keys)
        passes = "yes" if m["passes_gate"] else "no"
        print(
            f"| `{name}` | {card}, {insertions} | `{args}` | {figures} | {m['test_p95_mm']:.4f}"
            f" | {passes} ({m['gate_threshold_mm']:.4f}) | {m['train_seconds']:.0f} |"
        )


if __name__ == "__main__":
    main()
