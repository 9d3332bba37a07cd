"""``vsplant experiment``: Table I and Fig. 7 of the paper, reproduced on the simulated plant.

Every arm inserts on the same draws of each card (initial error and plant
variation per trial index).  An arm is ``NAME: STAGE[(MODEL)] > ... > SEARCH``;
``CARD`` in a model reference is the card of the trial.  The default arms are
the paper's two: ``"vs: servo(CARD@deployed) > spiral"`` and ``"no vs: spiral"``.
``--models plain,perturbed`` gives one servoing arm per model variant instead
(``CARD@plain``, ``CARD@perturbed``), ``--servo stop-and-go,continuous`` one per
servo stage.

Several worlds of conditions (``--conditions none,lights,occluders,default,all``)
write Table II, robustness: per card and world, every arm's share inserted, share
at the spiral centre, true residual and time, all on the same draws, with a
figure against the fraction of the crops an occluder covered; and beside it each
world's Table I.

``--coarse pose`` runs the coarse stage's experiments instead (issue 12 §6, PBVS alone
and the chain): see :mod:`plant.cli.experiment_pose`.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from plant.cli.experiment_pose import add_arguments as add_pose_arguments
from plant.cli.experiment_pose import run_pose
from plant.errors import ExperimentError
from plant.sim.conditions import CONDITIONS, DEFAULT_WORLD, World, parse_world, parse_worlds
from plant.workflows.experiment import (
    CARD,
    DEFAULT_ARMS,
    POSITIONING_STAGES,
    SEARCH_STAGES,
    Arm,
    ExperimentSettings,
    Trial,
    load_models,
    report_markdown,
    results_record,
    run_component,
    timing_model,
    write_report,
)
from plant.workflows.experiment._arms import ArmModels, check_arms, resolved_refs
from vsdata.cards import Card, load_card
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
    p.add_argument(
        "--models",
        metavar="A,B,...",
        help="model variants to compare, e.g. plain,perturbed: one servoing arm per variant,"
        " ALIAS meaning CARD@ALIAS on every card (a reference with @ or / is taken as it is)",
    )
    p.add_argument(
        "--servo",
        metavar="A,B,...",
        help="servo stages to compare, e.g. stop-and-go,continuous (stop-and-go is the stage"
        " 'servo'): one arm per stage and model variant (default models: deployed)",
    )
    p.add_argument(
        "--conditions",
        default=DEFAULT_WORLD,
        metavar="WORLDS",
        help="the worlds of conditions to run every arm in, comma-separated, e.g."
        " none,lights,occluders:0.5,default,all: none (the clean world), default (the card's"
        " [conditions] ranges, drawn within them), all (every condition at its card maximum),"
        f" or a condition with a strength ({', '.join(CONDITIONS)}); several conditions in one"
        " world join with '+' (lights+occluders:0.5). Several worlds write Table II"
        f" (robustness) beside Table I of each (default: {DEFAULT_WORLD})",
    )
    p.add_argument(
        "--trials-per-world",
        metavar="W=N,...",
        help="trials per card in a world instead of --trials, e.g. none=50,default=50,all=50",
    )
    p.add_argument(
        "--from",
        dest="sources",
        action="append",
        type=Path,
        metavar="RESULTS_JSON",
        help="write the report from the trials of earlier runs instead of running (repeat:"
        " runs of the same arms and settings on different cards, e.g. run on several"
        " machines, merged into one table)",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="processes running cards and worlds at once (default 1); the trials are the same"
        " whatever the number",
    )
    p.add_argument("--json", action="store_true", help="print results.json on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_pose_arguments(p)
    p.set_defaults(func=run)


SERVO_ALIASES = {"stop-and-go": "servo"}
"""Names of ``--servo`` for stages of :data:`POSITIONING_STAGES`."""


def _list(text: str, flag: str) -> list[str]:
    items = [item.strip() for item in text.split(",")]
    if not all(items):
        raise ExperimentError(f"{flag} {text!r}: an empty item")
    if len(set(items)) != len(items):
        raise ExperimentError(f"{flag} {text!r}: an item given twice")
    return items


def variant_arms(models: str | None, servo: str | None) -> tuple[Arm, ...]:
    """One servoing arm per servo stage of ``servo`` and model variant of ``models``
    (``--servo``, ``--models``), each ending in the spiral; none when neither is given."""
    if models is None and servo is None:
        return ()
    aliases = _list(models, "--models") if models is not None else ["deployed"]
    kinds = _list(servo, "--servo") if servo is not None else ["stop-and-go"]
    servoing = [n for n, s in POSITIONING_STAGES.items() if s.load is not None]
    arms = []
    for kind in kinds:
        stage = SERVO_ALIASES.get(kind, kind)
        if stage not in servoing:
            known = ", ".join([*SERVO_ALIASES, *(n for n in servoing if n != "servo")])
            raise ExperimentError(f"--servo: unknown servo {kind!r} (known: {known})")
        for alias in aliases:
            ref = alias if "@" in alias or "/" in alias else f"{CARD}@{alias}"
            if len(kinds) == 1:
                name = alias if models is not None else kind
            else:
                name = kind if models is None else f"{kind} {alias}"
            arms.append(Arm(name, (stage, "spiral"), {stage: ref}))
    return tuple(arms)


def trials_per_world(worlds: Sequence[World], default: int, text: str | None) -> dict[str, int]:
    """Trials per card in each world: ``default``, or what ``--trials-per-world`` gives."""
    out = {w.name: default for w in worlds}
    if text is None:
        return out
    for item in _list(text, "--trials-per-world"):
        name, sep, value = item.partition("=")
        if not sep or name.strip() not in out:
            raise ExperimentError(
                f"--trials-per-world: {item!r} must be WORLD=N for a world of --conditions"
                f" ({', '.join(out)})"
            )
        try:
            out[name.strip()] = int(value)
        except ValueError:
            raise ExperimentError(f"--trials-per-world: {item!r}: N must be an integer") from None
    return out


def _component_job(
    card: Card, arms: Sequence[Arm], registry: str | None, settings: ExperimentSettings
) -> list[Trial]:
    """One card in one world, in a worker process (its models loaded there)."""
    return run_component(card, arms, load_models(arms, card, registry), settings)


def _run_in_processes(
    jobs: Sequence[tuple[Card, ExperimentSettings]],
    arms: Sequence[Arm],
    registry: str | None,
    processes: int,
    bar: Progress,
) -> list[list[Trial]]:
    """Every job's trials, in the order of ``jobs``, from ``processes`` spawned workers."""
    context = multiprocessing.get_context("spawn")  # no GL context or torch threads inherited
    done: list[list[Trial]] = [[] for _ in jobs]
    with ProcessPoolExecutor(processes, mp_context=context) as pool:
        futures = {
            pool.submit(_component_job, card, arms, registry, s): k
            for k, (card, s) in enumerate(jobs)
        }
        for future in as_completed(futures):
            k = futures[future]
            done[k] = future.result()
            bar.update(jobs[k][1].trials)
    return done


