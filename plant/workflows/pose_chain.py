"""Issue 12 §6c, "the chain", on the Python plant: PBVS, then in-plane servo, then spiral.

The cell believes the hole is at a wrong place: trial ``i`` of an error level ``e`` draws a
direction in the board plane (uniform) and a rotation about the insertion axis ``rz``
(uniform in ``±max_rotation``); the believed hole is ``h_b = h_nominal + e (cos, sin, 0)``
and the believed hole frame is turned by ``rz`` about ``l`` through ``h_b``.  The plant's
variation (board offset, grasp, pins, cameras) is drawn per trial as in Table I, so the
board stays within the card's variation.  Every method runs on the same draws
(:func:`draw_trial`), on :class:`plant.sim.eye_plant.EyePlant` (the fixed cameras and the
eye-in-hand one, the TCP turning), its fixed cameras' crops cut around the cell's current
hole estimate (:class:`plant.workflows.believed_roi.BelievedCrops`):

* ``spiral``: the TCP at the approach height above ``h_b``, turned by ``rz``; the card's
  spiral search centred on ``h_b`` (:class:`Chain` with no positioning stage);
* ``servo+spiral``: from there, the in-plane servo (``VisualServo``, crops around ``h_b``)
  then the spiral at the servoed position (:class:`Chain`, as Table I's ``vs``);
* ``pbvs+servo+spiral``: the TCP at the believed reference pose (``r0`` moved with the
  believed hole frame, the eye-in-hand camera at its reference height), PBVS with the
  pose model (:func:`plant.cell.pbvs_loop.run_pbvs`, the 4-DOF estimator, ``net(I*)`` of
  ``r0``'s view of the nominal board as the desired pose), the hand-over
  (:func:`plant.workflows.pose_handover.handover_from_pbvs`: the corrected hole and the
  TCP's rotation), then :class:`Chain` of the descent to the approach height above the
  corrected hole (:class:`plant.workflows.pose_handover.Descend`), the in-plane servo with
  crops around the corrected hole, and the spiral.

Times are simulated seconds from the method's start pose to the detected insertion: the
PBVS method's include its PBVS run and the descent from the reference height.  The
report (:mod:`plant.workflows.pose_chain_report`): per method and level the success rate
and the first-attempt share (inserted at the spiral centre), each with its Wilson
interval, and the mean time with its bootstrap interval::

    python -m plant.workflows.pose_chain run --card LED --levels 1,2,3,5 --trials 10 \\
        --pose-registry out/pose-helper/registry --pose-ref LED-pose/2 \\
        --servo-registry out/zoo --servo-ref LED@deployed --json --out results/pose/chain
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from plant.cell.controllers import Controller, SpiralSearch
from plant.cell.controllers.chain import Chain
from plant.cell.controllers.pbvs import PbvsLimits, PoseServo
from plant.cell.controllers.servo import VisualServo
from plant.cell.loop import run_controller
from plant.cell.motion import MotionLimits
from plant.cell.pbvs_loop import (
    NetEstimator,
    PbvsOutcome,
    PoseEstimator,
    SimulatorTruthEstimator,
    camera_truth,
    run_pbvs,
)
from plant.cell.servo_model import ServoModel
from plant.errors import ExperimentError, PlantError
from plant.sim.eye_plant import EyePlant, euler_xyz
from plant.sim.variation import no_variation, sample_variation
from plant.workflows.believed_roi import BelievedCrops
from plant.workflows.pbvs_alone import AloneSettings, four_dof_sigma
from plant.workflows.pose_handover import Descend, Handover, handover_from_pbvs
from vsdata.cards import Card, load_card
from vsdata.labels import in_plane_distance
from vsdata.pose import homogeneous, inverse
from vsdata.types import FloatArray

SPIRAL, SERVO, PBVS = "spiral", "servo+spiral", "pbvs+servo+spiral"
METHODS: tuple[str, ...] = (SPIRAL, SERVO, PBVS)
LEVELS_MM: tuple[float, ...] = (1.0, 2.0, 3.0, 5.0)
MAX_ROTATION_DEG = 5.0
DRAW_SEED = 0xC4A1
"""Stream of :func:`draw_trial` (with the seed, the level in µm and the trial index)."""
VARIATION_SEED_BASE = 2**33
"""Variation seeds of this experiment: at or above this (Table I's from 2**32)."""


@dataclass(frozen=True)
class ChainDraw:
    """What every method of one trial shares."""

    level: float  # the believed hole's in-plane error (m)
    index: int
    offset: FloatArray  # believed hole - nominal hole (world, m)
    rz: float  # the believed hole frame's rotation about l (rad)
    variation_seed: int


def draw_trial(level: float, index: int, seed: int = 0, max_rotation: float = 0.0) -> ChainDraw:
    """Trial ``index`` at error ``level`` (m): a uniform direction, ``rz`` uniform in
    ``±max_rotation`` (rad), a variation seed; from ``(seed, level, index)`` only."""
    if not (math.isfinite(level) and level >= 0):
        raise ExperimentError(f"error level must be >= 0 m, got {level!r}")
    micro = round(level * 1e6)
    rng = np.random.default_rng(np.random.SeedSequence([seed, DRAW_SEED, micro, index]))
    angle = rng.uniform(0.0, 2.0 * math.pi)
    rz = rng.uniform(-max_rotation, max_rotation)
    offset = np.array([level * math.cos(angle), level * math.sin(angle), 0.0])
    return ChainDraw(
        level, index, offset, float(rz), VARIATION_SEED_BASE + int(rng.integers(2**62))
    )


@dataclass(frozen=True)
class ChainSettings:
    """The settings every trial shares (SI units)."""

    world: str = "none"
    n_iters: int = 3
    servo_height: float = 0.5e-3
    control_period: float = 0.005
    inference_time: float | None = None  # None: the measured time of each forward pass
    max_time: float = 900.0  # simulated seconds of the in-plane stage and the search
    pbvs: AloneSettings = field(default_factory=AloneSettings)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        out = {k: v for k, v in self.__dict__.items() if k != "pbvs"}
        out["pbvs"] = dict(self.pbvs.__dict__)
        return out


@dataclass
class Models:
    """The models a run uses: the in-plane servo's and the pose estimator's (None: the
    simulator's truth, a check of the loop, never a method)."""

    servo: ServoModel | None
    pose: Any | None
    dof: int = 4


def _believed_frame(draw: ChainDraw, nominal: FloatArray) -> FloatArray:
    """``T(h_b) Rz(rz) T(-h_nominal)``: the nominal hole frame moved to the believed one."""
    c, s = math.cos(draw.rz), math.sin(draw.rz)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    h_b = nominal + draw.offset
    return homogeneous(R, h_b - R @ nominal)


def _spiral_factory(card: Card, plant: EyePlant) -> Callable[[FloatArray], Controller]:
    def make(centre: FloatArray) -> Controller:
        return SpiralSearch.from_card(card, centre, plant.l, height_range=plant.board_height_range)

    return make


def _servo(
    card: Card, plant: EyePlant, model: ServoModel, hole: FloatArray, cfg: ChainSettings
) -> VisualServo:
    return VisualServo.from_regressor(
        model.regressor,
        model.geometry,
        card,
        l=plant.l,
        contact_plane=hole,
        n_iters=cfg.n_iters,
        servo_height=cfg.servo_height,
        inference_time=cfg.inference_time,
    )


def _rz_deg(R: FloatArray) -> float:
    return math.degrees(float(euler_xyz(R)[2]))


class ChainCell:
    """One card's cell for the chain: the pose servo built once (``net(I*)`` of ``r0`` on the
    nominal plant), and :meth:`trial` running one method on one draw."""

    def __init__(self, card: Card, models: Models, settings: ChainSettings | None = None) -> None:
        if card.eye_in_hand is None:
            raise ExperimentError(f"card {card.name!r} has no [eye_in_hand] section")
        self.card = card
        self.models = models
        self.settings = settings or ChainSettings()
        self.sigma = four_dof_sigma(card.eye_in_hand.height)
        ref = EyePlant(card, no_variation(card))
        try:
            self.wTc0 = camera_truth(ref)  # r0: the camera over the nominal board
            self.tcp_r0 = ref.tcp_pose_of_camera(self.wTc0)
            self.hand_eye = ref.hand_eye
            self.desired = None
            if models.pose is not None:
                self.desired = NetEstimator(models.pose, models.dof)(ref.eye_view())  # net(I*)
        finally:
            ref.close()

    def plant_for(self, draw: ChainDraw) -> EyePlant:
        """The plant of ``draw``: its variation in the settings' world."""
        variation = sample_variation(self.card, draw.variation_seed, self.settings.world)
        return EyePlant(self.card, variation)

    def trial(self, method: str, draw: ChainDraw, plant: EyePlant | None = None) -> dict[str, Any]:
        """Run ``method`` on ``draw`` (on ``plant``, default :meth:`plant_for`, closed after);
        the record (mm, degrees, seconds)."""
        if method not in METHODS:
            raise ExperimentError(f"unknown method {method!r} (known: {', '.join(METHODS)})")
        if method != SPIRAL and self.models.servo is None:
            raise ExperimentError(f"method {method!r} needs an in-plane model")
        plant = self.plant_for(draw) if plant is None else plant
        try:
            return self._trial(plant, method, draw)
        finally:
            plant.close()

    def _trial(self, plant: EyePlant, method: str, draw: ChainDraw) -> dict[str, Any]:
        card, cfg = self.card, self.settings
        l = plant.l  # noqa: E741
        B = _believed_frame(draw, plant.nominal_hole)
        h_b = B[:3, 3] + B[:3, :3] @ plant.nominal_hole
        truth = plant.true_success_tcp  # evaluation only
        record: dict[str, Any] = {
            "method": method,
            "level_mm": draw.level * 1e3,
            "index": draw.index,
            "offset_mm": [float(v) * 1e3 for v in draw.offset],
            "rz_deg": math.degrees(draw.rz),
            "variation_seed": draw.variation_seed,
            "true_initial_error_mm": in_plane_distance(truth - h_b, l) * 1e3,
        }
        pbvs_time = None
        hole = h_b
        stages: list[tuple[str, Controller]] = []
        if method == PBVS:
            start = B @ self.tcp_r0
            plant.reset(start[:3, 3], start[:3, :3])
            outcome = self._pbvs(plant)
            handover = handover_from_pbvs(
                plant.tcp_pose, self.tcp_r0, plant.nominal_hole, h_b, l, outcome.converged
            )
            hole = handover.hole
            pbvs_time = outcome.time
            record["pbvs"] = self._pbvs_record(plant, outcome, handover, truth)
            stages.append(
                (
                    "descend",
                    Descend(hole - l * card.robot.approach_height, MotionLimits.from_card(card)),
                )
            )
        else:
            plant.reset(h_b - l * card.robot.approach_height, B[:3, :3])
        cell = BelievedCrops(plant, hole)
        if method != SPIRAL:
            assert self.models.servo is not None
            stages.append(("servo", _servo(card, plant, self.models.servo, hole, cfg)))
        chain = Chain(stages, _spiral_factory(card, plant), l, hole)
        result = run_controller(
            cell,
            chain,
            max_time=cfg.max_time,
            record=False,
            control_period=cfg.control_period,
        )
        total = result.time if pbvs_time is None else pbvs_time + result.time
        handed = chain.handover
        record.update(
            success=result.success,
            attempts=result.attempts,
            at_centre=bool(result.success and result.attempts == 1),
            timed_out=result.timed_out,
            time=total.as_dict(),
            in_plane_time=result.time.total,
            crops_grown=cell.wide_captures,
            search_residual_mm=None
            if handed is None
            else in_plane_distance(truth - handed, l) * 1e3,
            final_rz_deg=_rz_deg(plant.tcp_rotation),
            servo_corrections_mm=[
                float(np.linalg.norm(e)) * 1e3
                for e in (result.info.get("servo") or {}).get("corrections", [])
            ],
        )
        return record

    def _pbvs(self, plant: EyePlant) -> PbvsOutcome:
        cfg = self.settings.pbvs
        estimate: PoseEstimator
        if self.models.pose is None:
            board = np.eye(4)
            board[:3, 3] = plant.true_hole - plant.nominal_hole  # the real board's shift
            estimate = SimulatorTruthEstimator(plant, board @ self.wTc0)
            desired = np.eye(4)
        else:
            estimate = NetEstimator(self.models.pose, self.models.dof)
            assert self.desired is not None
            desired = self.desired
        servo = PoseServo(
            desired,
            PbvsLimits.from_card(self.card),
            cfg.servo_settings(self.sigma),
            hand_eye=inverse(self.hand_eye),
        )
        return run_pbvs(plant, servo, estimate, self.wTc0, inference_time=cfg.inference_time)

    def _pbvs_record(
        self, plant: EyePlant, outcome: PbvsOutcome, handover: Handover, truth: FloatArray
    ) -> dict[str, Any]:
        l = plant.l  # noqa: E741
        out = {
            "status": outcome.status,
            "reason": outcome.reason,
            "iterations": outcome.iterations,
            "time": outcome.time.as_dict(),
            "handover": handover.as_dict(),
            # against the true hole (PBVS's own error) and against the TCP that inserts
            # (the hole less the part's grasp offset: what the in-plane stage corrects)
            "handover_hole_error_mm": in_plane_distance(plant.true_hole - handover.hole, l) * 1e3,
            "handover_error_mm": in_plane_distance(truth - handover.hole, l) * 1e3,
            "rz_after_deg": _rz_deg(plant.tcp_rotation),
        }
        return out


def run(
    card: Card,
    models: Models,
    levels: Sequence[float],
    trials: int,
    methods: Sequence[str] = METHODS,
    settings: ChainSettings | None = None,
    seed: int = 0,
    max_rotation: float = math.radians(MAX_ROTATION_DEG),
    progress: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Every method on the same ``trials`` draws of every level (m); the trial records."""
    if trials < 1:
        raise ExperimentError(f"trials must be >= 1, got {trials}")
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise ExperimentError(f"methods: unknown {unknown} (known: {', '.join(METHODS)})")
    cell = ChainCell(card, models, settings)
    records = []
    for level in levels:
        for i in range(trials):
            draw = draw_trial(level, i, seed, max_rotation)
            for method in methods:
                rec = cell.trial(method, draw)
                records.append(rec)
                if progress is not None:
                    progress(rec)
    return records


def chain_report(
    card: Card,
    pose_model: str,
    models: Models,
    levels: Sequence[float],
    trials: int,
    max_rotation_deg: float,
    seed: int,
    settings: ChainSettings,
    records: list[dict[str, Any]],
) -> dict[str, Any]:
    """The report of a run (:mod:`plant.workflows.pose_chain_report` writes it): what ran,
    on what, the summary and every trial."""
    from plant.workflows.pose_chain_report import summarise

    return {
        "card": card.name,
        "world": settings.world,
        "pose_model": pose_model,
        "servo_model": None if models.servo is None else str(models.servo.ref),
        "levels_mm": [v * 1e3 for v in levels],
        "trials_per_level": trials,
        "max_rotation_deg": max_rotation_deg,
        "seed": seed,
        "settings": settings.to_dict(),
        "summary": summarise(records),
        "trials": records,
    }


def levels_mm(text: str, flag: str = "--levels") -> list[float]:
    """The error levels (m) of a comma-separated list in mm, e.g. ``1,2,3,5`` (``flag``: the
    option named in an error)."""
    try:
        values = [float(v) * 1e-3 for v in text.split(",") if v.strip()]
    except ValueError:
        raise ExperimentError(f"{flag}: expected mm values like 1,2,3,5, got {text!r}") from None
    if not values or any(not (math.isfinite(v) and v >= 0) for v in values):
        raise ExperimentError(f"{flag}: expected mm values >= 0, got {text!r}")
    return values


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m plant.workflows.pose_chain")
    sub = parser.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="the chain against spiral only and in-plane servo + spiral")
    r.add_argument("--card", default="LED")
    r.add_argument("--world", default="none")
    r.add_argument("--levels", default=",".join(f"{v:g}" for v in LEVELS_MM), help="mm")
    r.add_argument("--trials", type=int, default=10, help="draws per level")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--max-rotation", type=float, default=MAX_ROTATION_DEG, help="deg")
    r.add_argument("--methods", default=",".join(METHODS))
    r.add_argument("--pose-registry", type=Path)
    r.add_argument("--pose-ref", help="e.g. LED-pose/2")
    r.add_argument("--truth", action="store_true", help="the simulator's truth for PBVS")
    r.add_argument("--servo-registry", type=Path)
    r.add_argument("--servo-ref", default="CARD@deployed")
    r.add_argument("--inference-time", type=float, help="ms per forward pass (default measured)")
    r.add_argument("--fuse", type=int, default=1, help="PBVS captures fused (PbvsSettings.fuse)")
    r.add_argument("--json", action="store_true", help="print the summary as JSON")
    r.add_argument("--out", type=Path, help="write results.json, table.md, chain.png here")
    return parser.parse_args(argv)


def _models(args: argparse.Namespace, card: Card, methods: Sequence[str]) -> Models:
    from plant.cell.servo_model import load_servo

    servo = None
    if any(m != SPIRAL for m in methods):
        servo = load_servo(args.servo_ref.replace("CARD", card.name), args.servo_registry)
        servo.require_card(card)
    pose = None
    if PBVS in methods and not args.truth:
        if args.pose_registry is None or args.pose_ref is None:
            raise ExperimentError("give --pose-registry and --pose-ref, or --truth")
        from models.registry import Registry

        pose = Registry(args.pose_registry).load_pose(args.pose_ref)
    return Models(servo, pose)


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (see the module docstring); errors: one line, exit 2."""
    from models.errors import ModelsError
    from plant.workflows.pose_chain_report import write_report

    args = _parse(argv)
    try:
        card = load_card(args.card)
        methods = [m.strip() for m in args.methods.split(",") if m.strip()]
        levels = levels_mm(args.levels)
        models = _models(args, card, methods)
        inference = None if args.inference_time is None else args.inference_time * 1e-3
        settings = ChainSettings(
            world=args.world,
            inference_time=inference,
            pbvs=AloneSettings(inference_time=inference, fuse=args.fuse),
        )
        began = time.perf_counter()

        def tick(rec: dict[str, Any]) -> None:
            print(
                f"{rec['method']:>18} {rec['level_mm']:g} mm #{rec['index']}:"
                f" {'ok' if rec['success'] else 'FAIL'} attempts {rec['attempts']}"
                f" {rec['time']['total']:.1f} s",
                file=sys.stderr,
                flush=True,
            )

        records = run(
            card,
            models,
            levels,
            args.trials,
            methods,
            settings,
            args.seed,
            math.radians(args.max_rotation),
            tick,
        )
        report = chain_report(
            card,
            "simulator truth" if args.truth else args.pose_ref,
            models,
            levels,
            args.trials,
            args.max_rotation,
            args.seed,
            settings,
            records,
        )
        report["wall_s"] = round(time.perf_counter() - began, 1)
        if args.out is not None:
            write_report(report, args.out)
    except (PlantError, ModelsError, OSError, ValueError) as exc:
        print(f"pose_chain: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(report["summary"], indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
