"""Issue 12 §6a, "PBVS alone", on the Python plant: starts around ``r0``, the pose net in the loop.

Each start is a camera pose ``c0Tc`` drawn from the distribution the pose model was
trained on (:func:`draw_starts`); the turning eye-in-hand plant
(:class:`plant.sim.eye_plant.EyePlant`) is placed there at rest and
:func:`plant.cell.pbvs_loop.run_pbvs` servos it back to the desired pose, which is
``net(I*)`` of the view at ``r0`` as the paper does (the simulator's truth when the
estimator is :class:`plant.cell.pbvs_loop.SimulatorTruthEstimator`, the check of the loop).
The report (:func:`summarise`): the share the servo's own rule stopped as converged, the
share within the 4-DOF figures of issue 12 §7 against the simulator's truth (lateral
≤ 0.3 mm, depth ≤ 0.5 mm, rz ≤ 0.3°) and within the 6-DOF ones (translation ≤ 1 mm,
rotation ≤ 0.5°), each with its Wilson interval; final errors, iterations and simulated
time.

The 4-DOF draw (:func:`four_dof_poses`, x, y, z, rz; no tilt) is the paper's coarse and
fine draws with the tilt left out; its poses build the dataset through ``vsdata build
--source single-image --poses NPY``::

    python -m plant.workflows.pbvs_alone poses --views 5500 --out P.npy
    vsdata build --source single-image --card LED --poses P.npy --out D
    vszoo train --data D --card LED --registry R --dof 4 ...
    python -m plant.workflows.pbvs_alone run --card LED --registry R --ref LED-pose/1 \\
        --starts 50 --json OUT.json [--truth]
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from plant.cell.controllers.pbvs import CONVERGED, PbvsLimits, PbvsSettings, PoseServo
from plant.cell.pbvs_loop import (
    NetEstimator,
    PbvsOutcome,
    PoseEstimator,
    SimulatorTruthEstimator,
    camera_truth,
    run_pbvs,
)
from plant.cell.refine import PhotometricRefiner
from plant.errors import ExperimentError, PlantError
from plant.sim.conditions import NONE, World, parse_world
from plant.sim.eye_in_hand import board_plane
from plant.sim.eye_plant import EyePlant
from plant.sim.variation import sample_variation
from plant.workflows.experiment.stats import wilson
from vsdata.cards import Card, load_card
from vsdata.pose import inverse, pose_from_vector, thetau_from_rotation
from vsdata.single_image import FINE_SHARE, PAPER_DEPTH, PAPER_SIGMA

FOUR_DOF_SEED = 0x4D0F
"""Stream of :func:`four_dof_poses` (with the seed)."""
START_SEED = 0x57A7
"""Stream of :func:`draw_starts` (with the seed): never the dataset's."""
START_CAPTURES = 0x5C00
"""Start ``i``'s per-capture draws (lights, occluders) come from seed ``START_CAPTURES + i``
(a reset starts an insertion's captures again: one seed for all would give every start
the same sequence)."""
FIGURES_4DOF = {"lateral_mm": 0.3, "depth_mm": 0.5, "rz_deg": 0.3}
FIGURES_6DOF = {"translation_mm": 1.0, "rotation_deg": 0.5}
TILT_SIGMA = math.radians(1.0)
"""The out-of-distribution check's tilt sigma for a 4-DOF model (trained on none)."""


def four_dof_sigma(depth: float) -> tuple[float, float, float, float, float, float]:
    """The paper's coarse sigma at ``depth`` m (translations scaled) with no tilt."""
    k = depth / PAPER_DEPTH
    s = PAPER_SIGMA
    return (s[0] * k, s[1] * k, s[2] * k, 0.0, 0.0, s[5])


