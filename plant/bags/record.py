"""``vsplant record``: run the simulated cell's collection and log it as a ROS bag.

The recording runs *the* collection procedure,
:func:`plant.workflows.collect.collect_insertion` — the same insertion seeds and
variations, the same spiral search (or the servo followed by the spiral
search), the same sampling — through its :class:`plant.workflows.collect.CollectionHooks`,
with two transparent wrappers that only watch: :class:`RecordingPlant` forwards
every call to the real :class:`~plant.sim.physics.Plant` and logs the TCP pose,
target and wrench (at ``rate`` Hz, and at every capture) and the full images of
every capture; :class:`RecordingController` forwards to the pure controller
and turns its commands into insertion events.  A dataset built
from the bag therefore equals the one the sim source writes for the same
seed.  Stamps are simulated time; insertion ``k`` is offset so the bag's
clock runs on (each plant starts at t = 0).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant.bags._events import (
    ATTEMPT_FAILURE,
    ATTEMPT_START,
    FAILURE,
    INSERTION_END,
    INSERTION_START,
    SAMPLE_END,
    SAMPLE_START,
    SERVO_ITERATION,
    SESSION,
    SUCCESS,
)
from plant.bags.writer import BagWriter
from plant.cell.controllers import Command, Controller, Observation
from plant.cell.loop import Outcome
from plant.cell.servo_model import ServoModel
from plant.errors import BagError
from plant.sim.conditions import DEFAULT_WORLD, World, parse_world
from plant.sim.physics import Plant
from plant.sim.render import CropSet, close_shared_renderers
from plant.workflows.collect import (
    MAX_TRIES_FACTOR,
    CollectionHooks,
    FailedInsertion,
    InsertionRecord,
    collect_insertion,
    collection_search,
    insertion_id,
    search_estimate,
)
from vsdata.cards import Card
from vsdata.progress import Progress
from vsdata.types import FloatArray

NS = 1_000_000_000

DEFAULT_RATE = 100.0
"""Hz at which the TCP pose, target and wrench are logged between captures."""
GAP = 1.0
"""Seconds of bag time between the end of one insertion and the start of the next."""


def to_ns(t: float) -> int:
    """Simulated seconds as integer nanoseconds."""
    return round(t * NS)


class InsertionLog:
    """The messages of one insertion, buffered and written in stamp order when it ends."""

    def __init__(self, bag: BagWriter, iid: str, base: int, l: ArrayLike, rate: float) -> None:  # noqa: E741
        self.bag = bag
        self.iid = iid
        self.base = base
        self.l = np.asarray(l, dtype=np.float64)
        self.period = 1.0 / rate
        self._items: list[tuple[int, int, Callable[[], None]]] = []
        self._next_state = -math.inf
        self._next_target = -math.inf
        self.last_capture: tuple[int, FloatArray] | None = None
        self.end = base

    def stamp(self, t: float) -> int:
        """Bag stamp (ns) of simulated time ``t``."""
        return self.base + to_ns(t)

    def _add(self, stamp: int, write: Callable[[], None]) -> None:
        self._items.append((stamp, len(self._items), write))
        self.end = max(self.end, stamp)

    def event(self, t: float, kind: str, **fields: Any) -> None:
        """An insertion event at simulated time ``t``."""
        s = self.stamp(t)
        self._add(s, lambda: self.bag.write_event(s, kind, self.iid, **fields))

    def state_due(self, t: float) -> bool:
        """Whether the rate-limited pose and wrench are due at ``t``."""
        return t >= self._next_state

    def state(self, t: float, tcp: FloatArray, force: float, rate_limited: bool = True) -> None:
        """TCP pose and wrench at ``t`` (counted against the log rate unless ``rate_limited``)."""
        if rate_limited:
            self._next_state = t + self.period - 1e-12
        s, p, f = self.stamp(t), tcp.copy(), float(force)
        self._add(s, lambda: self.bag.write_pose(s, p))
        self._add(s, lambda: self.bag.write_wrench(s, f, self.l))

    def target(self, t: float, target: FloatArray) -> None:
        """The commanded TCP setpoint (rate-limited)."""
        if t < self._next_target:
            return
        self._next_target = t + self.period - 1e-12
        s, p = self.stamp(t), target.copy()
        self._add(s, lambda: self.bag.write_target(s, p))

    def images(self, t: float, images: dict[str, NDArray[np.uint8]], tcp: FloatArray) -> None:
        """One capture: every camera's image, and the TCP pose at the same stamp."""
        s = self.stamp(t)
        self._add(s, lambda: self.bag.write_images(s, images))
        self.last_capture = (s, tcp.copy())

    def hole(self, t: float, h: FloatArray) -> None:
        """The nominal hole the cell believes."""
        s, p = self.stamp(t), h.copy()
        self._add(s, lambda: self.bag.write_hole(s, p))

    def flush(self) -> None:
        """Write everything, in stamp order (ties in the order logged)."""
        for _stamp, _seq, write in sorted(self._items, key=lambda x: (x[0], x[1])):
            write()
        self._items.clear()


