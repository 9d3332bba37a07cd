"""The autonomous configuration loop of Fig. 2: collect, train concurrently, servo, watch for drift.

Spiral-only insertions feed the collector (each success labels the card's
samples around it, exactly as the ``sim`` source does); a trainer runs
concurrently in another process (``vszoo train --deploy``) on a snapshot of
the growing dataset; when its in-plane error on the test insertions (held out of
training and of the choice of epoch) passes the card's deploy gate the registry
promotes it to ``deployed`` and from the next
insertion on the cell servos with ``COMPONENT@deployed`` before the spiral
search.

While servoing, the retrospective residual ``r`` (success minus servoed
position, in the plane) of every servoed insertion feeds a one-sided CUSUM
(:class:`DriftMonitor`): ``S = max(0, S + r - k)`` with ``k = clearance/4``,
drift when ``S > h = clearance/2``.  A drift-free model's servo lands inside
the insertable region, the spiral inserts at its first node and ``r`` is
about 0; so two insertions beyond clearance/2 raise it, and one beyond
3/4 of the clearance (or a failed insertion) raises it at once.  Servoing is
then switched off and collection resumes until a retrained model passes
again.  Until then the damage is bounded: the spiral after the servo searches
only a disc of clearance/2 around the servoed position, then from the nominal
estimate, as a spiral-only insertion does
(:class:`~plant.cell.controllers.fallback.FallbackSpiral`).  The report's
:attr:`LoopReport.drift_events` give each detection's delay in servoed
insertions and the cell time it cost (:func:`drift_events`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from plant.cell.controllers import SpiralSearch
from plant.cell.controllers.fallback import FallbackSpiral
from plant.cell.controllers.servo import ServoThenSpiral, VisualServo
from plant.cell.loop import run_controller
from plant.cell.servo_model import ServoModel, load_servo
from plant.errors import ExperimentError, PlantError, ServoModelError, TrainerOutputError
from plant.sim.physics import Plant
from plant.sim.variation import Variation, sample_variation
from plant.workflows.cell_thread import CELL_NICENESS, CellThread
from plant.workflows.collect import (
    collection_plant,
    label_position,
    sample_at_success,
    search_estimate,
)
from vsdata import DatasetWriter
from vsdata.cards import Card
from vsdata.labels import in_plane_distance
from vsdata.types import FloatArray

CONFIGURE_SEED_BASE = 2_000_000
"""Plant variations of the loop are drawn from seeds at and above this."""


MIN_MAX_INSERTIONS = 40
"""The loop's default cap on a run's insertions is at least this."""


def default_max_insertions(card: Card, settings: ConfigureSettings) -> int:
    """The run's insertions when ``max_insertions`` is not set: enough for the card's own
    collection plus the servoed insertions to stop after, and at least
    :data:`MIN_MAX_INSERTIONS` (DSUB collects 50: a cap of 40 never reached it)."""
    return max(MIN_MAX_INSERTIONS, card.collection.insertions + settings.servo_insertions)


def default_min_insertions(card: Card) -> int:
    """The insertions before the first training when ``min_insertions`` is not set: the
    card's ``[collection] first_training``, else half its own collection, at least 3.  The
    paper trains after ten, half of the 20 most cards here collect; DSUB collects 50
    because its model generalises only from about 30 (``cards/DSUB.toml``), and a first
    training on ten of them (test 0.15-0.24 mm against its 0.1 mm gate) took the two cores
    for 200 s while the collection ran."""
    if card.collection.first_training is not None:
        return card.collection.first_training
    return max(3, math.ceil(card.collection.insertions / 2))


@dataclass(frozen=True)
class ConfigureSettings:
    """How the loop collects, when it trains, and what counts as drift."""

    max_insertions: int | None = None  # None: default_max_insertions(card, settings)
    min_insertions: int | None = None  # before the first training (None: default_min_insertions)
    retrain_every: int = 4  # new insertions needed before another training
    servo_insertions: int = 10  # stop after this many servoed insertions (0: run to max)
    max_collected: int | None = None  # stop collecting after this many insertions, then wait
    samples: int | None = None  # per insertion (None: the card's)
    seed: int = 0
    # drift: CUSUM of the retrospective residual, allowance and alarm level as fractions of
    # the card's clearance (see DriftMonitor)
    drift_allowance: float = 0.25
    drift_level: float = 0.5
    # the spiral after the servo searches this fraction of the clearance around the servoed
    # position, then from the nominal estimate (None: around the servoed position only)
    trust_radius: float | None = 0.5
    drift_at: int | None = None  # inject a change of the cell from the run's insertion N on
    drift_kind: str = "camera"  # "camera": camera 0 knocked by 3 mm; "lighting": gain x 0.3
    train_args: tuple[str, ...] = ()  # extra arguments of `vszoo train`
    world: str = "default"  # the cell's conditions (plant.sim.conditions): none, default, all
    # the simulated cell runs at this CPU niceness (CellThread), the trainer at the caller's:
    # a real cell's robot does not share the trainer's cores (0: equal shares)
    cell_niceness: int = CELL_NICENESS
    eye_in_hand: bool = False  # the coarse stage's cell (plant.workflows.collect.collection_plant)


@dataclass
class LoopEvent:
    """Something the loop decided, with the insertion and times it happened at."""

    insertion: int
    kind: str  # "train", "gate-failed", "servo-on", "drift", "train-error"
    message: str
    cell_time: float  # simulated seconds of the cell so far
    wall_time: float  # seconds since the loop started

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return dataclasses.asdict(self)


class DriftMonitor:
    """One-sided CUSUM of the retrospective residual of the servoed insertions.

    ``S_n = max(0, S_{n-1} + r_n - k)``; drift when ``S_n > h``.  ``r`` is the
    in-plane distance from the servoed position to where the spiral inserted
    (mm); a failed insertion counts as ``k + 2h`` (drift at once).

    Why this statistic: a drift-free model's servo lands within the insertable
    region (LED/1: true residual 0.03 mm RMS against clearance/2 = 0.15 mm), so
    the spiral inserts at its first node and ``r`` is 0 but for the encoders'
    micrometres (LED/1: 100 of 100 drift-free servoed insertions, bench/drift.json).
    ``k`` = clearance/4 lies half-way between that 0 and the clearance/2 to
    detect, and ``h`` = clearance/2: two residuals beyond clearance/2 sum past
    ``h``, one beyond ``k + h`` = 3/4 of the clearance raises it at once, and
    every first-attempt insertion drains ``k``.  A miss by one spiral ring
    (``r`` = one grid step, 0.087 mm at the 0.1 mm tolerance) adds only
    0.012 mm for LED: it takes 13 of them in a row, a bias of the servo, to
    raise it.  Even at the deploy gate (in-plane RMSE s = clearance/4) a Rayleigh
    residual passes clearance/2 with probability exp(-4) = 1.8 %, and ``r`` is
    below the true residual by about the insertable radius; two such in a row
    are needed (about 3e-4 per insertion) where a 1-of-1 threshold would alarm
    about once in 55 insertions.
    """

    def __init__(self, allowance_mm: float, level_mm: float) -> None:
        if not (allowance_mm > 0 and level_mm > 0):
            raise ExperimentError(
                f"drift allowance and level must be > 0, got {allowance_mm!r}, {level_mm!r}"
            )
        self.allowance_mm = float(allowance_mm)
        self.level_mm = float(level_mm)
        self.statistic = 0.0
        self.onset: int | None = None  # first insertion of the current excursion above 0

    @classmethod
    def for_card(cls, card: Card, allowance: float, level: float) -> DriftMonitor:
        """Allowance and level as fractions of the card's clearance."""
        return cls(allowance * card.clearance * 1e3, level * card.clearance * 1e3)

    def update(self, insertion: int, residual_mm: float | None) -> bool:
        """Add one servoed insertion's residual (None: it failed); True when drift is detected."""
        failed = self.allowance_mm + 2 * self.level_mm
        r = failed if residual_mm is None else float(residual_mm)
        before = self.statistic
        self.statistic = max(0.0, before + r - self.allowance_mm)
        if self.statistic == 0.0:
            self.onset = None
        elif before == 0.0:
            self.onset = insertion
        return self.statistic > self.level_mm

    def reset(self) -> None:
        """Start afresh (a new model, or after a detection)."""
        self.statistic = 0.0
        self.onset = None