def four_dof_poses(views: int, depth: float, seed: int = 0) -> NDArray[np.float64]:
    """``[views, 6]`` ``(c0tc, θu)`` of the 4-DOF draw: the coarse sigma of
    :func:`four_dof_sigma`, and :data:`vsdata.single_image.FINE_SHARE` of them at a tenth
    of it (the paper's fine draw)."""
    if views < 2:
        raise ExperimentError(f"views: need at least 2, got {views}")
    fine = max(1, round(views * FINE_SHARE))
    coarse = np.asarray(four_dof_sigma(depth))
    rng = np.random.default_rng(np.random.SeedSequence([seed, FOUR_DOF_SEED]))
    return np.concatenate(
        [rng.normal(size=(views - fine, 6)) * coarse, rng.normal(size=(fine, 6)) * coarse / 10]
    )


PAPER_LARGE = (0.01, -0.24, -0.09, math.radians(-10.0), math.radians(-16.0), math.radians(-43.0))
"""The paper's large displacement ``(c0tc, θu)`` (Bateux et al. Sec. V-A: 1, -24, -9 cm and
-10, -16, -43 deg) ..."""
PAPER_LARGE_DEPTH = 0.80
"""... at this distance from the scene (m): its translation scales with the working distance."""


def wide_poses(views: int, depth: float, scale: float, seed: int = 0) -> NDArray[np.float64]:
    """``[views, 6]`` of a wide 4-DOF draw: :func:`four_dof_sigma` times ``scale``, so that a
    model trained on it with :func:`four_dof_poses` covers the large displacement."""
    if views < 1 or not (math.isfinite(scale) and scale > 0):
        raise ExperimentError(f"wide draw: need views >= 1 and scale > 0, got {views}, {scale}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, FOUR_DOF_SEED, 0x57]))
    return rng.normal(size=(views, 6)) * np.asarray(four_dof_sigma(depth)) * scale


def large_starts(depth: float, n: int, seed: int = 0, dof: int = 4) -> NDArray[np.float64]:
    """``[n, 6]`` starts at the paper's large displacement (:data:`PAPER_LARGE`, translation
    scaled from :data:`PAPER_LARGE_DEPTH` to ``depth``; ``dof=4``: its tilt dropped), each
    moved by a draw of the fine sigma (a tenth of :func:`four_dof_sigma`) so they differ."""
    base = np.array(PAPER_LARGE, dtype=np.float64)
    base[:3] *= depth / PAPER_LARGE_DEPTH
    if dof == 4:
        base[3:5] = 0.0
    fine = [v / 10 for v in four_dof_sigma(depth)]
    out: NDArray[np.float64] = base[None, :] + draw_starts(fine, n, seed)
    return out


def draw_starts(sigma: Sequence[float], n: int, seed: int = 0) -> NDArray[np.float64]:
    """``[n, 6]`` start poses ``(c0tc, θu)`` from ``N(0, diag(sigma))``."""
    if n < 1:
        raise ExperimentError(f"starts: need at least 1, got {n}")
    s = np.asarray(sigma, dtype=np.float64)
    if s.shape != (6,) or not np.isfinite(s).all() or (s < 0).any():
        raise ExperimentError(f"sigma: expected 6 numbers >= 0, got {list(sigma)}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, START_SEED]))
    return rng.normal(size=(n, 6)) * s


@dataclass(frozen=True)
class AloneSettings:
    """The servo's settings of the experiment: a step of ``gain x period`` = half the
    error per iteration, the training draw as the distribution check."""

    gain: float = 5.0
    period: float = 0.1
    max_steps: int = 100
    workspace_radius: float = 0.06
    workspace_angle: float = math.radians(90.0)
    inference_time: float | None = None  # None: the measured time
    fuse: int = 1  # captures fused through the kinematics (PbvsSettings.fuse)
    refine: bool = False  # the net's estimates refined photometrically (plant.cell.refine)

    def servo_settings(self, sigma: Sequence[float]) -> PbvsSettings:
        """:class:`PbvsSettings` with the training draw's sigma (tilt floored at
        :data:`TILT_SIGMA` for a 4-DOF draw)."""
        ood = tuple(max(float(v), TILT_SIGMA if k in (3, 4) else 1e-6) for k, v in enumerate(sigma))
        return PbvsSettings(
            gain=self.gain,
            period=self.period,
            max_steps=self.max_steps,
            workspace_radius=self.workspace_radius,
            workspace_angle=self.workspace_angle,
            sigma=ood,  # type: ignore[arg-type]
            fuse=self.fuse,
        )


def run_starts(
    card: Card,
    starts: NDArray[np.float64],
    sigma: Sequence[float],
    regressor: Any | None = None,
    settings: AloneSettings | None = None,
    dof: int = 4,
    world: World | None = None,
) -> list[PbvsOutcome]:
    """Servo from each start back to ``r0``: with the pose net ``regressor`` (a
    :class:`models.pose.PoseRegressor`; ``dof=4``: its tilt dropped,
    :class:`NetEstimator`), or the simulator's truth where it is None.  ``world``: the
    conditions (default ``none``); what changes per capture (the eye view's lamps, dimming
    and occluders, :class:`plant.sim.eye_plant.EyePlant`) changes during the servo, start
    ``i``'s captures drawn from seed ``START_CAPTURES + i`` (the board that of seed 0 in
    every start), and ``net(I*)`` is taken in the clean world.  With ``settings.refine``
    every estimate of the net is refined by aligning the capture to ``I*``
    (:class:`plant.cell.refine.PhotometricRefiner`, the nominal board's plane)."""
    cfg = settings or AloneSettings()
    clean = EyePlant(card, world=NONE)
    board = None if world is None or world == NONE else sample_variation(card, 0, world)
    try:
        wTc0 = camera_truth(clean)
        net: PoseEstimator | None = None if regressor is None else NetEstimator(regressor, dof)
        reference = clean.render_eye()  # I*
        desired = (net or SimulatorTruthEstimator(clean, wTc0))(reference)  # net(I*)
        if net is not None and cfg.refine:
            camera = clean.eye_camera()
            net = PhotometricRefiner(net, reference, desired, camera.K, board_plane(camera))
        servo = PoseServo(
            desired,
            PbvsLimits.from_card(card),
            cfg.servo_settings(sigma),
            hand_eye=inverse(clean.hand_eye),
        )
        outcomes = []
        for i, vector in enumerate(starts):
            plant = (
                clean if board is None else EyePlant(card, replace(board, seed=START_CAPTURES + i))
            )
            estimate: PoseEstimator = net or SimulatorTruthEstimator(plant, wTc0)
            tcp = plant.tcp_pose_of_camera(wTc0 @ pose_from_vector(vector))
            plant.reset(tcp[:3, 3], tcp[:3, :3])
            outcomes.append(
                run_pbvs(plant, servo, estimate, wTc0, inference_time=cfg.inference_time)
            )
        return outcomes
    finally:
        clean.close()


def _share(hits: int, n: int) -> dict[str, Any]:
    w = wilson(hits, n)
    return {"share": hits / n, "count": hits, "of": n, "wilson95": [w.low, w.high]}


def _quantiles(values: list[float]) -> dict[str, float]:
    arr = np.asarray(values, dtype=np.float64)
    return {
        "median": float(np.median(arr)),
        "p95": float(np.percentile(arr, 95)),
        "max": float(arr.max()),
        "mean": float(arr.mean()),
    }


def estimate_errors(outcomes: Sequence[PbvsOutcome], tick: int) -> dict[str, float]:
    """RMSE of the estimates against the truth at the ``tick``-th capture of each run
    (0: the start, -1: the last): lateral and depth (mm), rz (deg); the estimator's own
    accuracy on the plant's images, before the desired pose ``net(I*)`` cancels its bias."""
    rows = []
    for o in outcomes:
        if not o.ticks:
            continue
        t = o.ticks[tick]
        if not np.isfinite(t.estimate).all():
            continue
        gap = t.estimate[:3, 3] - t.true_c0Tc[:3, 3]
        rz = (
            thetau_from_rotation(t.estimate[:3, :3])[2]
            - thetau_from_rotation(t.true_c0Tc[:3, :3])[2]
        )
        rows.append((float(np.hypot(gap[0], gap[1])), float(gap[2]), math.degrees(float(rz))))
    if not rows:
        return {}
    arr = np.asarray(rows)
    rms = np.sqrt(np.mean(arr**2, axis=0))
    return {"lateral_rmse_mm": rms[0] * 1e3, "depth_rmse_mm": rms[1] * 1e3, "rz_rmse_deg": rms[2]}


def summarise(outcomes: Sequence[PbvsOutcome]) -> dict[str, Any]:
    """Convergence shares with Wilson intervals, final true errors, iterations and time."""
    if not outcomes:
        raise ExperimentError("no outcomes to summarise")
    rows = [o.as_dict() for o in outcomes]
    n = len(rows)
    four = [
        r["final_lateral_mm"] <= FIGURES_4DOF["lateral_mm"]
        and r["final_depth_mm"] <= FIGURES_4DOF["depth_mm"]
        and r["final_rz_deg"] <= FIGURES_4DOF["rz_deg"]
        for r in rows
    ]
    six = [
        r["final_translation_mm"] <= FIGURES_6DOF["translation_mm"]
        and r["final_rotation_deg"] <= FIGURES_6DOF["rotation_deg"]
        for r in rows
    ]
    reasons: dict[str, int] = {}
    for r in rows:
        if r["status"] != CONVERGED:
            # the reason without its figures: "aborted: the estimate jumped", ...
            key = f"{r['status']}: {re.split(r'[:0-9]', r['reason'] or '')[0].strip()}"
            reasons[key] = reasons.get(key, 0) + 1
    return {
        "starts": n,
        "converged": _share(sum(r["status"] == CONVERGED for r in rows), n),
        "within_4dof_figures": _share(sum(four), n),
        "within_6dof_figures": _share(sum(six), n),
        "figures_4dof": FIGURES_4DOF,
        "figures_6dof": FIGURES_6DOF,
        "stopped_otherwise": reasons,
        "final": {
            k: _quantiles([r[k] for r in rows])
            for k in (
                "final_lateral_mm",
                "final_depth_mm",
                "final_translation_mm",
                "final_rz_deg",
                "final_rotation_deg",
            )
        },
        "estimate_vs_truth_at_start": estimate_errors(outcomes, 0),
        "estimate_vs_truth_at_end": estimate_errors(outcomes, -1),
        "iterations": _quantiles([float(r["iterations"]) for r in rows]),
        "rejected_estimates": _quantiles([float(r["rejected"]) for r in rows]),
        "sim_time_s": _quantiles([r["time"]["total"] for r in rows]),
    }


def _initial(starts: NDArray[np.float64]) -> dict[str, Any]:
    return {
        "lateral_mm": _quantiles([float(np.hypot(*s[:2])) * 1e3 for s in starts]),
        "depth_mm": _quantiles([abs(float(s[2])) * 1e3 for s in starts]),
        "rz_deg": _quantiles([abs(math.degrees(float(s[5]))) for s in starts]),
    }


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m plant.workflows.pbvs_alone")
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("poses", help="write the 4-DOF draw's poses (.npy) for vsdata build")
    p.add_argument("--card", default="LED")
    p.add_argument("--views", type=int, default=5500)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--wide", type=int, default=0, help="also this many views of a wide draw")
    p.add_argument("--wide-scale", type=float, default=2.5, help="its sigma: this x the coarse")
    p.add_argument(
        "--out", type=Path, required=True, help=".npy: the poses; .npz: with their draws"
    )
    r = sub.add_parser("run", help="PBVS alone from starts of the 4-DOF draw")
    r.add_argument("--card", default="LED")
    r.add_argument("--registry", type=Path, help="the registry of the pose model")
    r.add_argument("--ref", help="the pose model, e.g. LED-pose/1")
    r.add_argument("--truth", action="store_true", help="the simulator's truth as estimator")
    r.add_argument("--starts", type=int, default=50)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--scale", type=float, default=1.0, help="starts at this times sigma")
    r.add_argument(
        "--workspace-mm",
        type=float,
        default=AloneSettings.workspace_radius * 1e3,
        help="the servo's workspace: the camera within this of r0 (default %(default)g)",
    )
    r.add_argument(
        "--large", action="store_true", help="starts at the paper's large displacement instead"
    )
    r.add_argument(
        "--train-scale",
        type=float,
        default=1.0,
        help="the model's draw reaches this times the coarse sigma (its --wide-scale; the"
        " out-of-distribution check)",
    )
    r.add_argument("--dof", type=int, choices=(4, 6), default=4, help="4: drop the net's tilt")
    r.add_argument("--world", default="none", help="conditions during the servo, e.g. lights")
    r.add_argument("--fuse", type=int, default=1, help="captures fused (PbvsSettings.fuse)")
    r.add_argument("--json", type=Path, help="write the report here")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (see the module docstring); errors: one line, exit 2."""
    from models.errors import ModelsError

    args = _parse(argv)
    try:
        card = load_card(args.card)
        if card.eye_in_hand is None:
            raise ExperimentError(f"card {card.name!r} has no [eye_in_hand] section")
        depth = card.eye_in_hand.height
        if args.cmd == "poses":
            poses = four_dof_poses(args.views, depth, args.seed)
            fine = max(1, round(args.views * FINE_SHARE))
            draw = np.repeat([0, 1], [args.views - fine, fine])
            if args.wide:
                poses = np.concatenate(
                    [poses, wide_poses(args.wide, depth, args.wide_scale, args.seed)]
                )
                draw = np.concatenate([draw, np.full(args.wide, 2)])
            if args.out.suffix == ".npz":  # the draws kept apart: the gate reads "fine"
                names = np.array(["coarse", "fine", "wide"][: int(draw.max()) + 1])
                with args.out.open("wb") as f:
                    np.savez(f, poses=poses, draw=draw.astype(np.uint8), names=names)
            else:
                np.save(args.out, poses)
            print(f"wrote {args.out}", file=sys.stderr)
            return 0
        sigma = four_dof_sigma(depth)
        regressor = None
        if not args.truth:
            if args.registry is None or args.ref is None:
                raise ExperimentError("give --registry and --ref, or --truth")
            from models.registry import Registry

            regressor = Registry(args.registry).load_pose(args.ref)
        if args.large:
            starts = large_starts(depth, args.starts, args.seed, args.dof)
        else:
            starts = draw_starts(np.asarray(sigma) * args.scale, args.starts, args.seed)
        trained = tuple(float(v) * args.train_scale for v in sigma)  # the model's draw
        began = time.perf_counter()
        world = parse_world(args.world)
        settings = AloneSettings(workspace_radius=args.workspace_mm * 1e-3, fuse=args.fuse)
        outcomes = run_starts(card, starts, trained, regressor, settings, args.dof, world)
        report = {
            "card": card.name,
            "estimator": "simulator truth" if args.truth else args.ref,
            "dof": None if args.truth else args.dof,
            "world": world.name,
            "starts": "paper's large displacement" if args.large else "the 4-DOF draw",
            "start_sigma": None if args.large else [float(v) * args.scale for v in sigma],
            "train_scale": args.train_scale,
            "initial": _initial(starts),
            "settings": settings.__dict__,
            "summary": summarise(outcomes),
            "runs": [o.as_dict() for o in outcomes],
            "wall_s": round(time.perf_counter() - began, 1),
        }
    except (PlantError, ModelsError, OSError, ValueError) as exc:
        print(f"pbvs_alone: {exc}", file=sys.stderr)
        return 2
    text = json.dumps(report, indent=2)
    if args.json is not None:
        args.json.write_text(text + "\n", encoding="utf-8")
    print(json.dumps(report["summary"], indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
