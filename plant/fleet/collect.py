"""``vsdata build --source sim --ray ADDRESS --workers N``: one build's insertions on N actors.

Each worker is a Ray actor (:class:`Collector`, one CPU, one thread: :func:`vsdata.fleet.
thread_env`) that loads the card once and collects whole insertions with
:func:`plant.workflows.collect.collect_insertion`.  The compiled model (the card's pristine
``MjModel``, :mod:`plant.sim.physics`) and the GL context (:func:`plant.sim.render.
shared_renderer`, per thread) live in the actor's process and are reused by every
insertion it collects; nothing is recompiled per insertion (:meth:`Collector.stats` counts
them).

The driver hands out insertion indices and writes the records through the one
:class:`vsdata.DatasetWriter`, in index order, exactly as the single-process build
(:func:`plant.workflows.collect.collect`) does: the same insertions (a failed one is
replaced by the next index, up to the same limit), the same ids, seeds, splits and
summary.  Every insertion is drawn from its own seed, so on one node and GL driver the
dataset equals the single-process build's bit for bit.  It never collects an index the
single-process build would not: at most as many indices are out as insertions are still
missing.

A worker that dies (``ray.kill``, a lost node, the OOM killer) loses only the insertions
in flight on it: every written insertion is committed atomically by the writer, a new
actor takes the dead one's place and its indices are collected again (at most
:data:`MAX_RESPAWNS` times per worker slot).  A slot whose workers keep dying, a
replacement that does not start, or the cluster going away ends the build with
:class:`vsdata.errors.IncompleteBuildError`: the insertions committed so far stay (split,
valid, verifiable), nothing is deleted, and ``vsdata build ... --append`` — on Ray or
not — continues it to the dataset one uninterrupted build makes.  So does a build that was
interrupted (Ctrl-C) or whose driver was killed.
"""

from __future__ import annotations

import os
import socket
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from plant.sim.conditions import DEFAULT_WORLD, World, parse_world
from plant.sim.physics import Plant
from plant.workflows.collect import (
    MAX_TRIES_FACTOR,
    FailedInsertion,
    InsertionRecord,
    _set_splits,
    build_summary,
    insertion_id,
    open_writer,
    too_many_failures,
)
from vsdata.cards import Card, load_card
from vsdata.errors import FleetError, IncompleteBuildError, SourceError, VsdataError
from vsdata.fleet import Cluster, first_line, thread_env
from vsdata.progress import Progress

MAX_RESPAWNS = 3
"""A worker slot whose actor died is given a new one at most this many times."""
ACTOR_PREFIX = "collect-"
"""Named actors of a build are ``collect-<card>-<build>-<slot>`` in :data:`vsdata.fleet.
NAMESPACE`."""


class _CollectorImpl:
    """The body of the :class:`Collector` actor (a plain class, so it is typed and testable)."""

    def __init__(self, card: str, resolution: int | None, world: str) -> None:
        self.error: str | None = None
        self.card: Card | None = None
        self.world = parse_world(world)
        self.done = 0
        try:
            from plant.workflows.collect import with_resolution

            self.card = with_resolution(load_card(card), resolution)
        except VsdataError as exc:
            self.error = f"card {card!r} on worker {socket.gethostname()}: {exc}"
            return
        # compile the card's model and open the GL context once, before the first insertion
        warm = Plant(self.card, seed=0, world=self.world)
        warm.crops()

    def ready(self) -> dict[str, Any]:
        """Where the actor runs and the card it loaded (its fingerprint), or its error."""
        return {
            "host": socket.gethostname(),
            "pid": os.getpid(),
            "error": self.error,
            "fingerprint": None if self.card is None else self.card.fingerprint(),
        }

    def insertion(self, seed: int, index: int, samples: int) -> InsertionRecord | FailedInsertion:
        """Collect insertion ``index`` of the build seeded ``seed``."""
        from plant.workflows.collect import collect_insertion

        assert self.card is not None, self.error
        result = collect_insertion(self.card, seed, index, samples, world=self.world)
        self.done += 1
        return result

    def stats(self) -> dict[str, Any]:
        """Insertions collected, compiled models and GL renderers alive in this process."""
        from plant.sim import physics, render

        pid = os.getpid()
        return {
            "pid": pid,
            "host": socket.gethostname(),
            "insertions": self.done,
            "compiled_models": len(physics._PRISTINE),
            "renderers": sum(1 for key in render._SHARED if key[0] == pid),
            "threads": {k: os.environ.get(k) for k in (*thread_env(), "MUJOCO_GL")},
        }


def _actor_class(ray: Any, threads: int) -> Any:
    return ray.remote(num_cpus=threads, max_restarts=0, max_task_retries=0)(_CollectorImpl)


@dataclass
class _Slot:
    """One worker slot: its actor, its name and how often it was replaced."""

    index: int
    name: str
    actor: Any
    respawns: int = 0
    busy: bool = False


