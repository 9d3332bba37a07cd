"""``vsplant configure``: the autonomous configuration of Fig. 2 for one component.

Spiral-only insertions collect self-supervised data into --data while a
trainer runs concurrently on the growing dataset; when a model passes the
card's deploy gate it becomes ``COMPONENT@deployed`` in --registry and the
cell servos from then on, watching for drift.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from plant.errors import ExperimentError
from plant.workflows.configure import ConfigureSettings, configure
from vsdata.cards import load_card


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``configure`` to ``vsplant``."""
    p = subparsers.add_parser(
        "configure",
        help="autonomous configuration: collect, train concurrently, switch servoing on",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--card", required=True, help="card name or file")
    p.add_argument("--registry", required=True, type=Path, help="model registry directory")
    p.add_argument("--data", required=True, type=Path, help="dataset directory (created or grown)")
    p.add_argument("--max-insertions", type=int, default=40)
    p.add_argument("--min-insertions", type=int, default=10, help="insertions before training")
    p.add_argument("--retrain-every", type=int, default=4, help="new insertions per retraining")
    p.add_argument(
        "--servo-insertions", type=int, default=10, help="stop after this many servoed insertions"
    )
    p.add_argument("--samples", type=int, default=None, help="samples per insertion (card)")
    p.add_argument(
        "--max-collected",
        type=int,
        default=None,
        help="collect at most this many insertions, then wait for the training",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--drift-at", type=int, default=None, help="change the cell at this insertion")
    p.add_argument("--drift-kind", choices=("camera", "lighting"), default="camera")
    p.add_argument("--drift-window", type=int, default=5)
    p.add_argument("--drift-factor", type=float, default=2.0)
    p.add_argument(
        "--train-arg",
        action="append",
        default=[],
        metavar="ARG",
        help="extra argument passed to `vszoo train` (repeatable, e.g. --train-arg=--epochs=30)",
    )
    p.add_argument("--json", action="store_true", help="print the loop report as JSON on stdout")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the loop; exit 0 when servoing is on at the end, 1 when it never passed the gate."""
    card = load_card(args.card)
    for name in ("max_insertions", "min_insertions", "retrain_every", "drift_window"):
        if getattr(args, name) < 1:
            raise ExperimentError(f"--{name.replace('_', '-')} must be >= 1")
    settings = ConfigureSettings(
        max_insertions=args.max_insertions,
        min_insertions=args.min_insertions,
        retrain_every=args.retrain_every,
        servo_insertions=args.servo_insertions,
        samples=args.samples,
        max_collected=args.max_collected,
        seed=args.seed,
        drift_window=args.drift_window,
        drift_factor=args.drift_factor,
        drift_at=args.drift_at,
        drift_kind=args.drift_kind,
        train_args=tuple(args.train_arg),
    )
    report = configure(
        card, args.registry, args.data, settings, log=lambda m: print(m, file=sys.stderr)
    )
    if args.json:
        json.dump(report.as_dict(), sys.stdout, indent=2)
        print()
    else:
        served = [r for r in report.insertions if r["servo"]]
        plain = [r for r in report.insertions if not r["servo"]]
        for label, rows in (("spiral only", plain), ("servo + spiral", served)):
            if rows:
                mean_t = sum(r["time"]["total"] for r in rows) / len(rows)
                ok = sum(r["success"] for r in rows)
                print(f"{label}: {len(rows)} insertions, {ok} inserted, mean {mean_t:.2f} s")
        print(f"deployed: {report.deployed or 'none'}")
    return 0 if report.deployed else 1
