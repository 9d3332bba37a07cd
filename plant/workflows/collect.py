"""Self-supervised collection in simulation: what the ``sim`` source of ``vsdata build`` runs
(:mod:`plant.workflows.sim_source`).

Per insertion: a fresh plant variation drawn from the insertion's seed, a
spiral search from the plant's initial error, then at the position where the search
succeeded the sampling of the paper — the direction uniform in the plane, the
magnitude ``U(0, offset_radius)``, an offset along ``-l`` of
``U(0, offset_depth)`` (from the card) — and a crop from every camera at each
sample.  The TCP is retracted out of the holes by the position actuators, then
put at each sample (:meth:`plant.sim.physics.Plant.place`: the robot's path between
samples is not simulated, and its time is not charged to any insertion clock)
and held by the actuators until it has settled.

The labels come from the search's success position only: ``offsets`` are the
measured TCP minus that position.  The spiral inserts at the first node inside the
region where the pins go in, on the side it approaches from, so that position is off
by up to about clearance/2 — the same for all the crops of an insertion.  By default
the cell therefore measures the region after each success (:mod:`plant.workflows.centring`:
insertion probes bisecting three chords to the card's ``centring_resolution``) and
labels from its centre; the search is centred on the nominal hole as in the paper.
With ``centring_resolution = "0 mm"`` the raw success position is the label, and the
search is centred on the nominal hole plus an offset drawn uniformly from a disc of
the sampling radius (:func:`search_estimate`), which the images do not show: centred
on the nominal hole, the label error would point to the nominal side of the true hole
— which the cameras see — and the regressor would learn to stop short; with the disc
it keeps its size but loses its direction, and the mean squared error regresses the
centre (Sec. III-C of the paper).  The simulator's truth (``true_hole``, and
``true_success_tcp``, the TCP position that centres the pins over the holes) is stored
in the insertion's extras for evaluation and never used as a label.

The plant is that of a world of conditions (:mod:`plant.sim.conditions`; ``--conditions``,
default ``default``: the card's ranges, the disturbances the cell has, so the
self-supervised data holds them).  The dataset records the world (``info.json``'s
``extra.world`` and every insertion's ``source.world``) and, per insertion, the fraction
of each crop an occluder covered (the extra ``occlusion``, float32 ``[N, cams]``, zeros
without occluders).

``eye_in_hand=True`` (``--eye-in-hand``) collects in the cell of the coarse stage
(:class:`plant.sim.eye_plant.EyePlant`: the eye-in-hand camera on the flange, the TCP that
turns, and in a world with ``lights`` its three lamps and the cell's lights dimmed per
capture), with the TCP started where the fixed-camera plant starts it.  Those lamps and
the dimming reach the fixed cameras' crops too, so an in-plane model that serves after
the coarse stage is trained on data of that cell (``info.json``'s ``extra.eye_in_hand``).

Everything is drawn from seeds derived from ``--seed`` and the insertion
index, so a build is deterministic and each insertion is reproducible alone
(:func:`collect_insertion`).  Each insertion is written atomically; a build that
stops early — interrupted (Ctrl-C), killed, or giving up (too many failed insertions;
on Ray, workers that keep dying: :class:`vsdata.errors.IncompleteBuildError`) — keeps a
valid dataset of the insertions committed so far, and ``vsdata build ... --append``
(``append=True``) continues it to the dataset one uninterrupted build makes.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from plant.cell.controllers import Controller, SpiralSearch
from plant.cell.controllers.grid import plane_basis
from plant.cell.loop import DEFAULT_CONTROL_PERIOD, Outcome, run_controller
from plant.errors import ConditionsError, PlantError
from plant.sim.conditions import DEFAULT_WORLD, World, parse_world
from plant.sim.eye_plant import EyePlant
from plant.sim.physics import Plant, approach_position
from plant.sim.render import close_shared_renderers
from plant.sim.variation import Variation, sample_variation
from plant.workflows.centring import Centring, centre_success
from plant.workflows.settle import settle_at
from vsdata import DatasetWriter, split_by_insertion
from vsdata.cards import Card
from vsdata.errors import IncompleteBuildError, SourceError, SplitError
from vsdata.progress import Progress
from vsdata.types import FloatArray

SEARCH_CONTROL_PERIOD = DEFAULT_CONTROL_PERIOD
"""Control period of the spiral search during collection (s): the cell's robot-interface rate."""
SEARCH_HOP_HEIGHT = 0.2e-3
"""Between attempts the collection's search retracts this far above the board (m), not the
card's full approach height: the pins clear the surface (the board top is the contact plane
exactly; the variation moves nothing along ``l``)."""
SEARCH_GUARD_HEIGHT = 0.05e-3
"""The collection's search descends fast to this height above the board (m), then at the
guarded speed (the controller's default is 0.2 mm).  With :data:`SEARCH_HOP_HEIGHT` an
attempt takes ~0.14 s of simulated time instead of ~0.23 s (0.5 mm hop, 0.2 mm guard), with
the same attempts and success positions on every card (checked over several insertions)."""
MAX_TRIES_FACTOR = 2
"""A build draws at most this many times the asked insertions before giving up on failures."""


