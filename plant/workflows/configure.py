"""The autonomous configuration loop of Fig. 2: collect, train concurrently, servo, watch for drift.

Spiral-only insertions feed the collector (each success labels the card's
samples around it, exactly as the ``sim`` source does); a trainer runs
concurrently in another process (``vszoo train --deploy``) on a snapshot of
the growing dataset; when its validation in-plane error passes the card's
deploy gate the registry promotes it to ``deployed`` and from the next
insertion on the cell servos with ``COMPONENT@deployed`` before the spiral
search.  While servoing, the retrospective residual (success minus servoed
position) and the spiral attempts are monitored: a sustained rise — the
median of the last ``drift_window`` servoed insertions above
``drift_factor`` x the gate threshold — is reported as drift, servoing is
switched off and collection resumes until a retrained model passes again.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from plant.cell.controllers import SpiralSearch
from plant.cell.controllers.servo import ServoThenSpiral, VisualServo
from plant.cell.loop import run_controller
from plant.cell.servo_model import ServoModel, load_servo
from plant.errors import ExperimentError, PlantError, ServoModelError
from plant.sim.physics import Plant
from plant.sim.variation import Variation, sample_variation
from plant.workflows.collect import label_position, sample_at_success, search_estimate
from vsdata import DatasetWriter
from vsdata.cards import Card
from vsdata.labels import in_plane_distance
from vsdata.types import FloatArray

CONFIGURE_SEED_BASE = 2_000_000
"""Plant variations of the loop are drawn from seeds at and above this."""


@dataclass(frozen=True)
class ConfigureSettings:
    """How the loop collects, when it trains, and what counts as drift."""

    max_insertions: int = 40
    min_insertions: int = 10  # the paper's ten insertions before the first training
    retrain_every: int = 4  # new insertions needed before another training
    servo_insertions: int = 10  # stop after this many servoed insertions (0: run to max)
    max_collected: int | None = None  # stop collecting after this many insertions, then wait
    samples: int | None = None  # per insertion (None: the card's)
    seed: int = 0
    drift_window: int = 5
    drift_factor: float = 2.0
    drift_at: int | None = None  # inject a change of the cell from this insertion on
    drift_kind: str = "camera"  # "camera": camera 0 knocked by 3 mm; "lighting": gain x 0.3
    train_args: tuple[str, ...] = ()  # extra arguments of `vszoo train`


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


@dataclass
class LoopReport:
    """The loop's insertions and decisions."""

    insertions: list[dict[str, Any]] = field(default_factory=list)
    events: list[LoopEvent] = field(default_factory=list)
    servo_switched_on_at: int | None = None
    deployed: str | None = None

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            "insertions": self.insertions,
            "events": [e.as_dict() for e in self.events],
            "servo_switched_on_at": self.servo_switched_on_at,
            "deployed": self.deployed,
        }


class _Trainer:
    """One ``vszoo train --deploy`` process at a time, polled without blocking the cell."""

    def __init__(self, card: Card, data: Path, registry: Path, extra: tuple[str, ...]) -> None:
        self.card, self.data, self.registry, self.extra = card, data, registry, extra
        self.process: subprocess.Popen[str] | None = None
        self.trained_on = 0

    def start(self, insertions: int) -> None:
        cmd = [
            sys.executable,
            "-m",
            "models.cli",
            "train",
            "--data",
            str(self.data),
            "--card",
            str(self.card.path),
            "--registry",
            str(self.registry),
            "--deploy",
            "--json",
            "--quiet",
            # the leaky-split contrast is a second training: a report, not a decision
            "--no-leaky-contrast",
            *self.extra,
        ]
        self.process = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        self.trained_on = insertions

    @property
    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def collect(self, wait: bool = False) -> tuple[int, dict[str, Any], str] | None:
        """``(exit code, JSON summary, stderr tail)`` of a finished run, else None."""
        if self.process is None or (not wait and self.process.poll() is None):
            return None
        out, err = self.process.communicate()
        code = self.process.returncode
        self.process = None
        try:
            summary = json.loads(out) if out.strip() else {}
        except json.JSONDecodeError:
            summary = {}
        return code, summary, err.strip().splitlines()[-1] if err.strip() else ""

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            self.process.wait(timeout=30)
        self.process = None