@dataclass(frozen=True)
class DriftEvent:
    """One detected drift: when it began, when it was detected, and what it cost.

    ``onset`` is the first insertion with the injected drift on (``--drift-at``)
    where the loop injected it, else the CUSUM's own estimate (where its last
    excursion above 0 began); the servo may have been switched on later, then
    the onset is the switch.  ``servoed`` counts the servoed insertions from
    the onset to the detection, both included (the detection delay).
    ``time_lost_s`` is their cell time beyond ``reference_s`` each, the median
    time of a normal servoed insertion (``reference`` says which insertions
    it is the median of).
    """

    onset: int
    onset_source: str  # "injected" or "estimated"
    detected_at: int
    servoed: int
    time_s: float  # cell time of the servoed insertions from onset to detection
    reference_s: float | None  # a normal servoed insertion's time (None: none in the run)
    time_lost_s: float | None  # time_s - servoed x reference_s
    spiral_reference_s: float | None  # the run's median spiral-only insertion
    over_spiral_s: float | None  # time_s - servoed x spiral_reference_s

    def against(self, reference_s: float) -> DriftEvent:
        """The same event with the time lost against another normal servoed insertion time
        (e.g. the median of a drift-free run)."""
        return dataclasses.replace(
            self, reference_s=reference_s, time_lost_s=self.time_s - self.servoed * reference_s
        )

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class DriftDetection:
    """Where the loop detected a drift and where it puts the onset (see :class:`DriftEvent`)."""

    onset: int
    onset_source: str
    detected_at: int


