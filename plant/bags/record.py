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
        self.pending_images: dict[str, NDArray[np.uint8]] | None = None
        self._track: list[tuple[float, FloatArray]] = []  # every logged TCP pose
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
        self._track.append((t, p))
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

    def exposure(self, t_mid: float) -> None:
        """The pending images of an exposure while moving, stamped ``t_mid`` (the middle
        of the exposure: how the cell's cameras stamp), with the TCP there interpolated
        between the poses logged around it (those of its sub-frames)."""
        if self.pending_images is None:
            raise BagError(f"no exposure ended before its mid-exposure time {t_mid} s")
        images, self.pending_images = self.pending_images, None
        ts = np.array([t for t, _ in self._track])
        ps = np.array([p for _, p in self._track])
        tcp = np.array([np.interp(t_mid, ts, ps[:, k]) for k in range(3)])
        s = self.stamp(t_mid)
        self._add(s, lambda: self.bag.write_images(s, images))
        self.last_capture = (s, tcp)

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

    def begin_exposure(self) -> None:
        """Forwarded: an exposure while the robot moves begins; the TCP is logged."""
        self._plant.begin_exposure()
        self._log_now()

    def add_subframe(self) -> None:
        """Forwarded; the TCP pose and wrench of every sub-frame are logged (the motion the
        exposure integrates, for the pose at its middle)."""
        self._plant.add_subframe()
        self._log_now()

    def end_exposure(self) -> NDArray[np.uint8]:
        """The exposure's crops, cut from its full (blurred) images, which wait for their
        mid-exposure stamp (:meth:`InsertionLog.exposure`) to be logged."""
        images = self._plant.end_exposure_images()
        self._log_now()
        self._log.pending_images = dict(zip(self._names, images, strict=True))
        self.captures += 1
        return self._cropper.extract(images)

    def _log_now(self) -> None:
        p = self._plant
        self._log.state(p.time, p.tcp_position, p.force_along_l, rate_limited=False)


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
        """Forwarded; attempts and servo iterations become events (a capture while moving
        is logged at its mid-exposure time once its crops come)."""
        if obs.crops is not None and self._log.pending_images is not None:
            if obs.capture_time is None:
                raise BagError("crops of an exposure while moving came without their time")
            self._log.exposure(obs.capture_time)
        command = self.controller.step(obs)
        info = command.info
        attempt = info.get("attempt")
        if isinstance(attempt, int) and attempt > self._attempt and not command.done:
            if self._attempt > 0:
                self._log.event(obs.t, ATTEMPT_FAILURE, attempt=self._attempt)
            self._attempt = attempt
            self._log.event(obs.t, ATTEMPT_START, attempt=attempt, target=command.target.tolist())
        if "iteration" in info and "e" in info:  # an estimate (stop-and-go or continuous)
            fields: dict[str, Any] = {"iteration": int(info["iteration"]), "correction": info["e"]}
            if "capture_time" in info:
                fields["moving"] = True
            if self._log.last_capture is not None:
                stamp, tcp = self._log.last_capture
                fields["capture_stamp"] = stamp
                fields["tcp"] = tcp.tolist()
            self._log.event(obs.t, SERVO_ITERATION, **fields)
        return command


CONTROLLERS = ("spiral", "servo", "continuous")
"""What a recording runs: the collection's spiral search, or the stop-and-go or the
continuous servo followed by it."""


def _controller(
    card: Card, plant: Plant, controller: str, servo: ServoModel | None, n_iters: int
) -> Controller:
    """The collection's spiral search, or the servo (stop-and-go: ``n_iters`` iterations;
    or continuous) followed by it."""
    if servo is None:
        return collection_search(card, search_estimate(card, plant), plant.l)
    from plant.cell.controllers import SpiralSearch
    from plant.cell.controllers.chain import Chain
    from plant.cell.controllers.continuous import ContinuousServo
    from plant.cell.controllers.servo import ServoThenSpiral, VisualServo

    beliefs: dict[str, Any] = {"l": plant.l, "contact_plane": plant.nominal_hole}

    def search(centre: FloatArray) -> SpiralSearch:
        return collection_search(card, centre, plant.l)

    if controller == "continuous":
        stage = ContinuousServo.from_regressor(servo.regressor, servo.geometry, card, **beliefs)
        return Chain([("continuous", stage)], search, plant.l, plant.nominal_hole)
    vs = VisualServo.from_regressor(
        servo.regressor, servo.geometry, card, n_iters=n_iters, **beliefs
    )
    return ServoThenSpiral(vs, search)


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
        controller: str = "servo",
    ) -> None:
        self.bag, self.iid, self.base, self.rate, self.servo = bag, iid, base, rate, servo
        self.servo_iters = servo_iters
        self.kind = "spiral" if servo is None else controller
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
            "spiral" if self.servo is None else f"{self.kind}+spiral ({self.servo.ref})"
        )
        log.event(0.0, INSERTION_START, source=source)
        log.hole(0.0, plant.nominal_hole)
        log.state(0.0, plant.tcp_position, plant.force_along_l, rate_limited=False)

    def controller(self, card: Card, plant: Plant) -> Controller:
        """The collection's search, or the servo followed by it, its commands logged."""
        return RecordingController(
            _controller(card, plant, self.kind, self.servo, self.servo_iters), self._log()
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
    controller: str = "servo",
    rate: float = DEFAULT_RATE,
    world: World | str = DEFAULT_WORLD,
) -> tuple[bool, int, int]:
    """Record insertion ``index``: :func:`plant.workflows.collect.collect_insertion` with hooks that
    log it (in ``world``).  Returns ``(succeeded, attempts, last stamp)``."""
    iid = insertion_id(card, seed, index)
    hooks = _BagHooks(bag, iid, base, rate, servo, servo_iters, controller)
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
    controller: str | None = None,
    compressed_images: bool = False,
    rate: float = DEFAULT_RATE,
    progress: bool = True,
    world: World | str = DEFAULT_WORLD,
) -> dict[str, Any]:
    """Record ``insertions`` successful insertions (as the sim source collects them, in
    ``world``, default ``default``) into a bag.

    ``controller`` (one of :data:`CONTROLLERS`) defaults to the spiral without ``servo``
    and to the stop-and-go servo with it.  Failed searches are logged (``failure``
    events) and another insertion is drawn, at most
    :data:`plant.workflows.collect.MAX_TRIES_FACTOR` times the asked number, as the
    collection does.  Returns a JSON-ready summary.
    """
    if insertions < 1 or samples < 1:
        raise BagError(f"need at least 1 insertion and 1 sample, got {insertions}, {samples}")
    if not (math.isfinite(rate) and rate > 0):
        raise BagError(f"--rate must be positive, got {rate}")
    kind = controller or ("spiral" if servo is None else "servo")
    if kind not in CONTROLLERS:
        raise BagError(f"unknown controller {kind!r} (known: {', '.join(CONTROLLERS)})")
    if (kind == "spiral") != (servo is None):
        raise BagError(f"the {kind} controller {'takes no' if servo is None else 'needs a'} model")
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
            controller=kind,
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
                    controller=kind,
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
        "controller": kind,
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