def _drifted(variation: Variation, kind: str) -> Variation:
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
) -> LoopReport:
    """Run the loop until enough servoed insertions (or ``max_insertions``) are done."""
    if settings.min_insertions < 3:
        raise ExperimentError("min_insertions must be >= 3 (the split needs train and val)")
    writer = DatasetWriter.open(data) if (data / "info.json").exists() else None
    trainer = _Trainer(card, data, registry, settings.train_args)
    report = LoopReport()
    began = time.monotonic()
    cell_time = 0.0
    collected = len(writer.insertion_ids) if writer is not None else 0
    residuals: list[float] = []
    servoed = 0
    samples = settings.samples or card.collection.samples

    def event(i: int, kind: str, message: str) -> None:
        report.events.append(LoopEvent(i, kind, message, cell_time, time.monotonic() - began))
        wall = time.monotonic() - began
        log(f"[insertion {i}, cell {cell_time:.1f} s, wall {wall:.0f} s] {message}")

    servo = _already_deployed(card, registry)
    if servo is not None:
        report.servo_switched_on_at = 0
        event(0, "servo-on", f"{servo.ref} is already deployed: servoing from the start")
    first = _next_index(writer, card)
    end = first + settings.max_insertions
    try:
        for i in range(first, end):
            finished = trainer.collect()
            full = settings.max_collected is not None and collected >= settings.max_collected
            if finished is None and full and servo is None and trainer.process is not None:
                log(f"{collected} insertions collected, the most asked for: waiting for training")
                finished = trainer.collect(wait=True)
            if finished is not None:
                servo = _after_training(finished, card, registry, report, event, i, servo)
                if servo is not None and report.servo_switched_on_at is None:
                    report.servo_switched_on_at = i
                    residuals.clear()
            seed = CONFIGURE_SEED_BASE + settings.seed * 100_000 + i
            variation = sample_variation(card, seed)
            if settings.drift_at is not None and i >= settings.drift_at:
                variation = _drifted(variation, settings.drift_kind)
            plant = Plant(card, variation, seed=seed)
            try:
                record = _one_insertion(card, plant, servo)
                cell_time += record["time"]["total"]
                if servo is None and record["success"] and not full:
                    try:
                        writer, centring_time = _collect(
                            card, plant, data, writer, record, seed, samples, i
                        )
                    except PlantError as exc:  # nothing written for this insertion
                        event(i, "collect-failed", f"no samples from this insertion: {exc}")
                    else:
                        cell_time += centring_time
                        collected += 1
            finally:
                plant.close()
            record.update({"index": i, "seed": seed, "servo": servo is not None})
            report.insertions.append(record)
            if servo is not None:
                servoed += 1
                residuals.append(record["retrospective_residual_mm"] or 0.0)
                window = residuals[-settings.drift_window :]
                limit = settings.drift_factor * card.gate_threshold * 1e3
                if len(window) == settings.drift_window and float(np.median(window)) > limit:
                    event(
                        i,
                        "drift",
                        f"drift: median retrospective residual {np.median(window):.3f} mm over the"
                        f" last {len(window)} servoed insertions exceeds {limit:.3f} mm"
                        f" ({settings.drift_factor:g} x the gate); servoing off, collecting again",
                    )
                    servo = None
                    residuals.clear()
                    report.servo_switched_on_at = None
                if settings.servo_insertions and servoed >= settings.servo_insertions:
                    break
            full = settings.max_collected is not None and collected >= settings.max_collected
            needed = settings.min_insertions if trainer.trained_on == 0 else settings.retrain_every
            if servo is None and trainer.process is None:  # never start over an unread result
                if (
                    collected >= settings.min_insertions
                    and collected - trainer.trained_on >= needed
                ):
                    trainer.start(collected)
                    event(i, "train", f"training started on {collected} insertions")
                elif full:
                    log("no model passed the gate and no more data is collected: stopping")
                    break
        else:
            if trainer.process is not None and servo is None:
                log("waiting for the running training to finish")
                finished = trainer.collect(wait=True)
                if finished is not None:
                    servo = _after_training(finished, card, registry, report, event, end, servo)
                    if servo is not None:
                        report.servo_switched_on_at = end
    finally:
        trainer.stop()
    if servo is not None:
        report.deployed = servo.ref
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
    finished: tuple[int, dict[str, Any], str],
    card: Card,
    registry: Path,
    report: LoopReport,
    event: Callable[[int, str, str], None],
    i: int,
    servo: ServoModel | None,
) -> ServoModel | None:
    code, summary, err = finished
    ref = summary.get("ref") or summary.get("published", {}).get("ref")
    metrics = summary.get("metrics", {})
    mm = metrics.get("val_rmse_mm")
    shown = f"{mm:.4f} mm" if isinstance(mm, int | float) else "?"
    gate = card.gate_threshold * 1e3
    if code == 0:
        loaded = load_servo(f"{card.name}@deployed", registry)
        event(
            i,
            "servo-on",
            f"{loaded.ref} passed the gate (val in-plane RMSE {shown} < {gate:.4f} mm):"
            " servoing switched on",
        )
        return loaded
    if code == 1:
        event(
            i,
            "gate-failed",
            f"{ref or 'the new model'} failed the gate (val {shown}, gate {gate:.4f} mm):"
            " collecting more",
        )
        return servo
    event(i, "train-error", f"training failed (exit {code}): {err}")
    return servo


def _one_insertion(card: Card, plant: Plant, servo: ServoModel | None) -> dict[str, Any]:
    l = plant.l  # noqa: E741
    hole = plant.nominal_hole
    start = plant.tcp_position

    def make_spiral(centre: FloatArray) -> SpiralSearch:
        return SpiralSearch.from_card(card, centre, l)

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
    }


def _collect(
    card: Card,
    plant: Plant,
    data: Path,
    writer: DatasetWriter | None,
    record: dict[str, Any],
    seed: int,
    samples: int,
    index: int,
) -> tuple[DatasetWriter, float]:
    """Label and sample a collecting insertion into ``data``; returns the writer and the
    simulated time the centring probes took (the cell's time, like the search's)."""
    success, centring = label_position(plant, card, np.asarray(record["success_position"]))
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xC011EC7]))
    crops, offsets = sample_at_success(plant, card, success, rng, samples)
    if writer is None:
        writer = DatasetWriter.create(data, plant.dataset_info(source="configure"))
    source: dict[str, Any] = {"kind": "configure", "seed": seed, "search": {"time": record["time"]}}
    if centring is not None:
        source["centring"] = centring.as_dict()
    writer.add_insertion(
        _insertion_id(card, index),
        crops=crops,
        offsets=offsets,
        success_tcp=success,
        attempts=int(record["attempts"]),
        source=source,
        extras={"true_hole": plant.true_hole, "true_success_tcp": plant.true_success_tcp},
    )
    return writer, 0.0 if centring is None else centring.sim_seconds
