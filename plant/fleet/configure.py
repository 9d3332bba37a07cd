"""``vsplant configure --cards PH,LED,C1,DSUB,C2 [--ray ADDRESS --workers N]``: many cards.

Each card runs the loop of Fig. 2 (:func:`plant.workflows.configure.configure`) on its own
dataset, ``--data DIR/<CARD>``, and all of them publish to the one ``--registry``.

Without ``--ray`` the cards are configured one after another in this process, each with
its ``vszoo train`` child process, as ``--card`` does.  With ``--ray`` each card's loop is
an actor (:class:`CardLoop`), at most ``--workers`` at once, and its trainings are Ray
tasks (:class:`RayTrainer`): ``num_cpus`` the card's ``[training] cpus`` (default 1),
``num_gpus`` 1 where the card's architecture wants a GPU (:func:`models._distributed.
wants_gpu`) and the cluster has one, and the task's process starts with that many
threads and ``OMP_WAIT_POLICY=PASSIVE`` (:func:`vsdata.fleet.worker_env`).  A loop
reserves no CPU, Ray's default for a running actor: it spends most of its time waiting
for its training, and an actor holding a CPU while it waits for a task that needs one can
deadlock a small cluster.

Before any loop starts, every node of the cluster is checked (:func:`vsdata.fleet.
check_nodes`): each card resolves there to the driver's card (same fingerprint), and the
registry and the data folder can be written (and the registry locked) there.  Any of
these failing is one message, exit 2.  The registry's lock holds across the nodes where
its filesystem qualifies (:mod:`models.registry`).

One card that fails — a card that does not load, a loop that raises, a worker that dies,
a training that never passes the gate — does not stop the others: the summary names it and
the exit code is 1.  A card name that does not resolve at all on the driver is bad input
(exit 2), as for ``--card``.
"""

from __future__ import annotations

import contextlib
import io
import os
import socket
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from plant.workflows.configure import (
    ConfigureSettings,
    LoopReport,
    TrainingOutcome,
    configure,
    trainer_argv,
)
from vsdata.cards import Card, load_card, resolve_card_path
from vsdata.errors import FleetError, VsdataError
from vsdata.fleet import Cluster, first_line

DEFAULT_TRAIN_CPUS = 1
"""CPUs of a training task where the card names none."""


def _train_task(argv: list[str]) -> tuple[int, str, str]:
    """``vszoo ARGV`` in this (Ray worker) process: its exit code, stdout and stderr."""
    from models.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse
            code = exc.code if isinstance(exc.code, int) else 2
    return code, out.getvalue(), err.getvalue()


class RayTrainer:
    """The loop's trainer as a Ray task (what :class:`plant.workflows.configure._Trainer`
    does with a child process): one at a time, polled without blocking the cell."""

    def __init__(
        self,
        card: Card,
        data: Path,
        registry: Path,
        extra: tuple[str, ...],
        *,
        cpus: int,
        gpus: float,
    ) -> None:
        import ray

        from vsdata.fleet import worker_env

        self.ray = ray
        self.card, self.data, self.registry, self.extra = card, data, registry, extra
        self.task = ray.remote(max_calls=1)(_train_task).options(
            num_cpus=cpus, num_gpus=gpus, runtime_env={"env_vars": worker_env(cpus)}
        )
        self.process: Any = None  # the ObjectRef of the training in flight
        self.trained_on = 0
        self.trainings = 0

    def start(self, insertions: int) -> None:
        self.process = self.task.remote(
            trainer_argv(self.card, self.data, self.registry, self.extra)
        )
        self.trained_on = insertions
        self.trainings += 1

    @property
    def running(self) -> bool:
        if self.process is None:
            return False
        ready, _ = self.ray.wait([self.process], timeout=0)
        return not ready

    def reap(self, wait: bool = False) -> TrainingOutcome | None:
        if self.process is None or (not wait and self.running):
            return None
        ref, self.process = self.process, None
        try:
            code, out, err = self.ray.get(ref)
        except Exception as exc:  # the task's worker died
            return TrainingOutcome.parse(-1, "", f"training task failed: {first_line(exc)}")
        return TrainingOutcome.parse(code, out, err)

    def stop(self) -> None:
        if self.process is not None:
            with contextlib.suppress(Exception):
                self.ray.cancel(self.process, force=True)
        self.process = None


def train_gpus(card: Card, device: str | None, cluster_gpus: float) -> float:
    """The GPUs a training of ``card`` asks for: 1 where its architecture wants one
    (on ``device``, default the card's) and the cluster has one."""
    from models._distributed import wants_gpu

    wanted = wants_gpu(card.training.arch, device or card.training.device)
    return 1.0 if wanted and cluster_gpus >= 1 else 0.0