def _read_results(path: Path) -> dict[str, Any]:
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ExperimentError(f"--from {path}: cannot read it ({exc})") from None
    if not isinstance(record, dict) or not {"config", "arms", "trials"} <= set(record):
        raise ExperimentError(f"--from {path}: not a results.json of vsplant experiment")
    return record


def merged_runs(
    paths: Sequence[Path],
) -> tuple[list[Trial], tuple[Arm, ...], list[ExperimentSettings], list[str], str | None]:
    """The trials, arms, settings per world, cards and registry of several runs' results.json
    (``--from``), which must have run the same arms and settings on different cards."""
    trials: list[Trial] = []
    names: list[str] = []
    first: dict[str, Any] | None = None
    for path in paths:
        record = _read_results(path)
        config = record["config"]
        settings = config["settings"]
        key = {
            "arms": [a["spec"] for a in record["arms"]],
            "settings": settings if isinstance(settings, list) else [settings],
        }
        if first is None:
            first = {**key, "registry": config.get("registry")}
        elif {k: first[k] for k in key} != key:
            raise ExperimentError(
                f"--from {path}: other arms or settings than {paths[0]} (only the cards may differ)"
            )
        again = sorted(set(names) & set(config["cards"]))
        if again:
            raise ExperimentError(f"--from {path}: card {again[0]} is in two runs")
        names += config["cards"]
        trials += [Trial.from_dict(t) for t in record["trials"]]
    assert first is not None
    arms = tuple(Arm.parse(spec) for spec in first["arms"])
    runs = [ExperimentSettings(**s) for s in first["settings"]]
    return trials, arms, runs, names, first["registry"]