def insertion_seed(seed: int, index: int) -> int:
    """The seed of insertion ``index`` of a build seeded ``seed`` (variation and sampling)."""
    state = np.random.SeedSequence([int(seed), int(index)], spawn_key=(0x5EED,)).generate_state(1)
    return int(state[0])


def insertion_id(card: Card, seed: int, index: int) -> str:
    """Stable id of insertion ``index`` of a build of ``card`` seeded ``seed``."""
    return f"{card.name}-s{seed}-{index:05d}"


def sample_offsets(
    rng: np.random.Generator,
    n: int,
    l: FloatArray,  # noqa: E741 - the paper's name
    radius: float,
    depth: float,
) -> FloatArray:
    """``n`` TCP offsets from the success position (the paper's sampling), ``[n, 3]``.

    Direction uniform in the plane orthogonal to ``l``, magnitude ``U(0, radius)``
    in the plane, and ``U(0, depth)`` along ``-l`` (away from the board).
    """
    basis = plane_basis(l)
    lv = np.asarray(l, dtype=np.float64) / np.linalg.norm(l)
    phi = rng.uniform(0.0, 2.0 * math.pi, n)
    magnitude = rng.uniform(0.0, radius, n)
    lift = rng.uniform(0.0, depth, n)
    inplane = magnitude[:, None] * (
        np.cos(phi)[:, None] * basis[0] + np.sin(phi)[:, None] * basis[1]
    )
    out: FloatArray = inplane - lift[:, None] * lv
    return out


def search_estimate(card: Card, plant: Plant) -> FloatArray:
    """Where the collection's search is centred.

    With centred labels (``collection.centring_resolution`` > 0) the nominal hole, as in
    the paper.  With raw ones the nominal hole plus an offset drawn from the plant's
    seed (deterministic per insertion), uniform in a disc of
    ``collection.offset_radius``; see the module docstring for why.
    """
    if card.collection.centring_resolution > 0:
        return plant.nominal_hole
    rng = np.random.default_rng(np.random.SeedSequence([int(plant.seed), 0x5EA2C4]))
    angle = rng.uniform(0.0, 2.0 * math.pi)
    radius = card.collection.offset_radius * math.sqrt(rng.uniform())
    u, v = plane_basis(plant.l)
    out: FloatArray = plant.nominal_hole + radius * (math.cos(angle) * u + math.sin(angle) * v)
    return out


def label_position(
    plant: Plant, card: Card, success: FloatArray
) -> tuple[FloatArray, Centring | None]:
    """The position an insertion's samples are labelled from, with the centring done.

    The search's ``success`` itself where ``collection.centring_resolution`` is 0, else
    the centre of the insertable region found by probing around it
    (:func:`plant.workflows.centring.centre_success`, which raises :class:`PlantError`).
    """
    if card.collection.centring_resolution <= 0:
        return success, None
    hop = min(SEARCH_HOP_HEIGHT, card.robot.approach_height)
    centring = centre_success(
        plant,
        card,
        success,
        hop_height=hop,
        guard_height=min(SEARCH_GUARD_HEIGHT, hop),
        height_range=getattr(plant, "board_height_range", None),
    )
    return centring.position, centring