def drift_events(
    insertions: list[dict[str, Any]], detections: list[DriftDetection]
) -> list[DriftEvent]:
    """The :class:`DriftEvent` of each detection, timed from the loop's insertion records.

    A normal servoed insertion is one that inserted and lies in no event's span
    from onset to detection; ``reference_s`` is the median of their times.
    ``spiral_reference_s`` is the median time of the run's spiral-only insertions:
    ``over_spiral_s`` is what the servoed insertions of the event cost beyond
    having switched the servo off at the onset.
    """
    spans = [(d.onset, d.detected_at) for d in detections]

    def in_event(index: int) -> bool:
        return any(a <= index <= b for a, b in spans)

    normal = [
        r["time"]["total"]
        for r in insertions
        if r["servo"] and r["success"] and not in_event(r["index"])
    ]
    plain = [r["time"]["total"] for r in insertions if not r["servo"] and r["success"]]
    ref = float(np.median(normal)) if normal else None
    spiral = float(np.median(plain)) if plain else None
    out = []
    for d in detections:
        rows = [r for r in insertions if r["servo"] and d.onset <= r["index"] <= d.detected_at]
        total = float(sum(r["time"]["total"] for r in rows))
        n = len(rows)
        out.append(
            DriftEvent(
                onset=d.onset,
                onset_source=d.onset_source,
                detected_at=d.detected_at,
                servoed=n,
                time_s=total,
                reference_s=ref,
                time_lost_s=None if ref is None else total - n * ref,
                spiral_reference_s=spiral,
                over_spiral_s=None if spiral is None else total - n * spiral,
            )
        )
    return out