class RecordingPlant:
    """A :class:`~plant.sim.physics.Plant` that logs what a cell's sensors and cameras would.

    Every attribute is the real plant's; ``set_target``, ``step`` and ``crops``
    are forwarded unchanged and logged.  ``crops`` renders the full images
    once and cuts the crops from them exactly as :meth:`Plant.crops` does.
    """

    def __init__(self, plant: Plant, log: InsertionLog) -> None:
        self._plant = plant
        self._log = log
        card = plant.card
        self._cropper = CropSet(
            plant.nominal_cameras,
            plant.nominal_hole,
            plant.l,
            card.cameras.crop_side,
            card.cameras.resolution,
            card.cameras.oversample,
        )
        self._names = [c.name for c in plant.nominal_cameras]
        self.pending_target: tuple[float, FloatArray] | None = None
        self.captures = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._plant, name)

    def set_target(self, p: ArrayLike) -> None:
        """Forwarded; the target is logged."""
        self._plant.set_target(p)
        target = np.asarray(p, dtype=np.float64)
        self.pending_target = (self._plant.time, target.copy())
        self._log.target(self._plant.time, target)

    def step(self, n: int = 1) -> None:
        """Forwarded; the TCP pose and wrench are logged at the log rate."""
        self._plant.step(n)
        if self._log.state_due(self._plant.time):  # query (mj_forward) only when logging
            self._log.state(self._plant.time, self._plant.tcp_position, self._plant.force_along_l)

    def crops(self) -> NDArray[np.uint8]:
        """The plant's crops; the full images and the TCP pose at this instant are logged."""
        images = self._plant.render()
        t, tcp = self._plant.time, self._plant.tcp_position
        self._log.state(t, tcp, self._plant.force_along_l, rate_limited=False)
        self._log.images(t, dict(zip(self._names, images, strict=True)), tcp)
        self.captures += 1
        return self._cropper.extract(images)


class RecordingController:
    """A pure controller whose commands are also logged as insertion events."""

    def __init__(self, controller: Controller, log: InsertionLog) -> None:
        self.controller = controller
        self._log = log
        self._attempt = 0

    def reset(self, start: ArrayLike) -> None:
        """Forwarded."""
        self._attempt = 0
        self.controller.reset(start)

    def step(self, obs: Observation) -> Command:
        """Forwarded; attempts and servo iterations become events."""
        command = self.controller.step(obs)
        info = command.info
        attempt = info.get("attempt")
        if isinstance(attempt, int) and attempt > self._attempt and not command.done:
            if self._attempt > 0:
                self._log.event(obs.t, ATTEMPT_FAILURE, attempt=self._attempt)
            self._attempt = attempt
            self._log.event(obs.t, ATTEMPT_START, attempt=attempt, target=command.target.tolist())
        if info.get("phase") == "infer" and "iteration" in info:
            fields: dict[str, Any] = {"iteration": int(info["iteration"]), "correction": info["e"]}
            if self._log.last_capture is not None:
                stamp, tcp = self._log.last_capture
                fields["capture_stamp"] = stamp
                fields["tcp"] = tcp.tolist()
            self._log.event(obs.t, SERVO_ITERATION, **fields)
        return command


def _controller(card: Card, plant: Plant, servo: ServoModel | None, n_iters: int) -> Controller:
    """The collection's spiral search, or the servo (``n_iters`` iterations) followed by it."""
    if servo is None:
        return collection_search(card, search_estimate(card, plant), plant.l)
    from plant.cell.controllers.servo import ServoThenSpiral, VisualServo

    vs = VisualServo.from_regressor(
        servo.regressor,
        servo.geometry,
        card,
        l=plant.l,
        contact_plane=plant.nominal_hole,
        n_iters=n_iters,
    )
    return ServoThenSpiral(vs, lambda c: collection_search(card, c, plant.l))