def collection_search(
    card: Card,
    hole_estimate: FloatArray,
    l: FloatArray,  # noqa: E741 - the paper's name
    height_range: float | None = None,
) -> SpiralSearch:
    """The spiral search the collection runs: the card's, with :data:`SEARCH_HOP_HEIGHT` and
    :data:`SEARCH_GUARD_HEIGHT` above the highest board of ``height_range`` (default the
    card's whole ``[conditions] height``; the world's: :attr:`Plant.board_height_range`)."""
    hop = min(SEARCH_HOP_HEIGHT, card.robot.approach_height)
    guard = min(SEARCH_GUARD_HEIGHT, hop)
    return SpiralSearch.from_card(
        card, hole_estimate, l, hop_height=hop, guard_height=guard, height_range=height_range
    )


@dataclass(frozen=True)
class InsertionRecord:
    """One collected insertion, ready for :meth:`vsdata.DatasetWriter.add_insertion`."""

    insertion_id: str
    crops: NDArray[np.uint8]  # [N, cams, r, r, 3]
    offsets: FloatArray  # [N, 3] measured TCP minus success position
    success_tcp: FloatArray  # [3]
    attempts: int
    source: dict[str, Any]
    extras: dict[str, FloatArray]
    outcome: Outcome

    def write(self, writer: DatasetWriter) -> None:
        """Append this insertion to a dataset (atomic)."""
        writer.add_insertion(
            self.insertion_id,
            crops=self.crops,
            offsets=self.offsets,
            success_tcp=self.success_tcp,
            attempts=self.attempts,
            source=self.source,
            extras=self.extras,
        )


def sample_at_success(
    plant: Plant,
    card: Card,
    success: FloatArray,
    rng: np.random.Generator,
    samples: int,
    on_sample: Callable[[], None] | None = None,
    *,
    occlusion: NDArray[np.float32] | None = None,
) -> tuple[NDArray[np.uint8], FloatArray]:
    """Retract out of the holes, then crops ``[N, cams, r, r, 3]`` and offsets ``[N, 3]``.

    The offsets are drawn with :func:`sample_offsets` from the card's collection
    ranges (raised by the plant's board height range, :attr:`Plant.board_height_range`,
    so that no sample lies in a board that sits higher); the TCP is placed at each and
    held until settled (:func:`settle_at`), and the recorded offset of each sample is
    the measured TCP minus ``success``.
    ``on_sample`` is called after each sample (progress).  ``occlusion`` (``[N, cams]``),
    when given, receives each capture's covered fractions (:attr:`Plant.occlusion`).
    """
    l_vec = plant.l
    settle_at(plant, success - card.robot.approach_height * l_vec)
    wanted = sample_offsets(
        rng, samples, l_vec, card.collection.offset_radius, card.collection.offset_depth
    )
    # ``success`` lies on the nominal contact plane; where the board may sit higher (the
    # world's height range) the samples start that much higher, clear of it.  The labels
    # are in-plane and do not change.
    lift = float(getattr(plant, "board_height_range", 0.0) or 0.0)
    if lift > 0:
        wanted = wanted - lift * l_vec
    r = card.cameras.resolution
    crops = np.empty((samples, card.cameras.count, r, r, 3), dtype=np.uint8)
    offsets = np.empty((samples, 3))
    for k in range(samples):
        tcp = settle_at(plant, success + wanted[k], place=True)
        offsets[k] = tcp - success
        crops[k] = plant.crops()
        if occlusion is not None:
            occlusion[k] = plant.occlusion
        if on_sample is not None:
            on_sample()
    return crops, offsets


@dataclass(frozen=True)
class FailedInsertion:
    """An insertion that yielded no samples: the search failed or the plant misbehaved."""

    index: int
    reason: str
    outcome: Outcome | None

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        out: dict[str, Any] = {"index": self.index, "reason": self.reason}
        if self.outcome is not None:
            out["search"] = self.outcome.as_dict()
        return out


