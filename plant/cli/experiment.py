"""``vsplant experiment``: Table I and Fig. 7 of the paper, reproduced on the simulated plant."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from plant.errors import ExperimentError
from plant.workflows.experiment import summarise_all, table_markdown, write_report
from plant.workflows.experiment._run import ExperimentSettings, run_component, timing_model
from plant.workflows.experiment._servo_setup import load_servo_model
from vsdata.cards import load_card
from vsdata.progress import Progress


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``experiment`` to ``vsplant``."""
    p = subparsers.add_parser(
        "experiment",
        help="reproduce Table I / Fig. 7: insertions with and without servoing",
        description=__doc__,
    )
    p.add_argument("--cards", default="PH,LED,C1,DSUB,C2", help="comma-separated card names")
    p.add_argument("--trials", type=int, default=20, help="trials per component (default 20)")
    p.add_argument("--registry", help="model registry (default: $PEGVS_REGISTRY or its default)")
    p.add_argument("--alias", default="deployed", help="alias of the model to servo with")
    p.add_argument(
        "--out", required=True, type=Path, help="directory for table.md, results.json, fig7.png"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the initial errors and variations")
    p.add_argument("--iters", type=int, default=3, help="servo iterations (default 3)")
    p.add_argument("--tolerance-mm", type=float, default=0.1, help="spiral tolerance (default 0.1)")
    p.add_argument(
        "--error-mm", type=float, default=1.0, help="initial error disc radius (default 1)"
    )
    p.add_argument(
        "--inference-ms",
        type=float,
        default=None,
        help="charge this per forward pass instead of the measured time (deterministic runs)",
    )
    p.add_argument("--no-servo", action="store_true", help="spiral search only (no model needed)")
    p.add_argument("--json", action="store_true", help="print the summaries as JSON on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the experiment, write the report, print the table."""
    names = [c.strip() for c in args.cards.split(",") if c.strip()]
    if not names:
        raise ExperimentError("--cards names no card")
    if args.trials < 1 or args.iters < 1 or args.tolerance_mm <= 0 or args.error_mm < 0:
        raise ExperimentError(
            "--trials and --iters must be >= 1, --tolerance-mm > 0, --error-mm >= 0"
        )
    cards = [load_card(n) for n in names]
    settings = ExperimentSettings(
        trials=args.trials,
        initial_error_radius=args.error_mm * 1e-3,
        n_iters=args.iters,
        tolerance=args.tolerance_mm * 1e-3,
        seed=args.seed,
        inference_time=None if args.inference_ms is None else args.inference_ms * 1e-3,
    )
    models = {}
    if not args.no_servo:
        for card in cards:  # fail before any trial runs when a model is missing
            models[card.name] = load_servo_model(card.name, args.registry, args.alias)
    trials = []
    with Progress(
        len(cards) * args.trials, "experiment", unit="trials", enabled=not args.quiet
    ) as bar:
        for card in cards:
            regressor, geometry = models.get(card.name, (None, None))
            trials += run_component(
                card,
                regressor,
                geometry,
                settings,
                progress=lambda: bar.update(1),
            )
    timing = timing_model(cards[0], settings)
    config = {
        "cards": names,
        "trials": args.trials,
        "seed": args.seed,
        "iters": args.iters,
        "tolerance_mm": args.tolerance_mm,
        "error_mm": args.error_mm,
        "models": {name: m[0].ref for name, m in models.items()},
        "registry": str(args.registry) if args.registry else None,
    }
    paths = write_report(trials, args.out, timing, config)
    if args.json:
        summaries = summarise_all(trials)
        out = {m: {c: s.to_dict() for c, s in by.items()} for m, by in summaries.items()}
        json.dump(
            {"summaries": out, "files": {k: str(v) for k, v in paths.items()}}, sys.stdout, indent=2
        )
        print()
    else:
        print(table_markdown(trials, timing))
        print(f"\nwrote {paths['table']}, {paths['results']}, {paths['fig7']}", file=sys.stderr)
    return 0
