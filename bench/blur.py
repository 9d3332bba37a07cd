"""Benchmark: does a model trained on still images hold up on motion-blurred ones?

For each card, the deployed model of ``--registry`` (trained on still crops) regresses
the in-plane error from crops of unseen plant variations (seeds above the experiment's
base) at positions drawn like the collection's samples (uniform in a disc of the card's
``offset_radius``, 0.2 mm to ``offset_depth`` above the true insertion position), each
captured twice: still, and as an exposure while the TCP sweeps through it — the card's
``subframes`` renders along a straight sweep of up to ``--sweep-mm`` (uniform length,
in-plane direction uniform, plus the same share along ``l``; the continuous servo moves
at up to ~20 mm/s, 0.3 mm over a 15 ms exposure), centred on the still pose.  The error
of each estimate is against the simulator's truth at the middle of the exposure (the
pose the servo applies it to).  The figure is the RMSE of the in-plane error, blurred
over still, on the same poses.

Prints the figures and writes ``bench/blur.json``.

    python bench/blur.py --registry out/zoo [--cards LED,...] [--variations 6]
                         [--samples 25] [--sweep-mm 0.4]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from plant.cell.servo_model import load_servo
from plant.sim.physics import Plant
from plant.sim.variation import sample_variation
from plant.workflows.experiment._run import TRIAL_SEED_BASE
from vsdata.cards import load_card
from vsdata.labels import error_from_labels, in_plane_distance

HERE = Path(__file__).resolve().parent
SEED_OFFSET = 7_000_000
"""Variation seeds ``TRIAL_SEED_BASE + SEED_OFFSET + k``: seen by no collection or run."""


def bench_card(
    name: str, registry: str, variations: int, samples: int, sweep: float, subframes: int
) -> dict[str, Any]:
    """Still and blurred in-plane errors of ``name``'s deployed model on the same poses."""
    card = load_card(name)
    model = load_servo(f"{name}@deployed", registry)
    model.require_card(card)
    g = model.geometry
    rng = np.random.default_rng(0)
    still, blurred, lengths = [], [], []
    for k in range(variations):
        plant = Plant(card, sample_variation(card, TRIAL_SEED_BASE + SEED_OFFSET + k, "none"))
        truth = plant.true_success_tcp
        l_vec = plant.l
        for _ in range(samples):
            rho = card.collection.offset_radius * np.sqrt(rng.uniform())
            phi = rng.uniform(0, 2 * np.pi)
            height = rng.uniform(0.2e-3, card.collection.offset_depth)
            pose = truth + np.array([rho * np.cos(phi), rho * np.sin(phi), 0.0]) - l_vec * height
            psi = rng.uniform(0, 2 * np.pi)
            length = rng.uniform(0, sweep)
            d = length * np.array([np.cos(psi), np.sin(psi), 0.0]) - l_vec * 0.3 * length
            e_true = truth - pose
            e_true = e_true - (e_true @ l_vec) * l_vec
            plant.place(pose)
            crops = [plant.crops()]
            plant.begin_exposure()
            for j in range(subframes):
                plant.place(pose + d * ((j + 0.5) / subframes - 0.5))
                plant.add_subframe()
            crops.append(plant.end_exposure())
            for out, c in zip((still, blurred), crops, strict=True):
                y = np.asarray(model.regressor(c), dtype=np.float64)
                e = error_from_labels(y, g.U, g.f, g.z, g.r)
                out.append(in_plane_distance(e - e_true, l_vec))
            lengths.append(float(np.linalg.norm(d)))
        plant.close()
    s, b = np.asarray(still), np.asarray(blurred)
    clearance_half = card.clearance / 2
    return {
        "card": name,
        "model": str(model.ref),
        "subframes": subframes,
        "samples": int(s.size),
        "mean_sweep_mm": 1e3 * float(np.mean(lengths)),
        "still_rmse_mm": 1e3 * float(np.sqrt(np.mean(s**2))),
        "blurred_rmse_mm": 1e3 * float(np.sqrt(np.mean(b**2))),
        "ratio_blurred_to_still": float(np.sqrt(np.mean(b**2)) / np.sqrt(np.mean(s**2))),
        "still_beyond_half_clearance": float(np.mean(s > clearance_half)),
        "blurred_beyond_half_clearance": float(np.mean(b > clearance_half)),
    }


def main() -> None:
    """Run every card, print the figures, write bench/blur.json."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--registry", required=True)
    parser.add_argument("--cards", default="PH,LED,C1,DSUB,C2")
    parser.add_argument("--variations", type=int, default=6)
    parser.add_argument("--samples", type=int, default=25)
    parser.add_argument("--sweep-mm", type=float, default=0.4)
    parser.add_argument("--subframes", type=int, default=None, help="default: the card's")
    args = parser.parse_args()
    rows = []
    print(
        f"== still-trained models on blurred crops: {args.variations} unseen variations x"
        f" {args.samples} poses per card, sweeps up to {args.sweep_mm:g} mm"
    )
    for name in args.cards.split(","):
        k = args.subframes or load_card(name).cameras.subframes
        sweep = args.sweep_mm * 1e-3
        row = bench_card(name, args.registry, args.variations, args.samples, sweep, k)
        rows.append(row)
        print(
            f"  {name} ({row['model']}, {k} sub-frames, mean sweep {row['mean_sweep_mm']:.2f} mm):"
            f" RMSE still {row['still_rmse_mm']:.3f} mm, blurred {row['blurred_rmse_mm']:.3f} mm"
            f" (x{row['ratio_blurred_to_still']:.2f}); beyond clearance/2:"
            f" {row['still_beyond_half_clearance']:.1%}"
            f" / {row['blurred_beyond_half_clearance']:.1%}"
        )
    result = {
        "registry": args.registry,
        "variations": args.variations,
        "samples_per_variation": args.samples,
        "sweep_mm": args.sweep_mm,
        "cards": rows,
        "load_average": list(os.getloadavg()),
    }
    path = HERE / "blur.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=2) + "\n")
    os.replace(tmp, path)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
