"""``vsplant experiment``: Table I and Fig. 7 of the paper, reproduced on the simulated plant.

Every arm inserts on the same draws of each card (initial error and plant
variation per trial index).  An arm is ``NAME: STAGE[(MODEL)] > ... > SEARCH``;
``CARD`` in a model reference is the card of the trial.  The default arms are
the paper's two: ``"vs: servo(CARD@deployed) > spiral"`` and ``"no vs: spiral"``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from plant.errors import ExperimentError
from plant.sim.conditions import add_conditions_argument, parse_world
from plant.workflows.experiment import (
    DEFAULT_ARMS,
    POSITIONING_STAGES,
    SEARCH_STAGES,
    Arm,
    ExperimentSettings,
    load_models,
    results_record,
    run_component,
    table_markdown,
    timing_model,
    write_report,
)
from plant.workflows.experiment._arms import check_arms, resolved_refs
from vsdata.cards import load_card
from vsdata.progress import Progress


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``experiment`` to ``vsplant``."""
    p = subparsers.add_parser(
        "experiment",
        help="reproduce Table I / Fig. 7: arms (with and without servoing) on the same draws",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--cards", default="PH,LED,C1,DSUB,C2", help="comma-separated card names")
    p.add_argument("--trials", type=int, default=20, help="trials per card (default 20)")
    p.add_argument("--registry", help="model registry (default: $PEGVS_REGISTRY or its default)")
    p.add_argument(
        "--arm",
        dest="arms",
        action="append",
        metavar="SPEC",
        help="an arm, e.g. 'vs: servo(CARD@deployed) > spiral' or 'no vs: spiral'; repeat for"
        " more (default: those two). Stages: "
        f"{', '.join(POSITIONING_STAGES)} (positioning), {', '.join(SEARCH_STAGES)} (search)",
    )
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
        "--max-time",
        type=float,
        default=None,
        help="simulated seconds after which a trial counts as failed (default 3600)",
    )
    p.add_argument(
        "--inference-ms",
        type=float,
        default=None,
        help="charge this per forward pass instead of the measured time (deterministic runs)",
    )
    add_conditions_argument(p)
    p.add_argument("--json", action="store_true", help="print results.json on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the experiment, write the report, print the table."""
    names = [c.strip() for c in args.cards.split(",") if c.strip()]
    if not names:
        raise ExperimentError("--cards names no card")
    if len(set(names)) != len(names):
        raise ExperimentError(f"--cards names a card twice: {args.cards}")
    world = parse_world(args.conditions)  # ConditionsError: exit 2, nothing written
    arms = DEFAULT_ARMS if not args.arms else tuple(Arm.parse(s) for s in args.arms)
    check_arms(arms)
    extra = {} if args.max_time is None else {"max_time": args.max_time}
    settings = ExperimentSettings(
        trials=args.trials,
        initial_error_radius=args.error_mm * 1e-3,
        n_iters=args.iters,
        tolerance=args.tolerance_mm * 1e-3,
        seed=args.seed,
        inference_time=None if args.inference_ms is None else args.inference_ms * 1e-3,
        world=world.name,
        **extra,
    )
    cards = [load_card(n) for n in names]
    # every model of every arm on every card, before any trial runs
    models = {card.name: load_models(arms, card, args.registry) for card in cards}
    trials = []
    with Progress(
        len(cards) * args.trials, "experiment", unit="trials", enabled=not args.quiet
    ) as bar:
        for card in cards:
            trials += run_component(
                card, arms, models[card.name], settings, progress=lambda: bar.update(1)
            )
    timing = timing_model(cards, arms, models, settings)
    config = {
        "cards": names,
        "arms": [a.spec() for a in arms],
        "settings": settings.to_dict(),
        "models": {name: resolved_refs(m) for name, m in models.items()},
        "registry": str(args.registry) if args.registry else None,
    }
    paths = write_report(trials, args.out, timing, config, arms)
    if args.json:
        record = results_record(trials, timing, config, arms)
        record["files"] = {k: str(v) for k, v in paths.items()}
        json.dump(record, sys.stdout, indent=2, allow_nan=False)
        print()
    else:
        print(table_markdown(trials, timing, arms))
        print(f"\nwrote {paths['table']}, {paths['results']}, {paths['fig7']}", file=sys.stderr)
    return 0
