"""``vsplant record`` and ``vsplant replay``: ROS bags of the simulated cell; the servo on them.

``record`` runs the collection of the sim source (spiral search, or the servo
then the spiral search, then the sampling after each success) and logs it as
a ROS 2 (mcap or sqlite3) or ROS 1 bag with the layout of
``plant/bags/TOPICS.md``.  ``replay`` feeds a bag's logged captures to the
servo controller (stop-and-go, or continuous along the logged robot) and reports,
per servo iteration, its correction against the logged one and against the offset
known from the later success (JSON + PNG).

``record --controller pbvs --pose-model REF --pose-registry R`` logs PBVS runs of a pose
model instead (the eye-in-hand captures, the turning TCP's poses, each servo step), and
``replay --controller pbvs`` runs the same PoseServo on the logged images and TCP poses,
comparing every estimate and step with the logged one (``plant/bags/pbvs.py``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from plant.errors import BagError
from plant.sim.conditions import add_conditions_argument, parse_world

if TYPE_CHECKING:
    from plant.sim.conditions import World
    from vsdata.cards import Card


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``record`` and ``replay`` to ``vsplant``."""
    from plant.bags.writer import BAG_FORMATS

    rec = subparsers.add_parser(
        "record",
        help="run the simulated collection and log it as a ROS bag",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    rec.add_argument("--card", required=True, help="component card name or .toml")
    rec.add_argument(
        "--controller",
        choices=("spiral", "servo", "continuous", "pbvs"),
        default="spiral",
        help="the spiral search, or the stop-and-go or the continuous servo before it;"
        " or PBVS runs of a pose model (pbvs)",
    )
    rec.add_argument(
        "--insertions", type=int, default=None, help="default: the card's (pbvs: runs, 1)"
    )
    rec.add_argument("--samples", type=int, default=None, help="per insertion; default: the card's")
    rec.add_argument(
        "--seed", type=int, default=0, help="build seed, as `vsdata build --source sim`"
    )
    rec.add_argument("--out", required=True, type=Path, help="the new bag (ros1: a .bag file)")
    rec.add_argument("--format", choices=BAG_FORMATS, default="ros2-mcap")
    rec.add_argument(
        "--images",
        choices=("raw", "png"),
        default="raw",
        help="sensor_msgs/Image rgb8 (raw) or CompressedImage png; both lossless",
    )
    rec.add_argument("--rate", type=float, default=100.0, help="pose/wrench log rate, Hz")
    rec.add_argument(
        "--model", default=None, help="servo model, e.g. LED@deployed (servo or continuous)"
    )
    rec.add_argument("--registry", default=None, help="model registry (default: $PEGVS_REGISTRY)")
    rec.add_argument("--iters", type=int, default=3, help="servo iterations (default 3)")
    pbvs = rec.add_argument_group("PBVS (--controller pbvs)")
    pbvs.add_argument("--pose-model", default=None, help="pose model, e.g. LED-pose/1")
    pbvs.add_argument("--pose-registry", default=None, help="its registry")
    pbvs.add_argument("--dof", type=int, choices=(4, 6), default=4, help="estimator DOF")
    pbvs.add_argument("--gain", type=float, default=5.0, help="λ, 1/s (default 5)")
    pbvs.add_argument("--period", type=float, default=0.1, help="servo period T, s (0.1)")
    pbvs.add_argument("--max-steps", type=int, default=100, help="servo ticks at most (100)")
    pbvs.add_argument(
        "--stop-mm", type=float, default=0.2, help="converged below this error (0.2 mm)"
    )
    pbvs.add_argument(
        "--stop-deg", type=float, default=0.1, help="... and below this angle (0.1 deg)"
    )
    pbvs.add_argument(
        "--inference-ms", type=float, default=5.0, help="time charged per estimate (5 ms)"
    )
    pbvs.add_argument(
        "--refine",
        action="store_true",
        help="refine the pose net's estimates by aligning each capture to I* (plant.cell.refine)",
    )
    add_conditions_argument(rec)
    rec.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    rec.add_argument("--quiet", action="store_true", help="no progress bar")
    rec.set_defaults(func=run_record)

    rep = subparsers.add_parser(
        "replay",
        help="run the servo controller against a logged bag",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    rep.add_argument("--bag", required=True, type=Path, help="a ROS 2 bag directory or .bag")
    rep.add_argument(
        "--controller",
        choices=("servo", "continuous", "pbvs"),
        default="servo",
        help="the stop-and-go servo, or the continuous one along the logged robot;"
        " or PBVS on the logged eye-in-hand images and TCP poses (pbvs)",
    )
    rep.add_argument("--model", default=None, help="e.g. LED@deployed, LED/3 (not pbvs)")
    rep.add_argument("--pose-model", default=None, help="pbvs: the pose model, e.g. LED-pose/1")
    rep.add_argument("--pose-registry", default=None, help="pbvs: its registry")
    rep.add_argument("--registry", default=None, help="model registry (default: $PEGVS_REGISTRY)")
    rep.add_argument("--card", default=None, help="card (default: the model's component)")
    rep.add_argument("--topics", default=None, metavar="MAP.toml", help="topic map of the bag")
    rep.add_argument(
        "--on-samples",
        action="store_true",
        help="replay on the sampled poses (a spiral-only recording has no servo iterations)",
    )
    rep.add_argument(
        "--out", type=Path, default=None, help="directory for replay.json and replay.png"
    )
    rep.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    rep.set_defaults(func=run_replay)


def run_record(args: argparse.Namespace) -> int:
    """``vsplant record``."""
    from plant.bags.record import record
    from plant.cell.servo_model import load_servo
    from vsdata.cards import load_card

    card = load_card(args.card)
    world = parse_world(args.conditions)  # ConditionsError: exit 2, nothing written
    if args.controller == "pbvs":
        return _record_pbvs(args, card, world)
    if args.pose_model or args.pose_registry:
        raise BagError("--pose-model and --pose-registry are for --controller pbvs")
    insertions = card.collection.insertions if args.insertions is None else args.insertions
    samples = card.collection.samples if args.samples is None else args.samples
    if args.seed < 0:
        raise BagError(f"--seed must be >= 0, got {args.seed}")
    servo = None
    if args.controller != "spiral":
        if not args.model:
            raise BagError(f"--controller {args.controller} needs --model (e.g. LED@deployed)")
        servo = load_servo(args.model, args.registry)  # ServoModelError: exit 2
        servo.require_card(card)
    elif args.model:
        raise BagError("--model is for --controller servo or continuous")
    summary = record(
        card,
        args.out,
        args.format,
        insertions=insertions,
        samples=samples,
        seed=args.seed,
        servo=servo,
        servo_iters=args.iters,
        controller=args.controller,
        compressed_images=args.images == "png",
        rate=args.rate,
        progress=not args.quiet,
        world=world,
    )
    if args.json:
        json.dump(summary, sys.stdout, indent=2)
        print()
    else:
        print(
            f"recorded {summary['bag']} ({summary['format']}): {len(summary['insertions'])} "
            f"insertions, {summary['samples']} samples, {summary['images']} images"
        )
    return 0


def _pose_regressor(args: argparse.Namespace) -> object:
    """The pose model of ``--pose-model`` in ``--pose-registry`` (default
    ``$PEGVS_REGISTRY``)."""
    import os

    from models.registry import Registry

    if not args.pose_model:
        raise BagError("--controller pbvs needs --pose-model (e.g. LED-pose/1)")
    registry = args.pose_registry or os.environ.get("PEGVS_REGISTRY")
    if not registry:
        raise BagError("--controller pbvs needs --pose-registry (or $PEGVS_REGISTRY)")
    return Registry(registry).load_pose(args.pose_model)


def _record_pbvs(args: argparse.Namespace, card: Card, world: World) -> int:
    """``vsplant record --controller pbvs``."""
    from plant.bags.pbvs import record_pbvs
    from plant.cell.controllers.pbvs import PbvsSettings
    from plant.errors import ControllerError

    if args.model:
        raise BagError("--model is for --controller servo or continuous; pbvs takes --pose-model")
    if args.seed < 0:
        raise BagError(f"--seed must be >= 0, got {args.seed}")
    try:
        settings = PbvsSettings(
            gain=args.gain,
            period=args.period,
            max_steps=args.max_steps,
            stop_translation=args.stop_mm * 1e-3,
            stop_rotation=math.radians(args.stop_deg),
        )
    except ControllerError as exc:
        raise BagError(str(exc)) from None
    regressor = _pose_regressor(args)
    summary = record_pbvs(
        card,
        args.out,
        args.format,
        regressor,
        model=args.pose_model,
        runs=1 if args.insertions is None else args.insertions,
        seed=args.seed,
        dof=args.dof,
        settings=settings,
        inference_time=args.inference_ms * 1e-3,
        compressed_images=args.images == "png",
        rate=args.rate,
        world=world,
        refine=args.refine,
    )
    if args.json:
        json.dump(summary, sys.stdout, indent=2)
        print()
    else:
        statuses = ", ".join(f"{r['status']} ({r['iterations']} steps)" for r in summary["runs"])
        print(
            f"recorded {summary['bag']} ({summary['format']}): {len(summary['runs'])} PBVS"
            f" runs: {statuses}; {summary['images']} images"
        )
    return 0


def _replay_pbvs(args: argparse.Namespace) -> int:
    """``vsplant replay --controller pbvs``."""
    from plant.bags.pbvs import replay_pbvs, write_pbvs_report

    if args.model or args.on_samples or args.topics or args.card:
        raise BagError(
            "--controller pbvs takes --pose-model, not --model/--on-samples/--topics/--card"
        )
    if not args.bag.exists():
        raise BagError(f"bag {args.bag}: no such file or directory")
    report = replay_pbvs(args.bag, _pose_regressor(args), model=args.pose_model)
    if args.out is not None:
        report["written"] = [str(write_pbvs_report(report, args.out))]
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        print()
    else:
        d = report["max_diff"]
        verdict = "every estimate and step as logged" if report["exact"] else "NOT as logged"
        print(
            f"replayed {report['steps']} PBVS steps of {len(report['runs'])} runs with"
            f" {report['model']}: {verdict}"
            f" (largest differences: estimate {d['estimate']}, v {d['v']}, w {d['w']})"
        )
    return 0


def run_replay(args: argparse.Namespace) -> int:
    """``vsplant replay``."""
    if args.controller == "pbvs":
        return _replay_pbvs(args)
    if not args.model:
        raise BagError("vsplant replay needs --model (e.g. LED@deployed)")
    from plant.bags._topics import load_topic_map
    from plant.bags.replay import replay, write_report
    from plant.cell.servo_model import load_servo
    from vsdata.cards import load_card

    topic_map = load_topic_map(args.topics)
    if not args.bag.exists():
        raise BagError(f"bag {args.bag}: no such file or directory")
    model = load_servo(args.model, args.registry)  # ServoModelError: exit 2
    card = load_card(args.card or model.component)
    report = replay(
        args.bag,
        card,
        model.regressor,
        model.geometry.U,
        model.geometry.f,
        model.geometry.z,
        model.geometry.r,
        model=model.ref,
        topic_map=topic_map,
        on_samples=args.on_samples,
        controller=args.controller,
    )
    if args.out is not None:
        json_path, png_path = write_report(report, args.out)
        report["written"] = [str(json_path), str(png_path)]
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        print()
    else:
        rms = report["rms_mm"]

        def fmt(v: float | None) -> str:
            return "—" if v is None else f"{v:.4f} mm"

        print(
            f"replayed {report['replayed']} of {report['iterations']} {report['mode']} of"
            f" {report['insertions']} insertions with {report['model']}: "
            f"RMS commanded−logged {fmt(rms['commanded_vs_logged'])}, "
            f"commanded−known {fmt(rms['commanded_vs_known'])}, "
            f"logged−known {fmt(rms['logged_vs_known'])}"
        )
        if args.out is not None:
            print(f"wrote {args.out / 'replay.json'} and {args.out / 'replay.png'}")
    return 0
