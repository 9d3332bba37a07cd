"""Print the table of results/configure/README.md from the summaries in this folder.

Each summary is the ``--json`` output of one ``vszoo train`` run (``RUNS`` gives its
arguments) on the first 10 or 20 insertions of one C1 configure run's data.
"""

from __future__ import annotations

import json
from pathlib import Path

HERE = Path(__file__).resolve().parent
COMMON = "--card C1 --no-leaky-contrast --quiet --json"
OLD = "--lr 1e-3 --epochs 60 --patience 60"  # the card's schedule when these ran (fb3a603)
NEW = "--lr 3e-3 --epochs 120 --patience 120"  # the card's since 259167e
RUNS = {  # summary: (insertions, the arguments beside COMMON)
    "base": (10, OLD),
    "e120": (10, "--lr 1e-3 --epochs 120 --patience 120"),
    "lr3": (10, "--lr 3e-3 --epochs 60 --patience 60"),
    "lr3s1": (10, "--lr 3e-3 --epochs 60 --patience 60 --seed 1"),
    "lr3e120": (10, NEW),
    "lr3e120s1": (10, NEW + " --seed 1"),
    "b32lr3": (10, "--lr 3e-3 --epochs 60 --patience 60 --batch-size 32"),
    "b32lr3s1": (10, "--lr 3e-3 --epochs 60 --patience 60 --batch-size 32 --seed 1"),
    "kp16": (10, OLD + " --arch-option keypoints=16"),
    "noaug": (10, OLD + " --no-augment"),
    "base-20": (20, OLD),
    "lr3-20": (20, "--lr 3e-3 --epochs 60 --patience 60"),
}


def main() -> None:
    """Print the markdown table."""
    print(
        "| run | insertions | arguments | train / val / test RMSE (mm) | test p95 (mm) | passes |"
    )
    print("|---|---|---|---|---|---|")
    for name, (insertions, args) in RUNS.items():
        m = json.loads((HERE / f"{name}.json").read_text())["metrics"]
        figures = " / ".join(
            f"{m[k]:.4f}" for k in ("train_rmse_mm", "val_rmse_mm", "test_rmse_mm")
        )
        passes = "yes" if m["passes_gate"] else "no"
        print(
            f"| `{name}` | {insertions} | `{args}` | {figures}"
            f" | {m['test_p95_mm']:.4f} | {passes} (gate {m['gate_threshold_mm']:.4f}) |"
        )


if __name__ == "__main__":
    main()