class CollectionHooks:
    """Ways into one insertion's collection for whoever watches it (e.g. a bag recorder).

    :func:`collect_insertion` calls them in this order: :meth:`wrap_plant`,
    :meth:`started`, :meth:`controller`, the search, then on success
    :meth:`succeeded` and :meth:`wrap_sampler` before the sampling, and
    :meth:`ended` last in every case.  This base class changes nothing: the
    plant is driven as it is and the search is :func:`collection_search`.
    """

    def wrap_plant(self, plant: Plant) -> Plant:
        """The plant the search drives: ``plant`` itself or a wrapper forwarding to it."""
        return plant

    def started(self, plant: Plant, source: dict[str, Any]) -> None:
        """Before the search, with the insertion's provenance (seeds, variation)."""

    def controller(self, card: Card, plant: Plant) -> Controller:
        """The search's controller (``plant`` is the real one: its nominal hole and ``l``)."""
        return collection_search(
            card, search_estimate(card, plant), plant.l, plant.board_height_range
        )

    def succeeded(
        self, plant: Plant, outcome: Outcome, label: FloatArray, extras: dict[str, FloatArray]
    ) -> None:
        """The search inserted; ``label`` is the position the samples are labelled from (the
        success position, centred when the card asks), ``extras`` the simulator's truth
        (evaluation only)."""

    def wrap_sampler(self, plant: Plant) -> Plant:
        """The plant the sampling drives, given the one the search drove."""
        return plant

    def ended(self, plant: Plant, result: InsertionRecord | FailedInsertion) -> None:
        """The insertion is over: its record, or why there is none."""


def collection_plant(card: Card, variation: Variation, seed: int, eye_in_hand: bool) -> Plant:
    """The plant an insertion is collected in: the fixed-camera cell, or with ``eye_in_hand``
    the coarse stage's (:class:`EyePlant`) with its TCP at the fixed-camera plant's start."""
    if not eye_in_hand:
        return Plant(card, variation, seed=seed)
    plant = EyePlant(card, variation, seed=seed)
    plant.reset(approach_position(card))
    return plant


def collect_insertion(
    card: Card,
    seed: int,
    index: int,
    samples: int,
    on_sample: Callable[[], None] | None = None,
    *,
    hooks: CollectionHooks | None = None,
    world: World | str = DEFAULT_WORLD,
    eye_in_hand: bool = False,
) -> InsertionRecord | FailedInsertion:
    """Collect insertion ``index`` of a build seeded ``seed`` (deterministic) in ``world``,
    in the eye-in-hand cell with ``eye_in_hand`` (:func:`collection_plant`).

    Returns the record, or why there is none: a failed spiral search, or a
    :class:`PlantError` of the simulation (e.g. a sample that did not settle).
    ``hooks`` let a caller wrap the plant and the controller and follow the
    insertion (:class:`CollectionHooks`; ``vsplant record`` logs a bag this way).
    The thread's GL context stays for the next insertion (:meth:`Plant.close`
    frees it).
    """
    hooks = CollectionHooks() if hooks is None else hooks
    s = insertion_seed(seed, index)
    variation = sample_variation(card, s, world)
    real = collection_plant(card, variation, s, eye_in_hand)
    plant = hooks.wrap_plant(real)
    source: dict[str, Any] = {
        "kind": "sim",
        "card": card.name,
        "card_fingerprint": card.fingerprint(),
        "build_seed": int(seed),
        "index": int(index),
        "seed": s,
        "world": variation.world.name,
        "variation": variation.to_dict(),
    }
    hooks.started(real, dict(source))
    search = hooks.controller(card, real)
    outcome = run_controller(plant, search, control_period=SEARCH_CONTROL_PERIOD, record=False)
    if not outcome.success or outcome.success_position is None:
        why = (
            "jammed"
            if outcome.info.get("jammed")
            else "timed out"
            if outcome.timed_out
            else ("not found within the search radius")
        )
        failed = FailedInsertion(index, f"spiral search failed: {why}", outcome)
        hooks.ended(real, failed)
        return failed
    extras: dict[str, NDArray[Any]] = {
        "true_hole": real.true_hole,
        "true_success_tcp": real.true_success_tcp,
    }
    try:
        success, centring = label_position(plant, card, outcome.success_position)
    except PlantError as exc:
        failed = FailedInsertion(index, f"centring failed: {exc}", outcome)
        hooks.ended(real, failed)
        return failed
    hooks.succeeded(real, outcome, success, extras)
    rng = np.random.default_rng(np.random.SeedSequence([s, 0xC011EC7]))
    occlusion = np.zeros((samples, card.cameras.count), dtype=np.float32)
    try:
        crops, offsets = sample_at_success(
            hooks.wrap_sampler(plant), card, success, rng, samples, on_sample, occlusion=occlusion
        )
    except PlantError as exc:
        failed = FailedInsertion(index, f"sampling failed: {exc}", outcome)
        hooks.ended(real, failed)
        return failed
    source["search"] = {
        **{k: v for k, v in outcome.info.items() if k != "phase"},
        "time": outcome.time.as_dict(),
        "tolerance": card.collection.search_tolerance,
        "radius": card.collection.search_radius,
        "hole_estimate": search_estimate(card, real).tolist(),
    }
    if centring is not None:
        source["centring"] = centring.as_dict()
    extras["occlusion"] = occlusion
    record = InsertionRecord(
        insertion_id=insertion_id(card, seed, index),
        crops=crops,
        offsets=offsets,
        success_tcp=success,
        attempts=outcome.attempts,
        source=source,
        extras=extras,
        outcome=outcome,
    )
    hooks.ended(real, record)
    return record