@dataclass
class LoopReport:
    """The loop's insertions and decisions."""

    insertions: list[dict[str, Any]] = field(default_factory=list)
    events: list[LoopEvent] = field(default_factory=list)
    servo_switched_on_at: int | None = None
    deployed: str | None = None
    drift_events: list[DriftEvent] = field(default_factory=list)
    cell_niceness: int | None = None  # the CPU niceness the cell ran at (CellThread)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            "insertions": self.insertions,
            "events": [e.as_dict() for e in self.events],
            "servo_switched_on_at": self.servo_switched_on_at,
            "deployed": self.deployed,
            "drift_events": [e.as_dict() for e in self.drift_events],
            "cell_niceness": self.cell_niceness,
        }


@dataclass(frozen=True)
class TrainingOutcome:
    """What one ``vszoo train --deploy --json`` run reported, parsed and checked once.

    ``exit_code`` 0: the new version passed the gate and is deployed; 1 with a
    summary: it failed the gate; anything else (or 1 with no summary, a crash):
    the training failed, and ``ref`` and the figures are None.
    """

    exit_code: int
    ref: str | None  # the version published, e.g. "LED/2"
    val_rmse_mm: float | None  # in-plane RMSE on the validation (selection) insertions
    test_rmse_mm: float | None  # on the test insertions, where the trainer reports one
    gate_threshold_mm: float | None
    passes_gate: bool | None
    stderr_tail: str  # the last line the trainer wrote on stderr

    @property
    def kind(self) -> str:
        """``"deployed"``, ``"gate-failed"`` or ``"error"``."""
        if self.ref is None:
            return "error"
        return "deployed" if self.exit_code == 0 else "gate-failed"

    @classmethod
    def parse(cls, exit_code: int, stdout: str, stderr: str) -> TrainingOutcome:
        """Read the trainer's exit code, JSON summary (stdout) and stderr.

        Raises :class:`TrainerOutputError` naming what is wrong when the exit code
        says a summary was printed (0, or 1 with output) but it is not JSON, or
        lacks ``published.ref`` or a numeric ``metrics.val_rmse_mm``, or contradicts
        the exit code.
        """
        lines = stderr.strip().splitlines()
        tail = lines[-1] if lines else ""
        if exit_code not in (0, 1) or (exit_code == 1 and not stdout.strip()):
            return cls(exit_code, None, None, None, None, None, tail)
        where = f"vszoo train (exit {exit_code})"
        try:
            summary = json.loads(stdout)
        except json.JSONDecodeError as exc:
            raise TrainerOutputError(
                f"{where} printed no JSON summary ({exc}); stdout begins {stdout[:60]!r}"
            ) from None
        if not isinstance(summary, dict):
            raise TrainerOutputError(f"{where}: the summary is a {type(summary).__name__}")
        published, metrics = summary.get("published"), summary.get("metrics")
        if not isinstance(published, dict) or not isinstance(metrics, dict):
            raise TrainerOutputError(f"{where}: the summary lacks 'published' or 'metrics'")
        ref = published.get("ref")
        if not isinstance(ref, str) or not ref:
            raise TrainerOutputError(f"{where}: 'published.ref' is {ref!r}, not a reference")
        val = _number(metrics, "val_rmse_mm", where, required=True)
        passes = metrics.get("passes_gate")
        if passes is not None and not isinstance(passes, bool):
            raise TrainerOutputError(f"{where}: 'metrics.passes_gate' is {passes!r}")
        if passes is not None and passes != (exit_code == 0):
            raise TrainerOutputError(
                f"{where}: the exit code and 'metrics.passes_gate' = {passes} disagree"
            )
        return cls(
            exit_code,
            ref,
            val,
            _number(metrics, "test_rmse_mm", where),
            _number(metrics, "gate_threshold_mm", where),
            passes,
            tail,
        )


def _number(record: dict[str, Any], key: str, where: str, required: bool = False) -> float | None:
    value = record.get(key)
    if value is None and not required:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
        raise TrainerOutputError(f"{where}: 'metrics.{key}' is {value!r}, not a number")
    return float(value)