def run(args: argparse.Namespace) -> int:
    """Run the experiment (or merge runs' trials, ``--from``), write the report, print it."""
    if args.coarse == "pose":
        return run_pose(args)
    if args.sources:
        trials, arms, runs, names, registry = merged_runs(args.sources)
        registry = args.registry or registry
        cards = [load_card(n) for n in names]
        models = {card.name: load_models(arms, card, registry) for card in cards}
        worlds = tuple(parse_world(s.world) for s in runs)
    else:
        trials, arms, runs, names, cards, models, worlds = _run_trials(args)
        registry = args.registry
    timing = {s.world: timing_model(cards, arms, models, s) for s in runs}
    config: dict[str, Any] = {
        "cards": names,
        "arms": [a.spec() for a in arms],
        "settings": runs[0].to_dict() if len(runs) == 1 else [s.to_dict() for s in runs],
        "worlds": [w.to_dict() for w in worlds],
        "models": {name: resolved_refs(m) for name, m in models.items()},
        "registry": str(registry) if registry else None,
    }
    if args.sources:
        config["merged_from"] = [str(p) for p in args.sources]
    paths = write_report(trials, args.out, timing, config, arms)
    if args.json:
        record = results_record(trials, timing, config, arms)
        record["files"] = {k: str(v) for k, v in paths.items()}
        json.dump(record, sys.stdout, indent=2, allow_nan=False)
        print()
    else:
        print(report_markdown(trials, timing, arms))
        print(f"\nwrote {', '.join(str(p) for p in paths.values())}", file=sys.stderr)
    return 0


def _run_trials(
    args: argparse.Namespace,
) -> tuple[
    list[Trial],
    tuple[Arm, ...],
    list[ExperimentSettings],
    list[str],
    list[Card],
    dict[str, ArmModels],
    tuple[World, ...],
]:
    """Every trial of the run the arguments describe, and what the report needs of it."""
    names = [c.strip() for c in args.cards.split(",") if c.strip()]
    if not names:
        raise ExperimentError("--cards names no card")
    if len(set(names)) != len(names):
        raise ExperimentError(f"--cards names a card twice: {args.cards}")
    worlds = parse_worlds(args.conditions)  # ConditionsError: exit 2, nothing written
    counts = trials_per_world(worlds, args.trials, args.trials_per_world)
    arms = variant_arms(args.models, args.servo) + tuple(Arm.parse(s) for s in args.arms or ())
    arms = arms or DEFAULT_ARMS
    check_arms(arms)
    extra = {} if args.max_time is None else {"max_time": args.max_time}
    runs = [
        ExperimentSettings(
            trials=counts[w.name],
            initial_error_radius=args.error_mm * 1e-3,
            n_iters=args.iters,
            tolerance=args.tolerance_mm * 1e-3,
            seed=args.seed,
            inference_time=None if args.inference_ms is None else args.inference_ms * 1e-3,
            world=w.name,
            **extra,
        )
        for w in worlds
    ]
    cards = [load_card(n) for n in names]
    # every model of every arm on every card, before any trial runs
    models = {card.name: load_models(arms, card, args.registry) for card in cards}
    if args.jobs < 1:
        raise ExperimentError(f"--jobs must be >= 1, got {args.jobs}")
    jobs = [(card, settings) for settings in runs for card in cards]
    with Progress(
        len(cards) * sum(counts.values()), "experiment", unit="trials", enabled=not args.quiet
    ) as bar:
        if args.jobs == 1:
            done = [
                run_component(card, arms, models[card.name], s, progress=lambda: bar.update(1))
                for card, s in jobs
            ]
        else:
            done = _run_in_processes(jobs, arms, args.registry, args.jobs, bar)
    trials = [t for part in done for t in part]
    return trials, tuple(arms), runs, names, cards, models, worlds