def with_resolution(card: Card, resolution: int | None) -> Card:
    """``card`` with its crop resolution ``r`` replaced (None keeps the card's)."""
    if resolution is None or resolution == card.cameras.resolution:
        return card
    if resolution < 8:
        raise SourceError(f"--resolution must be at least 8 pixels, got {resolution}")
    return dataclasses.replace(
        card, cameras=dataclasses.replace(card.cameras, resolution=int(resolution))
    )


def collect(
    card: Card,
    out: Path,
    *,
    insertions: int,
    samples: int,
    seed: int = 0,
    val: float | None = None,
    test: float | None = None,
    progress: bool = True,
    append: bool = False,
    world: World | str = DEFAULT_WORLD,
    eye_in_hand: bool = False,
) -> dict[str, Any]:
    """Build a dataset of ``insertions`` spiral-search insertions of ``card`` at ``out``,
    in ``world`` (default ``default``: the card's conditions), in the eye-in-hand cell with
    ``eye_in_hand`` (:func:`collection_plant`).

    A failed search is logged in the summary and another insertion is drawn in
    its place (at most :data:`MAX_TRIES_FACTOR` times the asked number).  The
    splits are set by insertion at the end (``val`` and ``test``: the validation
    and test fractions, default the card's; 0 for none; the test insertions
    are held out of training and selection and decide the deploy gate).
    ``append=True`` continues an existing sim dataset of the same card, settings and seed
    (e.g. after an interruption, or to grow it while a trainer reads it; a mismatch is
    :class:`SourceError` before anything changes, :func:`open_writer`): insertions
    already there count, and since every insertion is drawn from its own seed the result
    equals one uninterrupted build.  Too many failed insertions end the build with
    :class:`IncompleteBuildError`, the insertions written so far kept.  Returns a
    JSON-ready summary.
    """
    if insertions < 1 or samples < 1:
        raise SourceError(f"need at least 1 insertion and 1 sample, got {insertions}, {samples}")
    val_fraction = card.training.val_fraction if val is None else float(val)
    if not (0.0 <= val_fraction < 1.0):
        raise SourceError(f"--val must lie in [0, 1), got {val_fraction}")
    test_fraction = card.training.test_fraction if test is None else float(test)
    if not (0.0 <= test_fraction < 1.0):
        raise SourceError(f"--test must lie in [0, 1), got {test_fraction}")
    try:
        w = parse_world(world)
    except ConditionsError as exc:
        raise SourceError(f"--conditions: {exc}") from None
    writer = open_writer(
        out, card, w, seed, append, samples=samples, insertions=insertions,
        eye_in_hand=eye_in_hand,
    )  # fmt: skip
    existing = set(writer.insertion_ids)
    written: list[str] = []
    failed: list[dict[str, Any]] = []
    attempts: list[int] = []
    search_time = 0.0
    centring_time = 0.0
    began = time.perf_counter()
    try:
        with Progress(
            insertions * samples, f"sim {card.name}", enabled=progress, unit="samples"
        ) as bar:
            index = 0
            while len(written) < insertions:
                if index >= MAX_TRIES_FACTOR * insertions:
                    raise too_many_failures(card, out, failed, index, len(written))
                if insertion_id(card, seed, index) in existing:
                    written.append(insertion_id(card, seed, index))
                    bar.update(samples)
                    index += 1
                    continue
                done_before = bar.count
                result = collect_insertion(
                    card, seed, index, samples, on_sample=lambda: bar.update(1), world=w,
                    eye_in_hand=eye_in_hand,
                )  # fmt: skip
                if isinstance(result, InsertionRecord):
                    result.write(writer)
                    written.append(result.insertion_id)
                    attempts.append(result.attempts)
                    search_time += result.outcome.time.total
                    centring_time += result.source.get("centring", {}).get("sim_seconds", 0.0)
                    bar.update(0, insertions=len(written), attempts=result.attempts)
                else:
                    failed.append(result.as_dict())
                    bar.update(done_before - bar.count, failed=len(failed))
                index += 1
    finally:
        # also when interrupted or giving up: the committed insertions stay, split
        close_shared_renderers()
        splits = _set_splits(writer, written, val_fraction, test_fraction, seed)
        writer.close()
    return build_summary(
        card,
        out,
        seed,
        w,
        written,
        existing,
        samples,
        failed,
        attempts,
        search_time,
        centring_time,
        began,
        splits,
        eye_in_hand,
    )


