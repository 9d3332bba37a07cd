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
from plant.sim.conditions import add_conditions_argument, parse_world
from plant.workflows.cell_thread import CELL_NICENESS
from plant.workflows.configure import ConfigureSettings, DriftEvent, LoopReport, configure
from vsdata.cards import load_card


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``configure`` to ``vsplant``."""
    p = subparsers.add_parser(
        "configure",
        help="autonomous configuration: collect, train concurrently, switch servoing on",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--card", default=None, help="card name or file")
    p.add_argument(
        "--cards",
        default=None,
        metavar="A,B,...",
        help="configure several cards (e.g. PH,LED,C1,DSUB,C2), each into --data DIR/CARD and"
        " one --registry: one after another, or with --ray as actors, --workers at once",
    )
    p.add_argument("--registry", required=True, type=Path, help="model registry directory")
    p.add_argument("--data", required=True, type=Path, help="dataset directory (created or grown)")
    p.add_argument(
        "--max-insertions",
        type=int,
        default=None,
        help="insertions of the run at most (default: the card's collection plus"
        " --servo-insertions, at least 40)",
    )
    p.add_argument(
        "--min-insertions",
        type=int,
        default=None,
        help="insertions before the first training (default: the card's [collection]"
        " first_training, else half its collection, the paper's 10 for a card of 20)",
    )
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
    p.add_argument(
        "--cell-niceness",
        type=int,
        default=CELL_NICENESS,
        metavar="N",
        help="CPU niceness of the simulated cell's thread, so that a training beside it gets"
        f" the cores first, as beside a real robot (0..19, default {CELL_NICENESS}; 0: equal"
        " shares; Linux)",
    )
    d = p.add_argument_group(
        "drift",
        "A one-sided CUSUM of the servoed insertions' retrospective residual r (where the"
        " spiral inserted minus where the servo put the part): S = max(0, S + r - k), drift"
        " when S > h; servoing then stops and collection resumes.  With the defaults (k ="
        " clearance/4, h = clearance/2) two insertions beyond clearance/2, or one beyond"
        " 3/4 of it, or a failed one, raise it.",
    )
    d.add_argument(
        "--drift-at",
        type=int,
        default=None,
        metavar="N",
        help="simulate a change of the cell from this run's N-th insertion on (0: the first;"
        " counted in this run, whatever the dataset holds already)",
    )
    d.add_argument(
        "--drift-kind",
        choices=("camera", "lighting"),
        default="camera",
        help="camera: camera 0 knocked 3 mm sideways and 1 mm down; lighting: light gain x 0.3",
    )
    d.add_argument(
        "--drift-allowance",
        type=float,
        default=0.25,
        metavar="K",
        help="CUSUM allowance k as a fraction of the clearance (default 0.25)",
    )
    d.add_argument(
        "--drift-level",
        type=float,
        default=0.5,
        metavar="H",
        help="CUSUM alarm level h as a fraction of the clearance (default 0.5)",
    )
    d.add_argument(
        "--trust-radius",
        type=float,
        default=0.5,
        metavar="F",
        help="after the servo, search this fraction of the clearance around the servoed"
        " position, then from the nominal estimate like a spiral-only insertion (default 0.5;"
        " 0: the whole search around the servoed position)",
    )
    p.add_argument(
        "--train-arg",
        action="append",
        default=[],
        metavar="ARG",
        help="extra argument passed to `vszoo train` (repeatable, e.g. --train-arg=--epochs=30)",
    )
    p.add_argument(
        "--device",
        choices=("auto", "cpu", "cuda"),
        default=None,
        help="where the trainings run (default: the card's [training] device, else auto)",
    )
    add_conditions_argument(p)
    p.add_argument(
        "--eye-in-hand",
        action="store_true",
        help="collect in the coarse stage's cell (the card's eye-in-hand camera and, with"
        " lights, its lamps and dimming, which the fixed cameras see): the in-plane model of"
        " the chain (one card; not with --ray)",
    )
    from vsdata.fleet import add_ray_arguments

    add_ray_arguments(p, workers="card loops at once with --ray (default 2)")
    p.add_argument("--json", action="store_true", help="print the loop report as JSON on stdout")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the loop; exit 0 when servoing is on at the end, 1 when it never passed the gate."""
    if (args.card is None) == (args.cards is None):
        raise ExperimentError("give one of --card CARD or --cards A,B,...")
    if args.eye_in_hand and (args.cards is not None or args.ray is not None):
        raise ExperimentError("--eye-in-hand configures one card in one process: use --card")
    if args.cards is not None or args.ray is not None:
        from plant.fleet.configure import run_cards

        return run_cards(args, _settings(args))
    from vsdata.fleet import check_workers

    check_workers(args)  # --workers needs --ray
    card = load_card(args.card)
    if args.eye_in_hand and card.eye_in_hand is None:
        raise ExperimentError(f"--eye-in-hand: card {card.name!r} has no [eye_in_hand] section")
    settings = _settings(args)
    report = configure(
        card, args.registry, args.data, settings, log=lambda m: print(m, file=sys.stderr)
    )
    return _report(args, report)