class _CardLoopImpl:
    """The body of the :class:`CardLoop` actor: one card's loop."""

    def __init__(
        self,
        card: str,
        registry: str,
        data: str,
        settings: ConfigureSettings,
        device: str | None,
        cluster_gpus: float,
    ) -> None:
        self.card_arg, self.registry, self.data = card, Path(registry), Path(data)
        self.settings, self.device, self.cluster_gpus = settings, device, cluster_gpus
        self.lines: list[str] = []

    def run(self) -> dict[str, Any]:
        """The loop to its end: the card's row (see :func:`configure_cards`)."""
        began = time.monotonic()
        card = load_card(self.card_arg)
        cpus = card.training.cpus or DEFAULT_TRAIN_CPUS
        gpus = train_gpus(card, self.device, self.cluster_gpus)
        made: list[RayTrainer] = []

        def make(c: Card, data: Path, registry: Path, extra: tuple[str, ...]) -> RayTrainer:
            made.append(RayTrainer(c, data, registry, extra, cpus=cpus, gpus=gpus))
            return made[-1]

        report = configure(
            card, self.registry, self.data, self.settings, log=self.lines.append, make_trainer=make
        )
        row = _row(card.name, report, time.monotonic() - began, self.lines)
        row.update(host=socket.gethostname(), train_cpus=cpus, train_gpus=gpus)
        row["trainings"] = sum(t.trainings for t in made)
        return row


def _row(name: str, report: LoopReport, wall: float, lines: list[str]) -> dict[str, Any]:
    served = [r for r in report.insertions if r["servo"]]
    return {
        "card": name,
        "status": "deployed" if report.deployed else "not deployed",
        "deployed": report.deployed,
        "insertions": len(report.insertions),
        "servoed": len(served),
        "servo_on_at": report.servo_switched_on_at,
        "trainings": sum(1 for e in report.events if e.kind == "train"),
        "gate_failures": sum(1 for e in report.events if e.kind == "gate-failed"),
        "wall_seconds": wall,
        "error": None,
        "log": list(lines),
        "report": report.as_dict(),
    }


def _failed(name: str, error: str, wall: float = 0.0) -> dict[str, Any]:
    return {
        "card": name,
        "status": "failed",
        "deployed": None,
        "error": error,
        "wall_seconds": wall,
        "log": [],
    }


def _node_problem(cards: dict[str, str], registry: str, data: str) -> str | None:
    """None where this node can run the loops, else why not (a check on every node)."""
    from models.errors import RegistryError
    from models.registry import Registry

    for name, fingerprint in cards.items():
        try:
            card = load_card(name)
        except VsdataError as exc:
            return f"card {name!r}: {exc}"
        if card.fingerprint() != fingerprint:
            return f"card {name!r} differs from the driver's (fingerprint {card.fingerprint()})"
    try:
        Registry(registry).check_writable()
    except RegistryError as exc:
        return str(exc)
    try:
        Path(data).mkdir(parents=True, exist_ok=True)
        probe = Path(data) / f".probe.{socket.gethostname()}.{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        return f"data folder {data} is not writable here: {exc.strerror or exc}"
    return None


@dataclass(frozen=True)
class CardPlan:
    """A card of the command line: as named, and loaded (or why it does not load)."""

    arg: str
    name: str
    card: Card | None
    error: str | None


def plan_cards(names: Sequence[str]) -> list[CardPlan]:
    """Resolve every card on the driver: one that does not exist is :class:`FleetError`
    (bad input, exit 2); one that exists but does not load fails alone."""
    plans: list[CardPlan] = []
    seen: set[str] = set()
    for arg in names:
        try:
            resolve_card_path(arg)
        except VsdataError as exc:
            raise FleetError(f"--cards: {exc}") from None
        try:
            card = load_card(arg)
        except VsdataError as exc:
            plans.append(CardPlan(arg, Path(arg).stem, None, str(exc)))
            continue
        if card.name in seen:
            raise FleetError(f"--cards: {card.name} is named twice")
        seen.add(card.name)
        plans.append(CardPlan(arg, card.name, card, None))
    return plans