def too_many_failures(
    card: Card, out: Path, failed: list[dict[str, Any]], drawn: int, written: int
) -> IncompleteBuildError:
    """The error of a build that drew :data:`MAX_TRIES_FACTOR` times the asked insertions
    and still lacks some: not resumable as it is (a resume draws the same insertions)."""
    reasons = sorted({f["reason"] for f in failed})
    return IncompleteBuildError(
        f"{len(failed)} of {drawn} insertions of {card.name} failed"
        f" ({'; '.join(reasons)[:300]}); only {written} written",
        out,
        resumable=False,
    )


def build_summary(
    card: Card,
    out: Path,
    seed: int,
    world: World,
    written: list[str],
    existing: set[str],
    samples: int,
    failed: list[dict[str, Any]],
    attempts: list[int],
    search_time: float,
    centring_time: float,
    began: float,
    splits: dict[str, list[str]],
    eye_in_hand: bool = False,
) -> dict[str, Any]:
    """The JSON-ready summary of a sim build (single-process or on Ray)."""
    wall = time.perf_counter() - began
    n_samples = len(written) * samples
    return {
        "source": "sim",
        "card": card.name,
        "out": str(out),
        "seed": int(seed),
        "insertions": len(written),
        "already_present": len(existing & set(written)),
        "samples": n_samples,
        "resolution": card.cameras.resolution,
        "cameras": card.cameras.count,
        "world": world.name,
        "eye_in_hand": eye_in_hand,
        "failed_searches": failed,
        "attempts": attempts,
        "mean_attempts": float(np.mean(attempts)) if attempts else None,
        "search_sim_seconds": search_time,
        "centring_sim_seconds": centring_time,
        "wall_seconds": wall,
        "samples_per_second": n_samples / wall if wall > 0 else None,
        "splits": {k: len(v) for k, v in splits.items()},
    }


