"""Benchmark: what each lever of issue 15 gains on the servoed insertion time.

The levers are the card keys of the faster insertion (``[robot]`` ``exposure_time`` as a
strobe, ``guard_height``, ``in_hole_speed`` with ``entry_depth``, ``declare_depth``,
``direct_descent``; ``[cameras] subframes``).  The baseline is each shipped card with
every lever taken out (the card of before: an 80 ms exposure, the search's default
descent); each variant adds one lever to it, and ``all`` is the shipped card.  Every
variant runs the same experiment draws (``plant.workflows.experiment``: seed, trials per
card, the clean-world models of ``--registry``, a fixed inference time) with the
stop-and-go and the continuous servo; the figures are mean insertion times, success and
the share at the centre, and each variant's time as a ratio to the same servo's baseline
measured in the same run.

Prints the figures and writes ``bench/levers.json``.

    python bench/levers.py --registry out/zoo [--cards PH,LED,C1,DSUB,C2] [--trials 10]
                           [--conditions none] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from plant.workflows.experiment._arms import Arm, load_models
from plant.workflows.experiment._run import run_component
from plant.workflows.experiment._settings import ExperimentSettings
from vsdata.cards import load_card

HERE = Path(__file__).resolve().parent
BASE_EXPOSURE = '"80 ms"'
"""The exposure of the cards before the strobe."""
LEVERS: dict[str, tuple[str, ...]] = {
    "strobe": ("exposure_time",),
    "stand-off": ("guard_height",),
    "in-hole speed": ("in_hole_speed", "entry_depth"),
    "declared depth": ("declare_depth",),
    "direct descent": ("direct_descent",),
}
"""Each lever and the card keys it consists of."""
_KEYS = ("guard_height", "in_hole_speed", "entry_depth", "declare_depth", "direct_descent")
STOP_AND_GO = Arm("stop-and-go", ("servo", "spiral"), {"servo": "CARD@deployed"})
CONTINUOUS = Arm("continuous", ("continuous", "spiral"), {"continuous": "CARD@deployed"})


def variant(text: str, keep: tuple[str, ...]) -> str:
    """The card ``text`` with every lever's key taken out but those in ``keep``."""
    lines = []
    for line in text.splitlines():
        key = line.split("=")[0].strip()
        if key in _KEYS and key not in keep:
            continue
        if key == "subframes" and "subframes" not in keep:
            continue
        if key == "exposure_time" and "exposure_time" not in keep:
            line = re.sub(r"=.*$", f"= {BASE_EXPOSURE}", line)
        lines.append(line)
    return "\n".join(lines) + "\n"


def run_variant(
    folder: Path, cards: list[str], arms: list[Arm], settings: ExperimentSettings, registry: str
) -> dict[str, Any]:
    """Mean time, success and share at the centre per arm, over every card's trials."""
    out: dict[str, Any] = {}
    trials = []
    for name in cards:
        card = load_card(folder / f"{name}.toml")
        models = load_models(arms, card, registry)
        trials += run_component(card, arms, models, settings)
    for arm in arms:
        mine = [t for t in trials if t.arm == arm.name]
        out[arm.name] = {
            "trials": len(mine),
            "mean_time_s": float(np.mean([t.insertion_time for t in mine])),
            "success": float(np.mean([t.success for t in mine])),
            "at_centre": float(np.mean([t.success and t.attempts == 1 for t in mine])),
            "true_residual_mm": float(
                np.mean([t.true_residual for t in mine if t.true_residual is not None]) * 1e3
            ),
            "breakdown_s": {
                k: float(np.mean([t.breakdown[k] for t in mine])) for k in mine[0].breakdown
            },
        }
    return out


def main() -> None:
    """Run every variant, print the figures, write bench/levers.json."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--registry", required=True)
    parser.add_argument("--cards", default="PH,LED,C1,DSUB,C2")
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--conditions", default="none")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--inference-ms", type=float, default=2.0)
    args = parser.parse_args()
    cards = args.cards.split(",")
    settings = ExperimentSettings(
        trials=args.trials,
        seed=args.seed,
        world=args.conditions,
        inference_time=args.inference_ms * 1e-3,
    )
    variants: dict[str, tuple[str, ...]] = {"baseline": ()}
    variants.update(LEVERS)
    variants["all"] = (*(k for keys in LEVERS.values() for k in keys), "subframes")
    results: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="bench_levers_") as tmp:
        for name, keep in variants.items():
            folder = Path(tmp) / name.replace(" ", "_")
            folder.mkdir()
            for c in cards:
                text = load_card(c).path.read_text()
                (folder / f"{c}.toml").write_text(variant(text, keep))
            arms = [STOP_AND_GO, CONTINUOUS]
            results[name] = run_variant(folder, cards, arms, settings, args.registry)
            results[name]["keys"] = list(keep)
    print(
        f"== issue 15's levers: {', '.join(cards)}, {args.trials} trials per card,"
        f" world {args.conditions}, seed {args.seed}, {args.inference_ms:g} ms per inference"
    )
    for arm in ("stop-and-go", "continuous"):
        base = results["baseline"][arm]["mean_time_s"]
        for name, r in results.items():
            row = r[arm]
            row["ratio_to_baseline"] = row["mean_time_s"] / base
            print(
                f"  {arm:12s} {name:15s} {row['mean_time_s']:.3f} s"
                f" (x{row['ratio_to_baseline']:.2f}, {row['mean_time_s'] - base:+.3f} s)"
                f"  inserted {row['success']:.0%}, at centre {row['at_centre']:.0%},"
                f" true residual {row['true_residual_mm']:.3f} mm"
            )
    result = {
        "cards": cards,
        "trials_per_card": args.trials,
        "world": args.conditions,
        "seed": args.seed,
        "inference_ms": args.inference_ms,
        "registry": args.registry,
        "variants": results,
        "load_average": list(os.getloadavg()),
    }
    path = HERE / "levers.json"
    tmp_path = path.with_suffix(".json.tmp")
    tmp_path.write_text(json.dumps(result, indent=2) + "\n")
    os.replace(tmp_path, path)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
