"""``vsplant experiment --coarse pose``: the coarse stage's experiments of issue 12 §6.

Without ``--chain``: PBVS alone (:mod:`plant.workflows.pbvs_table`) for every pose model of
``--pose-models`` in every world of ``--conditions``, from ``--trials`` starts of each
model's training draw and ``--large-trials`` of the paper's large displacement; writes
``table.md``, ``results.json`` and ``pbvs.png``.  With ``--chain LEVELS`` (mm): the chain
(:mod:`plant.workflows.pose_chain`) — spiral only, in-plane servo + spiral, PBVS + in-plane
servo + spiral — on the same draws of every level, the pose model the first of
``--pose-models``, the in-plane model the first of ``--models`` (default ``deployed``) in
``--registry``; one report per world (``OUT/WORLD/`` where there are several).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from plant.errors import ExperimentError
from plant.sim.conditions import parse_worlds
from vsdata.cards import Card, load_card


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``--coarse pose`` (beside ``vsplant experiment``'s)."""
    p.add_argument(
        "--coarse",
        choices=("pose",),
        help="the coarse stage's experiments (issue 12 §6): PBVS alone for every --pose-models"
        " model in every --conditions world, or the chain with --chain",
    )
    p.add_argument("--pose-registry", type=Path, help="the registry of the pose models")
    p.add_argument(
        "--pose-models",
        metavar="A,B,...",
        help="pose models: ALIAS meaning CARD-pose@ALIAS (a reference with @ or / as it is)",
    )
    p.add_argument(
        "--large-trials",
        type=int,
        default=10,
        help="starts at the paper's large displacement per model and world (default 10)",
    )
    p.add_argument("--chain", metavar="LEVELS", help="the chain at these initial errors (mm)")
    p.add_argument(
        "--fuse",
        type=int,
        default=1,
        help="PBVS steers on the mean of the last N captures' corrections through the robot's"
        " kinematics (default 1: the last estimate alone)",
    )
    p.add_argument(
        "--refine",
        action="store_true",
        help="refine every estimate of the pose net by aligning the full capture to I* by the"
        " board plane's homography (ECC; plant.cell.refine); PBVS alone only",
    )
    p.add_argument(
        "--max-rotation",
        type=float,
        default=5.0,
        help="the chain's believed-hole rotation, uniform within ± this (deg, default 5)",
    )


def _refs(text: str | None, card: Card) -> list[tuple[str, str]]:
    if not text:
        raise ExperimentError("--coarse pose needs --pose-models")
    out = []
    for item in (t.strip() for t in text.split(",")):
        if not item:
            raise ExperimentError(f"--pose-models {text!r}: an empty item")
        ref = item if "@" in item or "/" in item else f"{card.name}-pose@{item}"
        out.append((item, ref))
    return out


def run_pose(args: argparse.Namespace) -> int:
    """Run the experiment for every card of ``--cards`` with an ``[eye_in_hand]`` section."""
    from models.registry import Registry

    if args.pose_registry is None:
        raise ExperimentError("--coarse pose needs --pose-registry")
    if args.trials < 1 or args.large_trials < 0:
        raise ExperimentError("--trials must be >= 1 and --large-trials >= 0")
    worlds = parse_worlds(args.conditions)
    cards = [load_card(n.strip()) for n in args.cards.split(",") if n.strip()]
    cards = [c for c in cards if c.eye_in_hand is not None]
    if not cards:
        raise ExperimentError(f"--cards {args.cards!r}: none has an [eye_in_hand] section")
    registry = Registry(args.pose_registry)
    inference = None if args.inference_ms is None else args.inference_ms * 1e-3
    out: Path = args.out
    reports: dict[str, Any] = {}
    for card in cards:
        where = out if len(cards) == 1 else out / card.name
        if args.chain:
            reports[card.name] = _chain(args, card, registry, worlds, inference, where)
            continue
        from plant.workflows import pbvs_table

        models = [
            pbvs_table.load_pose_model(registry, name, ref)
            for name, ref in _refs(args.pose_models, card)
        ]
        began = time.perf_counter()
        report = pbvs_table.run_table(
            card,
            models,
            worlds,
            args.trials,
            args.large_trials,
            args.seed,
            inference,
            None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True)),
            args.fuse,
            args.refine,
        )
        report["wall_s"] = round(time.perf_counter() - began, 1)
        pbvs_table.write_report(report, where)
        reports[card.name] = {k: v for k, v in report.items() if k != "rows"} | {
            "rows": [{k: v for k, v in r.items() if k != "runs"} for r in report["rows"]]
        }
        if not args.json:
            print(pbvs_table.table_markdown(report))
    if args.json:
        json.dump(reports, sys.stdout, indent=2)
        print()
    print(f"wrote {out}", file=sys.stderr)
    return 0


def _chain(
    args: argparse.Namespace,
    card: Card,
    registry: Any,
    worlds: Any,
    inference: float | None,
    out: Path,
) -> dict[str, Any]:
    from plant.cell.servo_model import load_servo
    from plant.workflows import pose_chain
    from plant.workflows.pbvs_alone import AloneSettings
    from plant.workflows.pose_chain_report import table_markdown, write_report

    if args.refine:
        raise ExperimentError("--refine: PBVS alone only, not with --chain")

    levels = pose_chain.levels_mm(args.chain, "--chain")
    ref = _refs(args.pose_models, card)[0][1]
    alias = (args.models or "deployed").split(",")[0].strip()
    servo_ref = alias if "@" in alias or "/" in alias else f"{card.name}@{alias}"
    servo = load_servo(servo_ref, args.registry)
    servo.require_card(card)
    models = pose_chain.Models(servo, registry.load_pose(ref))
    summaries = {}
    for world in worlds:
        settings = pose_chain.ChainSettings(
            world=world.name,
            inference_time=inference,
            pbvs=AloneSettings(inference_time=inference, fuse=args.fuse),
        )
        began = time.perf_counter()
        records = pose_chain.run(
            card,
            models,
            levels,
            args.trials,
            pose_chain.METHODS,
            settings,
            args.seed,
            math.radians(args.max_rotation),
        )
        report = pose_chain.chain_report(
            card, ref, models, levels, args.trials, args.max_rotation, args.seed, settings, records
        )
        report["wall_s"] = round(time.perf_counter() - began, 1)
        write_report(report, out if len(worlds) == 1 else out / world.name)
        if not args.json:
            print(table_markdown(report))
        summaries[world.name] = report["summary"]
    return summaries