def configure_cards(
    names: Sequence[str],
    registry: Path,
    data: Path,
    settings: ConfigureSettings,
    *,
    ray_address: str | None = None,
    workers: int = 2,
    device: str | None = None,
    log: Callable[[str], None] = lambda line: print(line, file=sys.stderr),
) -> dict[str, Any]:
    """Configure every card of ``names``; the summary (a row per card, in their order)."""
    plans = plan_cards(names)
    registry, data = registry.resolve(), data.resolve()
    began = time.monotonic()
    rows: dict[str, dict[str, Any]] = {
        p.name: _failed(p.name, p.error or "") for p in plans if p.card is None
    }
    good = [p for p in plans if p.card is not None]
    if ray_address is None:
        from models.registry import Registry

        Registry(registry).check_writable()
        for p in good:
            assert p.card is not None
            log(f"{p.name}: configuring (one after another)")
            t0 = time.monotonic()
            lines: list[str] = []

            def tee(line: str, name: str = p.name, into: list[str] = lines) -> None:
                into.append(line)
                log(f"{name}: {line}")

            try:
                report = configure(p.card, registry, data / p.name, settings, log=tee)
            except Exception as exc:  # one card's failure is its row
                why = f"{type(exc).__name__}: {exc}"
                rows[p.name] = _failed(p.name, why, time.monotonic() - t0)
            else:
                rows[p.name] = _row(p.name, report, time.monotonic() - t0, lines)
    else:
        from vsdata.fleet import check_nodes, connect

        with connect(ray_address) as cluster:
            fingerprints = {p.arg: p.card.fingerprint() for p in good if p.card is not None}
            check_nodes(cluster, _node_problem, fingerprints, str(registry), str(data))
            rows.update(_run_on_ray(cluster, good, registry, data, settings, workers, device, log))
    ordered = [rows[p.name] for p in plans]
    failed = [r["card"] for r in ordered if r["status"] != "deployed"]
    return {
        "cards": ordered,
        "registry": str(registry),
        "data": str(data),
        "ray": ray_address,
        "workers": workers if ray_address is not None else 1,
        "wall_seconds": time.monotonic() - began,
        "not_deployed": failed,
    }


def _run_on_ray(
    cluster: Cluster,
    plans: list[CardPlan],
    registry: Path,
    data: Path,
    settings: ConfigureSettings,
    workers: int,
    device: str | None,
    log: Callable[[str], None],
) -> dict[str, dict[str, Any]]:
    ray = cluster.ray
    from vsdata.fleet import worker_env

    actor_cls = ray.remote(num_cpus=0, max_restarts=0)(_CardLoopImpl).options(
        runtime_env={"env_vars": worker_env(1)}
    )
    queue = list(plans)
    running: dict[Any, tuple[str, Any, float]] = {}
    rows: dict[str, dict[str, Any]] = {}
    gpus = cluster.gpus
    while queue or running:
        while queue and len(running) < workers:
            p = queue.pop(0)
            actor = actor_cls.remote(
                p.arg, str(registry), str(data / p.name), settings, device, gpus
            )
            running[actor.run.remote()] = (p.name, actor, time.monotonic())
            log(f"{p.name}: configuring on the cluster ({len(running)} of {workers} workers)")
        done, _ = ray.wait(list(running), num_returns=1)
        name, actor, t0 = running.pop(done[0])
        try:
            row = ray.get(done[0])
        except Exception as exc:  # the loop raised, or its worker died
            row = _failed(name, first_line(exc), time.monotonic() - t0)
        finally:
            ray.kill(actor)
        rows[name] = row
        log(f"{name}: {describe(row)}")
    return rows


def describe(row: dict[str, Any]) -> str:
    """One card's outcome in a line."""
    if row["status"] == "failed":
        return f"FAILED: {row['error']}"
    if row["status"] != "deployed":
        return (
            f"not deployed: no model passed the gate ({row['trainings']} training(s),"
            f" {row['insertions']} insertions, {row['wall_seconds']:.0f} s)"
        )
    return (
        f"{row['deployed']} deployed at insertion {row['servo_on_at']}; {row['servoed']} servoed,"
        f" {row['trainings']} training(s), {row['wall_seconds']:.0f} s"
    )


def render(summary: dict[str, Any]) -> str:
    """The summary table."""
    lines = [f"{'CARD':<8} {'STATUS':<13} {'MODEL':<10} {'INS':>4} {'SECONDS':>8}  NOTE"]
    for r in summary["cards"]:
        note = "" if r["status"] == "deployed" else describe(r)
        lines.append(
            f"{r['card']:<8} {r['status']:<13} {r.get('deployed') or '-':<10}"
            f" {r.get('insertions', '-'):>4} {r.get('wall_seconds', 0):>8.0f}  {note}"
        )
    bad = summary["not_deployed"]
    lines.append(
        f"{len(summary['cards']) - len(bad)} of {len(summary['cards'])} cards deployed in"
        f" {summary['wall_seconds']:.0f} s"
        + (f" ({summary['workers']} workers on Ray)" if summary["ray"] else " (one after another)")
        + (f"; not deployed: {', '.join(bad)}" if bad else "")
    )
    return "\n".join(lines)


def run_cards(args: Any, settings: ConfigureSettings) -> int:
    """``vsplant configure --cards ...`` (or ``--card X --ray ...``): 0 when every card is
    deployed at the end, 1 when one is not (the summary names it)."""
    import json

    from vsdata.fleet import check_workers

    workers = check_workers(args, default=2)
    text = args.cards if args.cards is not None else args.card
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise FleetError("--cards: no card named")
    summary = configure_cards(
        names,
        Path(args.registry),
        Path(args.data),
        settings,
        ray_address=args.ray,
        workers=workers,
        device=args.device,
    )
    if args.json:
        json.dump(summary, sys.stdout, indent=2)
        print()
    else:
        print(render(summary))
    return 1 if summary["not_deployed"] else 0
