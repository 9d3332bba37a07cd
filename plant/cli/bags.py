"""``vsplant record`` and ``vsplant replay``: ROS bags of the simulated cell; the servo on them.

``record`` runs the collection of the sim source (spiral search, or the servo
then the spiral search, then the sampling after each success) and logs it as
a ROS 2 (mcap or sqlite3) or ROS 1 bag with the layout of
``plant/bags/TOPICS.md``.  ``replay`` feeds a bag's logged captures to the
servo controller (stop-and-go, or continuous along the logged robot) and reports,
per servo iteration, its correction against the logged one and against the offset
known from the later success (JSON + PNG).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from plant.errors import BagError
from plant.sim.conditions import add_conditions_argument, parse_world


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
        choices=("spiral", "servo", "continuous"),
        default="spiral",
        help="the spiral search, or the stop-and-go or the continuous servo before it",
    )
    rec.add_argument("--insertions", type=int, default=None, help="default: the card's")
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
        choices=("servo", "continuous"),
        default="servo",
        help="the stop-and-go servo, or the continuous one along the logged robot",
    )
    rep.add_argument("--model", required=True, help="e.g. LED@deployed, LED/3")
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


def run_replay(args: argparse.Namespace) -> int:
    """``vsplant replay``."""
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