def _settings(args: argparse.Namespace) -> ConfigureSettings:
    """The loop's settings from the command line (bad values: ExperimentError, exit 2)."""
    world = parse_world(args.conditions)  # ConditionsError: exit 2, nothing written
    for name in ("max_insertions", "min_insertions", "retrain_every"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise ExperimentError(f"--{name.replace('_', '-')} must be >= 1")
    for name in ("drift_allowance", "drift_level"):
        if not getattr(args, name) > 0:
            raise ExperimentError(f"--{name.replace('_', '-')} must be > 0")
    if args.drift_at is not None and args.drift_at < 0:
        raise ExperimentError("--drift-at must be >= 0")
    if not args.trust_radius >= 0:
        raise ExperimentError("--trust-radius must be >= 0")
    if not 0 <= args.cell_niceness <= 19:
        raise ExperimentError(f"--cell-niceness must be within 0..19, got {args.cell_niceness}")
    settings = ConfigureSettings(
        max_insertions=args.max_insertions,
        min_insertions=args.min_insertions,
        retrain_every=args.retrain_every,
        servo_insertions=args.servo_insertions,
        samples=args.samples,
        max_collected=args.max_collected,
        seed=args.seed,
        drift_allowance=args.drift_allowance,
        drift_level=args.drift_level,
        trust_radius=args.trust_radius or None,
        drift_at=args.drift_at,
        drift_kind=args.drift_kind,
        train_args=tuple(args.train_arg) + (("--device", args.device) if args.device else ()),
        world=world.name,
        eye_in_hand=args.eye_in_hand,
        cell_niceness=args.cell_niceness,
    )
    return settings


def _report(args: argparse.Namespace, report: LoopReport) -> int:
    """Print one card's loop report; 0 when servoing is on at the end, else 1."""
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
        run = {r["index"]: r["run_insertion"] for r in report.insertions}
        for e in report.drift_events:
            print(_drift_line(e, run))
        print(f"deployed: {report.deployed or 'none'}")
    return 0 if report.deployed else 1


def _drift_line(e: DriftEvent, run: dict[int, int]) -> str:
    """One drift event of the summary: delay and the cell time it cost, at the run's
    insertion numbers (those of --drift-at) with the dataset's indices beside them."""
    line = (
        f"drift detected at insertion {run[e.detected_at]} (index {e.detected_at}), onset"
        f" {run[e.onset]} ({e.onset_source}): {e.servoed} servoed insertion(s) to detect,"
        f" {e.time_s:.1f} s of cell time"
    )
    if e.time_lost_s is not None and e.reference_s is not None:
        line += f", {e.time_lost_s:.1f} s lost against {e.reference_s:.2f} s per normal servoed one"
    else:
        line += ", time lost unknown (no normal servoed insertion in this run)"
    if e.over_spiral_s is not None and e.spiral_reference_s is not None:
        line += f", {e.over_spiral_s:+.1f} s against {e.spiral_reference_s:.2f} s spiral-only"
    return line