class _DiedStarting(FleetError):
    """A worker's actor died before it was ready (killed, its node or process lost)."""

    def __init__(self, name: str, why: str) -> None:
        self.why = why
        super().__init__(f"worker {name} did not start: {why}")


def _spawn(
    ray: Any, cls: Any, name: str, card: str, resolution: int | None, world: World, env: Any
) -> tuple[Any, dict[str, Any]]:
    actor = cls.options(name=name, runtime_env=env).remote(card, resolution, world.name)
    try:
        info: dict[str, Any] = ray.get(actor.ready.remote())
    except ray.exceptions.RayActorError as exc:
        raise _DiedStarting(name, first_line(exc)) from None
    except Exception as exc:
        raise FleetError(f"worker {name} did not start: {first_line(exc)}") from None
    return actor, info


def _replace(
    ray: Any,
    cls: Any,
    slot: _Slot,
    last: str,
    *,
    card_arg: str,
    card: Card,
    resolution: int | None,
    world: World,
    env: Any,
    out: Path,
    progress: bool,
) -> int:
    """Give ``slot`` a new actor after its actor died (``last``: how); the actors started.

    A replacement that dies while starting is one more death.  After :data:`MAX_RESPAWNS`
    replacements, or when a replacement starts with another card than the driver's, the
    build ends: :class:`IncompleteBuildError` (the committed insertions are kept).
    """
    started = 0
    base = slot.name.split(".r", 1)[0]
    while True:
        if slot.respawns >= MAX_RESPAWNS:
            raise IncompleteBuildError(
                f"worker {base} died {slot.respawns + 1} times (the last, {slot.name}, {last})",
                out,
            )
        if progress:
            print(
                f"sim: worker {slot.name} died ({last}); a new one takes its place", file=sys.stderr
            )
        ray.kill(slot.actor)
        slot.respawns += 1
        started += 1
        slot.name = f"{base}.r{slot.respawns}"
        try:
            slot.actor, info = _spawn(ray, cls, slot.name, card_arg, resolution, world, env)
        except _DiedStarting as exc:
            last = f"while starting: {exc.why}"
            continue
        except FleetError as exc:
            raise IncompleteBuildError(f"replacing a dead worker: {exc}", out) from None
        try:
            _check_worker(info, card, slot.name)
        except FleetError as exc:
            raise IncompleteBuildError(f"replacing a dead worker: {exc}", out) from None
        return started


def collect_on_ray(
    cluster: Cluster,
    card_arg: str,
    card: Card,
    out: Path,
    *,
    insertions: int,
    samples: int,
    workers: int,
    seed: int = 0,
    val: float | None = None,
    test: float | None = None,
    progress: bool = True,
    append: bool = False,
    world: World | str = DEFAULT_WORLD,
    resolution: int | None = None,
    threads: int = 1,
) -> dict[str, Any]:
    """The single-process :func:`plant.workflows.collect.collect` on ``workers`` actors.

    ``card_arg`` is the card as the user named it: each worker loads it itself (a card
    missing on a worker, or different from the driver's ``card``, is :class:`FleetError`
    before anything is written).  The summary is the single-process one plus ``workers``,
    ``ray`` and ``respawned`` (workers replaced after dying).  A build that cannot finish
    (a worker slot whose actors died :data:`MAX_RESPAWNS` + 1 times, the cluster lost,
    too many failed insertions) raises :class:`IncompleteBuildError` with the insertions
    written so far kept; ``append=True`` continues it (:func:`open_writer`).
    """
    ray = cluster.ray
    if workers < 1:
        raise FleetError(f"--workers must be at least 1, got {workers}")
    if insertions < 1 or samples < 1:
        raise SourceError(f"need at least 1 insertion and 1 sample, got {insertions}, {samples}")
    val_fraction = card.training.val_fraction if val is None else float(val)
    if not (0.0 <= val_fraction < 1.0):
        raise SourceError(f"--val must lie in [0, 1), got {val_fraction}")
    test_fraction = card.training.test_fraction if test is None else float(test)
    if not (0.0 <= test_fraction < 1.0):
        raise SourceError(f"--test must lie in [0, 1), got {test_fraction}")
    w = parse_world(world)
    cls = _actor_class(ray, threads)
    build = uuid.uuid4().hex[:8]
    env = {"env_vars": {**cluster_env(), **thread_env(threads)}}
    slots: list[_Slot] = []
    try:
        for k in range(workers):
            name = f"{ACTOR_PREFIX}{card.name}-{build}-{k}"
            actor, info = _spawn(ray, cls, name, card_arg, resolution, w, env)
            slots.append(_Slot(k, name, actor))
            _check_worker(info, card, name)
        return _drive(
            ray,
            cls,
            slots,
            card_arg,
            card,
            out,
            insertions=insertions,
            samples=samples,
            seed=seed,
            val=val_fraction,
            test=test_fraction,
            progress=progress,
            append=append,
            world=w,
            resolution=resolution,
            address=cluster.address,
            env=env,
        )
    finally:
        for slot in slots:
            ray.kill(slot.actor)