class _BagHooks(CollectionHooks):
    """The collection of one insertion, logged: the plant and the controller wrapped,
    the insertion's events around them."""

    def __init__(
        self,
        bag: BagWriter,
        iid: str,
        base: int,
        rate: float,
        servo: ServoModel | None,
        servo_iters: int = 3,
    ) -> None:
        self.bag, self.iid, self.base, self.rate, self.servo = bag, iid, base, rate, servo
        self.servo_iters = servo_iters
        self.log: InsertionLog | None = None

    def _log(self) -> InsertionLog:
        if self.log is None:  # pragma: no cover - wrap_plant comes first
            raise BagError("the recording's log is used before the plant is wrapped")
        return self.log

    def wrap_plant(self, plant: Plant) -> Plant:
        """The :class:`RecordingPlant` of this insertion's log."""
        self.log = InsertionLog(self.bag, self.iid, self.base, plant.l, self.rate)
        return cast(Plant, RecordingPlant(plant, self.log))

    def started(self, plant: Plant, source: dict[str, Any]) -> None:
        """``insertion_start`` (with the controller), the nominal hole, the TCP at t = 0."""
        log = self._log()
        source["controller"] = (
            "spiral" if self.servo is None else f"servo+spiral ({self.servo.ref})"
        )
        log.event(0.0, INSERTION_START, source=source)
        log.hole(0.0, plant.nominal_hole)
        log.state(0.0, plant.tcp_position, plant.force_along_l, rate_limited=False)

    def controller(self, card: Card, plant: Plant) -> Controller:
        """The collection's search, or the servo followed by it, its commands logged."""
        return RecordingController(
            _controller(card, plant, self.servo, self.servo_iters), self._log()
        )

    def succeeded(
        self, plant: Plant, outcome: Outcome, label: FloatArray, extras: dict[str, FloatArray]
    ) -> None:
        """``success`` with the label position (p*) and the simulator's truth."""
        self._log().event(
            plant.time,
            SUCCESS,
            attempt=outcome.attempts,
            attempts=outcome.attempts,
            tcp=label.tolist(),
            extras={k: v.tolist() for k, v in extras.items()},
        )

    def wrap_sampler(self, plant: Plant) -> Plant:
        """The recording plant with sample start/end events around each capture."""
        return cast(Plant, _SampleEvents(cast(RecordingPlant, plant), self._log()))

    def ended(self, plant: Plant, result: InsertionRecord | FailedInsertion) -> None:
        """``failure`` (why) where there is no record, then ``insertion_end``."""
        log = self._log()
        if isinstance(result, FailedInsertion):
            attempts = 0 if result.outcome is None else result.outcome.attempts
            log.event(plant.time, FAILURE, attempts=attempts, reason=result.reason)
        log.event(plant.time, INSERTION_END, success=isinstance(result, InsertionRecord))


def record_insertion(
    bag: BagWriter,
    card: Card,
    seed: int,
    index: int,
    samples: int,
    base: int,
    *,
    servo: ServoModel | None = None,
    servo_iters: int = 3,
    rate: float = DEFAULT_RATE,
    world: World | str = DEFAULT_WORLD,
) -> tuple[bool, int, int]:
    """Record insertion ``index``: :func:`plant.workflows.collect.collect_insertion` with hooks that
    log it (in ``world``).  Returns ``(succeeded, attempts, last stamp)``."""
    hooks = _BagHooks(bag, insertion_id(card, seed, index), base, rate, servo, servo_iters)
    result = collect_insertion(card, seed, index, samples, hooks=hooks, world=world)
    if isinstance(result, InsertionRecord):
        ok, attempts = True, result.attempts
    else:
        ok, attempts = False, 0 if result.outcome is None else result.outcome.attempts
    return ok, attempts, _finish(hooks._log())


def _finish(log: InsertionLog) -> int:
    log.flush()
    return log.end


