"""Trials of the Table I experiment on the simulated plant.

Per component, ``trials`` insertions on plant variations the model never saw
(seeds disjoint from collection's), each with an initial error drawn
uniformly from a disc (1 mm in the paper) on top of the plant's own
variation.  The same draws run twice: spiral search only ("no vs"), and three
servo iterations followed by the spiral search ("vs").  Times are simulated
seconds from the TCP standing above the hole at the sampled error to the
detected insertion, under one timing model for both methods
(:func:`timing_model`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from plant.cell.controllers import SpiralSearch
from plant.cell.controllers.servo import Regressor, ServoThenSpiral, VisualServo
from plant.cell.loop import DEFAULT_MAX_TIME, Outcome, run_controller
from plant.cell.motion import MotionLimits
from plant.errors import ExperimentError
from plant.sim.physics import Plant
from plant.sim.variation import sample_variation
from plant.workflows.experiment._records import Trial
from vsdata.cards import Card
from vsdata.labels import in_plane_distance
from vsdata.types import FloatArray

TRIAL_SEED_BASE = 1_000_000
"""Experiment variations come from seeds at and above this, apart from collection's."""


@dataclass(frozen=True)
class ServoGeometry:
    """The nominal calibration the servo solves with (that of the regressor's training data)."""

    U: FloatArray
    f: FloatArray
    z: FloatArray
    r: int


@dataclass(frozen=True)
class ExperimentSettings:
    """What every trial of one run shares."""

    trials: int = 20
    initial_error_radius: float = 1e-3
    n_iters: int = 3
    tolerance: float = 0.1e-3
    seed: int = 0
    inference_time: float | None = None  # None: charge the measured forward-pass time
    max_time: float = DEFAULT_MAX_TIME
    control_period: float = 0.005  # the controllers tick at 200 Hz, a robot interface's rate


def timing_model(card: Card, settings: ExperimentSettings) -> str:
    """One paragraph stating the timing model both methods are measured under."""
    robot = card.robot
    inference = (
        "the measured wall time of each forward pass on this CPU"
        if settings.inference_time is None
        else f"{settings.inference_time * 1e3:.1f} ms per forward pass"
    )
    return (
        "Simulated time of the MuJoCo plant, the same for both methods: straight TCP moves with "
        f"trapezoidal profiles at up to {robot.max_speed * 1e3:.0f} mm/s and "
        f"{robot.max_acceleration * 1e3:.0f} mm/s²; each image capture holds the robot for the "
        f"exposure of {robot.exposure_time * 1e3:.0f} ms (all cameras together); inference "
        f"holds it for {inference}; spiral attempts descend at a fifth of the speed limit and "
        f"stop on {robot.contact_force:.1f} N of contact force. Tolerance of the spiral grid "
        f"{settings.tolerance * 1e3:.2f} mm, {settings.n_iters} servo iterations, initial "
        f"errors uniform in a {settings.initial_error_radius * 1e3:.1f} mm disc on top of the "
        "plant's own variation (grasp offset, board offset, bent pins, lighting, camera "
        f"calibration error). The controllers tick every {settings.control_period * 1e3:.0f} ms; "
        "the physics steps every 1 ms."
    )


def _disc(rng: np.random.Generator, radius: float) -> FloatArray:
    angle = rng.uniform(0.0, 2.0 * np.pi)
    rho = radius * np.sqrt(rng.uniform())
    return np.array([rho * np.cos(angle), rho * np.sin(angle), 0.0])


def run_component(
    card: Card,
    regressor: Regressor | None,
    geometry: ServoGeometry | None,
    settings: ExperimentSettings,
    progress: Callable[[], None] | None = None,
) -> list[Trial]:
    """Every trial of one component; without a regressor only the "no vs" half runs."""
    if settings.trials < 1:
        raise ExperimentError(f"trials must be >= 1, got {settings.trials}")
    if (regressor is None) != (geometry is None):
        raise ExperimentError("a regressor needs its servo geometry and vice versa")
    rng = np.random.default_rng(np.random.SeedSequence([settings.seed, 0x7AB1E1]))
    trials: list[Trial] = []
    for i in range(settings.trials):
        offset = _disc(rng, settings.initial_error_radius)
        variation = sample_variation(card, TRIAL_SEED_BASE + settings.seed * 10_000 + i)
        methods = ["no vs"] if regressor is None else ["vs", "no vs"]
        for method in methods:
            plant = Plant(card, variation)
            trials.append(_trial(card, plant, method, i, offset, regressor, geometry, settings))
        if progress is not None:
            progress()
    return trials


def _trial(
    card: Card,
    plant: Plant,
    method: str,
    index: int,
    offset: FloatArray,
    regressor: Regressor | None,
    geometry: ServoGeometry | None,
    settings: ExperimentSettings,
) -> Trial:
    l = plant.l  # noqa: E741
    hole = plant.nominal_hole
    start = hole + offset - l * card.robot.approach_height
    plant.reset(start)

    def make_spiral(centre: FloatArray) -> SpiralSearch:
        return SpiralSearch.from_card(card, centre, l, tolerance=settings.tolerance)

    if method == "vs":
        assert regressor is not None and geometry is not None
        servo = VisualServo(
            regressor,
            geometry.U,
            geometry.f,
            geometry.z,
            geometry.r,
            l,
            hole,
            MotionLimits.from_card(card),
            n_iters=settings.n_iters,
            inference_time=settings.inference_time,
        )
        controller: ServoThenSpiral | SpiralSearch = ServoThenSpiral(servo, make_spiral)
    else:  # the search centred where the cell believes the hole is: off by the sampled error
        controller = make_spiral(hole + offset)
    outcome: Outcome = run_controller(
        plant,
        controller,
        start=start,
        max_time=settings.max_time,
        record=False,
        control_period=settings.control_period,
    )
    truth = plant.true_success_tcp
    found = outcome.success_position
    servo_info = outcome.info.get("servo") if method == "vs" else None
    servoed = None if servo_info is None else np.asarray(servo_info["servoed_position"])
    return Trial(
        component=card.name,
        method=method,
        index=index,
        success=outcome.success,
        attempts=outcome.attempts,
        insertion_time=outcome.time.total,
        breakdown={k: v for k, v in outcome.time.as_dict().items() if k != "total"},
        retrospective_initial_error=(
            in_plane_distance(found - start, l) if found is not None else float("nan")
        ),
        true_initial_error=in_plane_distance(truth - start, l),
        retrospective_residual=(
            None if servoed is None or found is None else in_plane_distance(found - servoed, l)
        ),
        true_residual=None if servoed is None else in_plane_distance(truth - servoed, l),
        servo_corrections=(
            []
            if servo_info is None
            else [float(np.linalg.norm(e)) for e in servo_info["corrections"]]
        ),
    )
