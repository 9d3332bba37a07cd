"""``vsdata build --source sim``: the simulated cell as a dataset source.

It collects in one process (:func:`plant.workflows.collect.collect`) or, with ``--ray`` or
``--workers``, on a fleet of actors (:mod:`plant.fleet.collect`); it sits above both, so
neither imports the other's caller.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from plant.errors import ConditionsError
from plant.sim.conditions import add_conditions_argument, parse_world
from plant.workflows.collect import collect, with_resolution
from vsdata.cards import load_card
from vsdata.errors import SourceError, VsdataError


class SimSource:
    """``vsdata build --source sim``: spiral-search insertions in the MuJoCo plant."""

    name = "sim"
    help = (
        "simulated cell: a spiral-search insertion per plant variation, then crops at offsets"
        " sampled around the success position (--card, --insertions, --samples, --seed)"
    )

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        """``--card`` (required), ``--insertions``, ``--samples``, ``--seed``, ``--resolution``,
        ``--val``, ``--test``, ``--conditions``, ``--append``, ``--eye-in-hand``."""
        parser.add_argument("--card", required=True, metavar="CARD", help="card name or .toml")
        add_conditions_argument(parser)
        parser.add_argument(
            "--insertions", type=int, default=None, help="insertions (default: the card's)"
        )
        parser.add_argument(
            "--samples", type=int, default=None, help="samples per insertion (default: the card's)"
        )
        parser.add_argument("--seed", type=int, default=0, help="build seed (default 0)")
        parser.add_argument(
            "--resolution", type=int, default=None, help="crop pixels r (default: the card's)"
        )
        parser.add_argument(
            "--val",
            type=float,
            default=None,
            help="validation fraction of the insertion split (default: the card's; 0: none)",
        )
        parser.add_argument(
            "--test",
            type=float,
            default=None,
            help="test fraction of the insertion split, held out of training and selection;"
            " the deploy gate is measured on it (default: the card's; 0: none)",
        )
        parser.add_argument(
            "--append",
            action="store_true",
            help="continue the dataset at --out (a build that was interrupted or gave up, or"
            " one grown to more --insertions): it must be this card's, with the same"
            " --resolution, --samples, --seed, --conditions and --eye-in-hand (else exit 2,"
            " nothing changed);"
            " its insertions are kept and the result equals one uninterrupted build",
        )
        parser.add_argument(
            "--eye-in-hand",
            action="store_true",
            help="collect in the coarse stage's cell: the card's eye-in-hand camera on the"
            " flange and, in a world with lights, its lamps and the cell's lights dimmed per"
            " capture, which the fixed cameras see too (one process; not with --ray)",
        )
        from plant.fleet.collect import MAX_RESPAWNS
        from vsdata.fleet import add_ray_arguments

        add_ray_arguments(
            parser,
            workers="collecting actors with --ray (default 2); a worker that dies is replaced"
            f" (at most {MAX_RESPAWNS} times per worker), then the build stops with exit 1,"
            " keeping every committed insertion, and prints the --append command that resumes it",
        )

    def build(self, args: argparse.Namespace, out: Path, progress: bool) -> dict[str, Any]:
        """Collect into ``out``; bad arguments raise :class:`vsdata.errors.SourceError`."""
        try:
            card = load_card(args.card)
        except VsdataError as exc:
            raise SourceError(str(exc)) from None
        card = with_resolution(card, args.resolution)
        insertions = card.collection.insertions if args.insertions is None else args.insertions
        samples = card.collection.samples if args.samples is None else args.samples
        if args.seed < 0:
            raise SourceError(f"--seed must be >= 0, got {args.seed}")
        try:
            world = parse_world(args.conditions)
        except ConditionsError as exc:
            raise SourceError(f"--conditions: {exc}") from None
        fleet = getattr(args, "ray", None) is not None or getattr(args, "workers", None) is not None
        if args.eye_in_hand and fleet:
            raise SourceError("--eye-in-hand collects in one process: drop --ray and --workers")
        if args.eye_in_hand and card.eye_in_hand is None:
            raise SourceError(f"--eye-in-hand: card {card.name!r} has no [eye_in_hand] section")
        build: dict[str, Any] = {
            "insertions": insertions,
            "samples": samples,
            "seed": args.seed,
            "val": args.val,
            "test": args.test,
            "world": world,
            "append": args.append,
        }
        if fleet:
            from plant.fleet.collect import build_from_args

            return build_from_args(args, card, out, progress, **build)
        return collect(card, out, progress=progress, eye_in_hand=args.eye_in_hand, **build)