def trainer_argv(card: Card, data: Path, registry: Path, extra: tuple[str, ...]) -> list[str]:
    """The ``vszoo`` arguments of one training of the loop."""
    return [
        "train",
        "--data",
        str(data),
        "--card",
        str(card.path),
        "--registry",
        str(registry),
        "--deploy",
        "--json",
        "--quiet",
        # the leaky-split contrast is a second training: a report, not a decision
        "--no-leaky-contrast",
        *extra,
    ]


class _Trainer:
    """One ``vszoo train --deploy`` process at a time, polled without blocking the cell."""

    def __init__(self, card: Card, data: Path, registry: Path, extra: tuple[str, ...]) -> None:
        self.card, self.data, self.registry, self.extra = card, data, registry, extra
        self.process: subprocess.Popen[str] | None = None
        self.trained_on = 0

    def start(self, insertions: int) -> None:
        from vsdata.fleet import trainer_env

        cmd = [
            sys.executable,
            "-m",
            "models.cli",
            *trainer_argv(self.card, self.data, self.registry, self.extra),
        ]
        # its threads and OpenMP's wait policy set before torch loads (vsdata.fleet)
        self.process = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=trainer_env(self.card.training.cpus),
        )
        self.trained_on = insertions

    @property
    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def reap(self, wait: bool = False) -> TrainingOutcome | None:
        """The outcome of a finished training (waiting for it with ``wait``), else None.

        Raises :class:`TrainerOutputError` when the trainer exited 0 or 1 (deployed, or
        failed the gate) without the JSON summary it prints.
        """
        if self.process is None or (not wait and self.process.poll() is None):
            return None
        out, err = self.process.communicate()
        code = self.process.returncode
        self.process = None
        return TrainingOutcome.parse(code, out, err)

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            self.process.wait(timeout=30)
        self.process = None


def drifted_variation(variation: Variation, kind: str) -> Variation:
    """``variation`` with a change of the cell that the deployed model has not seen:
    ``"camera"``, camera 0 knocked 3 mm sideways and 1 mm down; ``"lighting"``, the
    light gain x 0.3."""
    if kind == "lighting":
        return dataclasses.replace(variation, light_gain=variation.light_gain * 0.3)
    if kind == "camera":
        errors = list(variation.camera_position_errors)
        dx, dy, dz = errors[0]
        errors[0] = (dx + 3e-3, dy, dz - 1e-3)
        return dataclasses.replace(variation, camera_position_errors=tuple(errors))
    raise ExperimentError(f"unknown drift kind {kind!r} (known: camera, lighting)")