def cluster_env() -> dict[str, str]:
    """What the driver passes on to its collectors beside the thread settings."""
    from vsdata.fleet import worker_env

    return worker_env(1)


def _check_worker(info: dict[str, Any], card: Card, name: str) -> None:
    if info.get("error"):
        raise FleetError(str(info["error"]))
    if info.get("fingerprint") != card.fingerprint():
        raise FleetError(
            f"worker {name} on {info.get('host')}: its card {card.name} differs from the"
            f" driver's (fingerprint {info.get('fingerprint')} vs {card.fingerprint()})"
        )


def _drive(
    ray: Any,
    cls: Any,
    slots: list[_Slot],
    card_arg: str,
    card: Card,
    out: Path,
    *,
    insertions: int,
    samples: int,
    seed: int,
    val: float,
    test: float,
    progress: bool,
    append: bool,
    world: World,
    resolution: int | None,
    address: str,
    env: Any,
) -> dict[str, Any]:
    writer = open_writer(out, card, world, seed, append, samples=samples, insertions=insertions)
    existing = set(writer.insertion_ids)
    written: list[str] = []
    failed: list[dict[str, Any]] = []
    attempts: list[int] = []
    search_time = 0.0
    centring_time = 0.0
    respawned = 0
    cap = MAX_TRIES_FACTOR * insertions
    began = time.perf_counter()
    pending: dict[Any, tuple[int, _Slot]] = {}
    results: dict[int, InsertionRecord | FailedInsertion | None] = {}  # None: already there
    next_index = 0
    commit = 0
    try:
        with Progress(
            insertions * samples, f"sim {card.name} x{len(slots)}", enabled=progress, unit="samples"
        ) as bar:
            while len(written) < insertions:
                # hand out indices to idle workers, never more than are still missing
                for slot in slots:
                    while (
                        not slot.busy
                        and next_index < cap
                        and next_index - commit < insertions - len(written)
                    ):
                        if insertion_id(card, seed, next_index) in existing:
                            results[next_index] = None
                        else:
                            ref = slot.actor.insertion.remote(seed, next_index, samples)
                            pending[ref] = (next_index, slot)
                            slot.busy = True
                        next_index += 1
                # commit what is ready, in index order
                while commit in results and len(written) < insertions:
                    result = results.pop(commit)
                    if result is None:
                        written.append(insertion_id(card, seed, commit))
                        bar.update(samples)
                    elif isinstance(result, InsertionRecord):
                        result.write(writer)
                        written.append(result.insertion_id)
                        attempts.append(result.attempts)
                        search_time += result.outcome.time.total
                        centring_time += result.source.get("centring", {}).get("sim_seconds", 0.0)
                        bar.update(samples, insertions=len(written), attempts=result.attempts)
                    else:
                        failed.append(result.as_dict())
                        bar.update(0, failed=len(failed))
                    commit += 1
                if len(written) >= insertions:
                    break
                if commit >= cap:
                    raise too_many_failures(card, out, failed, commit, len(written))
                if not pending:
                    continue
                try:
                    done, _ = ray.wait(list(pending), num_returns=1)
                except ray.exceptions.RayError as exc:
                    raise IncompleteBuildError(
                        f"the Ray cluster failed: {first_line(exc)}", out
                    ) from None
                ref = done[0]
                index, slot = pending.pop(ref)
                slot.busy = False
                try:
                    results[index] = ray.get(ref)
                except ray.exceptions.RayActorError as exc:
                    # the worker died: its index goes to a new actor in the same slot
                    respawned += _replace(
                        ray,
                        cls,
                        slot,
                        f"on insertion {index}: {first_line(exc)}",
                        card_arg=card_arg,
                        card=card,
                        resolution=resolution,
                        world=world,
                        env=env,
                        out=out,
                        progress=progress,
                    )
                    ref = slot.actor.insertion.remote(seed, index, samples)
                    pending[ref] = (index, slot)
                    slot.busy = True
                except ray.exceptions.RayError as exc:
                    raise IncompleteBuildError(
                        f"insertion {index} on worker {slot.name}: {first_line(exc)}", out
                    ) from None
    finally:
        # also when interrupted or giving up: the committed insertions stay, split
        splits = _set_splits(writer, written, val, test, seed)
        writer.close()
    summary = build_summary(
        card,
        out,
        seed,
        world,
        written,
        existing,
        samples,
        failed,
        attempts,
        search_time,
        centring_time,
        began,
        splits,
    )
    return {**summary, "workers": len(slots), "ray": address, "respawned": respawned}


def build_from_args(args: Any, card: Card, out: Path, progress: bool, **kw: Any) -> dict[str, Any]:
    """``SimSource.build`` with ``--ray``: connect, collect on ``--workers`` actors."""
    from vsdata.fleet import check_workers, connect

    workers = check_workers(args, default=2)
    with connect(args.ray) as cluster:
        return collect_on_ray(
            cluster,
            args.card,
            card,
            out,
            workers=workers,
            progress=progress,
            resolution=args.resolution,
            **kw,
        )