def open_writer(
    out: Path,
    card: Card,
    world: World,
    seed: int,
    append: bool,
    *,
    samples: int | None = None,
    insertions: int | None = None,
    eye_in_hand: bool = False,
) -> DatasetWriter:
    """The writer of a sim build at ``out``: a new dataset (its ``info.json`` says the card's
    collection settings, the build seed and the world), or with ``append`` the existing one.

    An existing dataset is continued only if it is this build's: sim data of the same card
    file (its fingerprint), resolution, world, cell and seed, with ``samples`` per insertion and at
    most ``insertions`` of them; anything else is :class:`SourceError`, raised before the
    dataset is opened for writing (nothing of it changes).  ``append`` on a directory that
    is missing or empty starts a new dataset.
    """
    if append and out.is_dir() and any(out.iterdir()):
        _check_append(out, card, world, seed, samples, insertions, eye_in_hand)
        return DatasetWriter.open(out)
    info_plant = Plant(card, seed=0)
    info = info_plant.dataset_info(
        source="sim",
        extra={
            "resolution": card.cameras.resolution,
            "build_seed": int(seed),
            "offset_radius": card.collection.offset_radius,
            "offset_depth": card.collection.offset_depth,
            "search_tolerance": card.collection.search_tolerance,
            "search_radius": card.collection.search_radius,
            "world": world.to_dict(),
            "eye_in_hand": eye_in_hand,
        },
    )
    info_plant.close()
    return DatasetWriter.create(out, info)


def _check_append(
    out: Path,
    card: Card,
    world: World,
    seed: int,
    samples: int | None,
    insertions: int | None,
    eye_in_hand: bool,
) -> None:
    """Refuse to continue a dataset at ``out`` that another build made (read only)."""
    from vsdata import Dataset

    dataset = Dataset.open(out)
    info = dataset.info
    extra = info.extra if isinstance(info.extra, dict) else {}
    if info.source != "sim" or info.component != card.name:
        raise SourceError(
            f"{out}: holds {info.source} data of {info.component}, not sim data of {card.name}"
        )
    had = World.from_dict(extra.get("world"))  # a dataset from before the conditions: none
    if (had.strengths, had.extreme) != (world.strengths, world.extreme):
        raise SourceError(
            f"{out}: collected in world {had.name!r}, this build is in {world.name!r}"
        )
    had_eye = bool(extra.get("eye_in_hand", False))
    if had_eye != eye_in_hand:
        cells = {True: "the eye-in-hand cell", False: "the fixed-camera cell"}
        raise SourceError(
            f"{out}: collected in {cells[had_eye]}, this build collects in {cells[eye_in_hand]}"
            " (--eye-in-hand)"
        )
    if info.resolution != card.cameras.resolution:
        raise SourceError(
            f"{out}: crops of {info.resolution} px, this build makes {card.cameras.resolution} px"
        )
    if info.card_fingerprint is not None and info.card_fingerprint != card.fingerprint():
        raise SourceError(
            f"{out}: built from another version of card {card.name} (fingerprint"
            f" {info.card_fingerprint[:12]}, {card.path} has {card.fingerprint()[:12]})"
        )
    had_seed = extra.get("build_seed")
    if had_seed is not None and int(had_seed) != int(seed):
        raise SourceError(f"{out}: built with --seed {had_seed}, this build has --seed {seed}")
    per = dataset.samples_per_insertion()
    if samples is not None and per and set(per.values()) != {samples}:
        counts = ", ".join(str(n) for n in sorted(set(per.values())))
        raise SourceError(
            f"{out}: its insertions have {counts} samples each, this build makes {samples}"
        )
    if insertions is not None and len(per) > insertions:
        raise SourceError(
            f"{out}: holds {len(per)} insertions, more than the {insertions} asked for"
        )


def _set_splits(
    writer: DatasetWriter, ids: list[str], val: float, test: float, seed: int
) -> dict[str, list[str]]:
    """Split the written insertions by insertion (train / val / test), when there are enough.

    Too few for every split asked for (e.g. 2 insertions with val and test): none
    is stored, and a trainer reports the shortfall.
    """
    if val <= 0 or len(ids) < 2:
        return {}
    try:
        splits = split_by_insertion(ids, val=val, test=test, seed=seed)
    except SplitError:
        return {}
    writer.set_splits(splits)
    return splits