def configure(
    card: Card,
    registry: Path,
    data: Path,
    settings: ConfigureSettings,
    log: Callable[[str], None],
    make_trainer: Callable[[Card, Path, Path, tuple[str, ...]], Any] | None = None,
) -> LoopReport:
    """Run the loop until enough servoed insertions (or ``max_insertions``) are done.

    ``make_trainer`` builds the trainer instead of a ``vszoo train`` child process (the
    fleet's Ray task, :class:`plant.fleet.configure.RayTrainer`)."""
    min_insertions = (
        default_min_insertions(card) if settings.min_insertions is None else settings.min_insertions
    )
    if min_insertions < 3:
        raise ExperimentError("min_insertions must be >= 3 (the split needs train, val and test)")
    writer = DatasetWriter.open(data) if (data / "info.json").exists() else None
    trainer = (
        _Trainer(card, data, registry, settings.train_args)
        if make_trainer is None
        else make_trainer(card, data, registry, settings.train_args)
    )
    report = LoopReport()
    began = time.monotonic()
    cell_time = 0.0
    collected = len(writer.insertion_ids) if writer is not None else 0
    monitor = DriftMonitor.for_card(card, settings.drift_allowance, settings.drift_level)
    detections: list[DriftDetection] = []
    servoed = 0
    samples = settings.samples or card.collection.samples

    def event(i: int, kind: str, message: str) -> None:
        report.events.append(LoopEvent(i, kind, message, cell_time, time.monotonic() - began))
        wall = time.monotonic() - began
        log(f"[insertion {i}, cell {cell_time:.1f} s, wall {wall:.0f} s] {message}")

    servo = _already_deployed(card, registry)
    first = _next_index(writer, card)
    servo_since = first  # the insertion the present model began servoing at
    if servo is not None:
        report.servo_switched_on_at = 0
        # the data there is is the deployed model's: a retraining waits for new insertions
        trainer.trained_on = collected
        event(0, "servo-on", f"{servo.ref} is already deployed: servoing from the start")
    end = first + (
        settings.max_insertions
        if settings.max_insertions is not None
        else default_max_insertions(card, settings)
    )
    # --drift-at counts the run's insertions: the change is on from insertion first + N
    drift_from = end if settings.drift_at is None else first + settings.drift_at
    cell = CellThread(settings.cell_niceness)
    report.cell_niceness = cell.niceness
    try:
        for i in range(first, end):
            finished = trainer.reap()
            full = settings.max_collected is not None and collected >= settings.max_collected
            if finished is None and full and servo is None and trainer.process is not None:
                log(f"{collected} insertions collected, the most asked for: waiting for training")
                finished = trainer.reap(wait=True)
            if finished is not None:
                servo = _after_training(finished, card, registry, report, event, i, servo)
                if servo is not None and report.servo_switched_on_at is None:
                    report.servo_switched_on_at = i
                    servo_since = i
                    monitor.reset()
            seed = CONFIGURE_SEED_BASE + settings.seed * 100_000 + i
            variation = sample_variation(card, seed, settings.world)
            drifted = i >= drift_from
            if drifted:
                variation = drifted_variation(variation, settings.drift_kind)
            record, writer, centring_time, failure = cell.run(
                functools.partial(
                    _insertion_in_cell, card, settings, data, writer, servo, variation, seed,
                    samples, i, collect=servo is None and not full,
                )
            )  # fmt: skip
            cell_time += record["time"]["total"]
            if failure is not None:  # nothing written for this insertion
                event(i, "collect-failed", f"no samples from this insertion: {failure}")
            elif centring_time is not None:
                cell_time += centring_time
                collected += 1
            record.update(
                {
                    "index": i,
                    "run_insertion": i - first,
                    "seed": seed,
                    "servo": servo is not None,
                    "drifted": drifted,
                }
            )
            report.insertions.append(record)
            if servo is not None:
                servoed += 1
                residual = record["retrospective_residual_mm"] if record["success"] else None
                alarm = monitor.update(i, residual)
                record["drift_statistic_mm"] = monitor.statistic
                if alarm:
                    # the injected change (or the switch-on, if later), else the CUSUM's estimate
                    onset = max(drift_from, servo_since) if drifted else monitor.onset or i
                    source = "injected" if drifted else "estimated"
                    detections.append(DriftDetection(onset, source, i))
                    shown = "failed" if residual is None else f"{residual:.3f} mm"
                    event(
                        i,
                        "drift",
                        f"drift: CUSUM of the retrospective residual {monitor.statistic:.3f} mm"
                        f" > {monitor.level_mm:.3f} mm (this insertion {shown}, allowance"
                        f" {monitor.allowance_mm:.3f} mm) after {i - onset + 1} servoed"
                        f" insertion(s) since {onset} ({source}); servoing off, collecting again",
                    )
                    servo = None
                    monitor.reset()
                    report.servo_switched_on_at = None
                    # the insertions before the drift are not what a retraining needs
                    trainer.trained_on = max(trainer.trained_on, collected)
                if settings.servo_insertions and servoed >= settings.servo_insertions:
                    break
            full = settings.max_collected is not None and collected >= settings.max_collected
            needed = min_insertions if trainer.trained_on == 0 else settings.retrain_every
            if servo is None and trainer.process is None:  # never start over an unread result
                if collected >= min_insertions and collected - trainer.trained_on >= needed:
                    trainer.start(collected)
                    event(i, "train", f"training started on {collected} insertions")
                elif full:
                    log("no model serves, none is training and no more data is collected: stopping")
                    break
        else:
            # the run's insertions are done: wait for the running training, then, as within
            # the run, train once more if enough was collected after it
            while servo is None:
                if trainer.process is None:
                    first_training = trainer.trained_on == 0
                    needed = min_insertions if first_training else settings.retrain_every
                    if collected - trainer.trained_on < needed:
                        break
                    trainer.start(collected)
                    event(end, "train", f"training started on {collected} insertions (the last)")
                log("waiting for the running training to finish")
                finished = trainer.reap(wait=True)
                if finished is None:
                    break
                servo = _after_training(finished, card, registry, report, event, end, servo)
                if servo is not None:
                    report.servo_switched_on_at = end
    finally:
        trainer.stop()
        cell.close()
    if servo is not None:
        report.deployed = servo.ref
    report.drift_events = drift_events(report.insertions, detections)
    return report