class _SampleEvents:
    """The recording plant during sampling: each capture is one sample, with start/end events.

    :func:`plant.workflows.collect.sample_at_success` settles at a retract point, then for
    each sample sets its target, settles and captures; a capture closes the
    sample whose target was set last.
    """

    def __init__(self, plant: RecordingPlant, log: InsertionLog) -> None:
        self._plant = plant
        self._log = log
        self._index = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._plant, name)

    def set_target(self, p: ArrayLike) -> None:
        """Forwarded."""
        self._plant.set_target(p)

    def step(self, n: int = 1) -> None:
        """Forwarded."""
        self._plant.step(n)

    def crops(self) -> NDArray[np.uint8]:
        """A sample: ``sample_start`` at its target's time, the capture, ``sample_end``."""
        pending = self._plant.pending_target
        t_now = self._plant.time
        t0, target = pending if pending is not None else (t_now, self._plant.target)
        self._log.event(t0, SAMPLE_START, sample=self._index, target=target.tolist())
        crops = self._plant.crops()
        covered = [float(v) for v in self._plant.occlusion]
        self._log.event(t_now, SAMPLE_END, sample=self._index, occlusion=covered)
        self._index += 1
        return crops


def record(
    card: Card,
    out: str | Path,
    fmt: str,
    *,
    insertions: int,
    samples: int,
    seed: int = 0,
    servo: ServoModel | None = None,
    servo_iters: int = 3,
    compressed_images: bool = False,
    rate: float = DEFAULT_RATE,
    progress: bool = True,
    world: World | str = DEFAULT_WORLD,
) -> dict[str, Any]:
    """Record ``insertions`` successful insertions (as the sim source collects them, in
    ``world``, default ``default``) into a bag.

    Failed searches are logged (``failure`` events) and another insertion is
    drawn, at most :data:`plant.workflows.collect.MAX_TRIES_FACTOR` times the asked
    number, as the collection does.  Returns a JSON-ready summary.
    """
    if insertions < 1 or samples < 1:
        raise BagError(f"need at least 1 insertion and 1 sample, got {insertions}, {samples}")
    if not (math.isfinite(rate) and rate > 0):
        raise BagError(f"--rate must be positive, got {rate}")
    w = parse_world(world)
    began = time.perf_counter()
    info_plant = Plant(card, seed=0)
    cameras, l_vec = info_plant.nominal_cameras, info_plant.l
    info_plant.close()
    written: list[str] = []
    failed: list[str] = []
    attempts: list[int] = []
    with BagWriter(out, fmt, compressed_images=compressed_images) as bag:
        t0 = NS
        bag.write_event(
            t0,
            SESSION,
            component=card.name,
            cameras=[c.name for c in cameras],
            l=l_vec.tolist(),
            crop_side=card.cameras.crop_side,
            resolution=card.cameras.resolution,
            card_fingerprint=card.fingerprint(),
            controller="spiral" if servo is None else "servo",
            model=None if servo is None else servo.ref,
            seed=int(seed),
            samples=int(samples),
            world=w.name,
        )
        bag.set_cameras(t0, cameras)
        base = t0 + NS
        with Progress(
            insertions * samples, f"record {card.name}", enabled=progress, unit="samples"
        ) as bar:
            index = 0
            while len(written) < insertions:
                if index >= MAX_TRIES_FACTOR * insertions:
                    raise BagError(
                        f"{len(failed)} of {index} insertions of {card.name} failed; "
                        f"only {len(written)} recorded"
                    )
                ok, n_attempts, end = record_insertion(
                    bag,
                    card,
                    seed,
                    index,
                    samples,
                    base,
                    servo=servo,
                    servo_iters=servo_iters,
                    rate=rate,
                    world=w,
                )
                iid = insertion_id(card, seed, index)
                if ok:
                    written.append(iid)
                    attempts.append(n_attempts)
                    bar.update(samples, attempts=n_attempts)
                else:
                    failed.append(iid)
                base = end + to_ns(GAP)
                index += 1
        images, messages = bag.images_written, bag.messages_written
    close_shared_renderers()  # the insertions share this thread's GL context
    wall = time.perf_counter() - began
    return {
        "bag": str(out),
        "format": fmt,
        "card": card.name,
        "controller": "spiral" if servo is None else "servo",
        "model": None if servo is None else servo.ref,
        "seed": int(seed),
        "insertions": written,
        "failed_insertions": failed,
        "attempts": attempts,
        "samples": len(written) * samples,
        "images": images,
        "messages": messages,
        "wall_seconds": wall,
        "images_per_second": images / wall if wall > 0 else None,
    }