def _already_deployed(card: Card, registry: Path) -> ServoModel | None:
    try:
        return load_servo(f"{card.name}@deployed", registry)
    except ServoModelError:
        return None


def _insertion_id(card: Card, index: int) -> str:
    return f"{card.name}-cfg-{index:05d}"


def _next_index(writer: DatasetWriter | None, card: Card) -> int:
    """The first loop index whose insertion id is free, so a rerun grows the dataset."""
    if writer is None:
        return 0
    prefix = f"{card.name}-cfg-"
    used = [int(i[len(prefix) :]) for i in writer.insertion_ids if i.startswith(prefix)]
    return max(used, default=-1) + 1


def _after_training(
    finished: TrainingOutcome,
    card: Card,
    registry: Path,
    report: LoopReport,
    event: Callable[[int, str, str], None],
    i: int,
    servo: ServoModel | None,
) -> ServoModel | None:
    ref, err, code = finished.ref, finished.stderr_tail, finished.exit_code
    test = finished.test_rmse_mm
    shown = f"{finished.val_rmse_mm:.4f} mm" if finished.val_rmse_mm is not None else "?"
    shown += f", test {test:.4f} mm" if test is not None else ", test n/a (no test split)"
    gate = card.gate_threshold * 1e3
    if finished.kind == "deployed":
        loaded = load_servo(f"{card.name}@deployed", registry)
        event(
            i,
            "servo-on",
            f"{loaded.ref} passed the gate (val in-plane RMSE {shown}; the test figure is"
            f" below {gate:.4f} mm): servoing switched on",
        )
        return loaded
    if finished.kind == "gate-failed":
        event(
            i,
            "gate-failed",
            f"{ref or 'the new model'} failed the gate (val {shown}; the test figure must be"
            f" below {gate:.4f} mm): collecting more",
        )
        return servo
    event(i, "train-error", f"training failed (exit {code}): {err}")
    return servo


def _insertion_in_cell(
    card: Card,
    settings: ConfigureSettings,
    data: Path,
    writer: DatasetWriter | None,
    servo: ServoModel | None,
    variation: Variation,
    seed: int,
    samples: int,
    index: int,
    collect: bool,
) -> tuple[dict[str, Any], DatasetWriter | None, float | None, PlantError | None]:
    """One insertion of the loop, in the cell's thread: its record, the dataset's writer,
    the centring time of an insertion collected into ``data`` (None: none collected), and
    the error that kept a successful insertion's samples out (nothing written for it)."""
    plant = collection_plant(card, variation, seed, settings.eye_in_hand)
    try:
        record = _one_insertion(card, plant, servo, _trust_radius(card, settings))
        if not (collect and record["success"]):
            return record, writer, None, None
        try:
            writer, centring_time = _collect(
                card, plant, data, writer, record, seed, samples, index, settings.eye_in_hand
            )
        except PlantError as exc:
            return record, writer, None, exc
        return record, writer, centring_time, None
    finally:
        plant.close()


def _one_insertion(
    card: Card, plant: Plant, servo: ServoModel | None, trust_radius: float | None = None
) -> dict[str, Any]:
    """One insertion: spiral-only without ``servo``, else servo then spiral; with a
    ``trust_radius`` (m) the spiral after the servo falls back to the nominal estimate."""
    l = plant.l  # noqa: E741
    hole = plant.nominal_hole
    start = plant.tcp_position
    searches: list[SpiralSearch] = []

    def make_spiral(centre: FloatArray) -> SpiralSearch:
        search = (
            SpiralSearch.from_card(card, centre, l, height_range=plant.board_height_range)
            if servo is None or trust_radius is None
            else FallbackSpiral.for_card(
                card, centre, search_estimate(card, plant), trust_radius, l
            )
        )
        searches.append(search)
        return search

    controller: SpiralSearch | ServoThenSpiral
    if servo is None:  # a collecting insertion: the search centred as the sim source does
        controller = make_spiral(search_estimate(card, plant))
    else:
        controller = ServoThenSpiral(
            VisualServo.from_regressor(
                servo.regressor, servo.geometry, card, l=l, contact_plane=hole
            ),
            make_spiral,
        )
    outcome = run_controller(plant, controller, start=start, record=False)
    found = outcome.success_position
    servo_info = outcome.info.get("servo")
    servoed = None if servo_info is None else np.asarray(servo_info["servoed_position"])
    truth = plant.true_success_tcp
    return {
        "success": outcome.success,
        "attempts": outcome.attempts,
        "success_position": None if found is None else found.tolist(),
        "time": outcome.time.as_dict(),
        "retrospective_residual_mm": None
        if servoed is None or found is None
        else in_plane_distance(found - servoed, l) * 1e3,
        "true_residual_mm": None
        if servoed is None
        else in_plane_distance(truth - servoed, l) * 1e3,
        "fell_back": servoed is not None
        and any(isinstance(x, FallbackSpiral) and x.fell_back() for x in searches),
    }


def _trust_radius(card: Card, settings: ConfigureSettings) -> float | None:
    return None if settings.trust_radius is None else settings.trust_radius * card.clearance


def _collect(
    card: Card,
    plant: Plant,
    data: Path,
    writer: DatasetWriter | None,
    record: dict[str, Any],
    seed: int,
    samples: int,
    index: int,
    eye_in_hand: bool = False,
) -> tuple[DatasetWriter, float]:
    """Label and sample a collecting insertion into ``data``; returns the writer and the
    simulated time the centring probes took (the cell's time, like the search's)."""
    success, centring = label_position(plant, card, np.asarray(record["success_position"]))
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xC011EC7]))
    occlusion = np.zeros((samples, card.cameras.count), dtype=np.float32)
    crops, offsets = sample_at_success(plant, card, success, rng, samples, occlusion=occlusion)
    if writer is None:
        extra = {"world": plant.world.to_dict(), "eye_in_hand": eye_in_hand}
        writer = DatasetWriter.create(data, plant.dataset_info(source="configure", extra=extra))
    source: dict[str, Any] = {"kind": "configure", "seed": seed, "search": {"time": record["time"]}}
    source["world"] = plant.world.name
    if centring is not None:
        source["centring"] = centring.as_dict()
    writer.add_insertion(
        _insertion_id(card, index),
        crops=crops,
        offsets=offsets,
        success_tcp=success,
        attempts=int(record["attempts"]),
        source=source,
        extras={
            "true_hole": plant.true_hole,
            "true_success_tcp": plant.true_success_tcp,
            "occlusion": occlusion,
        },
    )
    return writer, 0.0 if centring is None else centring.sim_seconds
