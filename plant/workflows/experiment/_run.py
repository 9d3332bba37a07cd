"""Trials of the Table I experiment on the simulated plant.

Per card, ``trials`` draws: trial ``i`` of card ``c`` draws an initial error
uniformly from a disc (1 mm in the paper) and a plant variation the models
never saw, from a generator seeded by ``(seed, c, i)`` — the card by a stable
digest of its name, so each card gets its own draws, the same in every
process, and the first ``n`` trials of a longer run are those of a run of
``n``.  Every arm (:mod:`._arms`) inserts on the same draws: the same plant
variation and the same sampled error per trial index.  Variation seeds are at
or above :data:`TRIAL_SEED_BASE`, apart from collection's 32-bit seeds.

Times are simulated seconds from the TCP standing above the hole at the
sampled error to the detected insertion, under one timing model for every
arm (:func:`timing_model`, written from the controllers the run builds).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from plant.cell.loop import DrivenPlant, run_controller
from plant.cell.motion import MotionLimits
from plant.errors import ExperimentError
from plant.sim.conditions import effective_ranges, parse_world
from plant.sim.physics import Plant
from plant.sim.variation import Variation, no_variation, sample_variation
from plant.workflows.experiment._arms import (
    Arm,
    ArmModels,
    Timing,
    build_chain,
    check_arms,
    stage_timing,
)
from plant.workflows.experiment._records import Trial
from plant.workflows.experiment._settings import ExperimentSettings, quantity
from vsdata.cards import Card
from vsdata.labels import in_plane_distance
from vsdata.types import FloatArray

TRIAL_SEED_BASE = 2**32
"""Experiment variations come from seeds at and above this; collection's
(:func:`plant.workflows.collect.insertion_seed`) are 32-bit."""

_DRAW_KEY = 0x7AB1E1

PlantFactory = Callable[[Card, Variation], Plant]


def card_key(name: str) -> int:
    """A stable 64-bit key of a card name (a digest, the same in every process)."""
    return int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], "big")


@dataclass(frozen=True)
class Draw:
    """What every arm of one trial index shares."""

    index: int
    offset: FloatArray  # initial error, in the plane z = const (l = -z), world, metres
    variation_seed: int


def draw_trial(card: Card, settings: ExperimentSettings, index: int) -> Draw:
    """The draw of trial ``index`` on ``card``: from ``(seed, card name, index)`` only."""
    ss = np.random.SeedSequence([settings.seed, card_key(card.name), index], spawn_key=(_DRAW_KEY,))
    rng = np.random.default_rng(ss)
    angle = rng.uniform(0.0, 2.0 * np.pi)
    rho = settings.initial_error_radius * np.sqrt(rng.uniform())
    offset = np.array([rho * np.cos(angle), rho * np.sin(angle), 0.0])
    return Draw(index, offset, TRIAL_SEED_BASE + int(rng.integers(0, 2**62)))


def run_component(
    card: Card,
    arms: Sequence[Arm],
    models: ArmModels,
    settings: ExperimentSettings,
    progress: Callable[[], None] | None = None,
    plant_factory: PlantFactory = Plant,
) -> list[Trial]:
    """Every trial of every arm on ``card``; ``models`` from
    :func:`plant.workflows.experiment._arms.load_models` (per arm, each stage's model)."""
    check_arms(arms)
    trials: list[Trial] = []
    for i in range(settings.trials):
        draw = draw_trial(card, settings, i)
        variation = sample_variation(card, draw.variation_seed, settings.world)
        for arm in arms:
            plant = plant_factory(card, variation)
            trials.append(_trial(card, plant, arm, draw, models.get(arm.name, {}), settings))
        if progress is not None:
            progress()
    return trials


class _CoverageProbe:
    """The trial's plant, recording after each capture the fraction of every crop an occluder
    covered (:attr:`Plant.occlusion`, read by the evaluation, never by the controller)."""

    def __init__(self, plant: Plant) -> None:
        self._plant = plant
        self.covered: list[list[float]] = []

    def crops(self) -> NDArray[np.uint8]:
        out = self._plant.crops()
        self.covered.append([float(v) for v in self._plant.occlusion])
        return out

    def end_exposure(self) -> NDArray[np.uint8]:
        """An exposure while moving: its crops, and its capture's covered fractions."""
        out = self._plant.end_exposure()
        self.covered.append([float(v) for v in self._plant.occlusion])
        return out

    def __getattr__(self, name: str) -> Any:
        return getattr(self._plant, name)


def _trial(
    card: Card,
    plant: Plant,
    arm: Arm,
    draw: Draw,
    models: Mapping[str, Any],
    settings: ExperimentSettings,
) -> Trial:
    l = plant.l  # noqa: E741
    start = plant.nominal_hole + draw.offset - l * card.robot.approach_height
    plant.reset(start)
    # Everything the controller gets is the cell's belief: the nominal hole and direction,
    # the models' nominal geometry; the search centre is below the start (hole + offset).
    controller = build_chain(arm, card, plant, settings, models)
    probe = _CoverageProbe(plant)
    outcome = run_controller(
        cast(DrivenPlant, probe),
        controller,
        start=start,
        max_time=settings.max_time,
        record=False,
        control_period=settings.control_period,
    )
    truth = plant.true_success_tcp  # evaluation only, after the run
    found = outcome.success_position
    handover = outcome.info.get("handover") if arm.positioning else None
    handed = None if handover is None else np.asarray(handover, dtype=np.float64)
    servo_info = outcome.info.get("servo")
    return Trial(
        component=card.name,
        arm=arm.name,
        index=draw.index,
        offset=[float(v) for v in draw.offset],
        variation_seed=draw.variation_seed,
        success=outcome.success,
        timed_out=outcome.timed_out,
        attempts=outcome.attempts,
        insertion_time=outcome.time.total,
        breakdown={k: v for k, v in outcome.time.as_dict().items() if k != "total"},
        retrospective_initial_error=(
            None if found is None else in_plane_distance(found - start, l)
        ),
        true_initial_error=in_plane_distance(truth - start, l),
        retrospective_residual=(
            None if handed is None or found is None else in_plane_distance(found - handed, l)
        ),
        true_residual=None if handed is None else in_plane_distance(truth - handed, l),
        servo_corrections=(
            []
            if not isinstance(servo_info, dict)
            else [float(np.linalg.norm(e)) for e in servo_info.get("corrections", [])]
        ),
        world=settings.world,
        covered=probe.covered,
    )


# --- the timing model ----------------------------------------------------------------


def _card_timing(
    card: Card,
    arms: Sequence[Arm],
    models: ArmModels,
    settings: ExperimentSettings,
    plant_factory: PlantFactory,
) -> list[Timing]:
    """The sentences of ``card``'s timing model, from the controllers the trials build."""
    plant = plant_factory(card, no_variation(card, settings.world))
    motion = MotionLimits.from_card(card)
    v = card.variation
    sentences: list[Timing] = [
        (
            "Simulated time of the MuJoCo plant, the same for every arm: the physics steps every"
            " {dt}, the controllers tick every {period}; straight TCP moves follow trapezoidal"
            " profiles at up to {speed} and {acceleration}; an image capture holds the robot"
            " for the exposure of {exposure} (all cameras together).",
            {
                "dt": quantity(plant.timestep, "ms"),
                "period": quantity(settings.control_period, "ms"),
                "speed": quantity(motion.max_speed, "mm/s"),
                "acceleration": quantity(motion.max_acceleration, "mm/s²"),
                "exposure": quantity(card.robot.exposure_time, "ms"),
            },
        )
    ]
    seen: set[str] = set()
    for arm in arms:
        chain = build_chain(arm, card, plant, settings, models.get(arm.name, {}))
        for name, controller in chain.stages:
            if name not in seen:
                seen.add(name)
                sentences.append(stage_timing(name, controller))
        if arm.search not in seen:
            seen.add(arm.search)
            sentences.append(stage_timing(arm.search, chain.make_search(plant.nominal_hole)))
    sentences.append(_world_timing(card, settings.world))
    sentences.append(
        (
            "Initial errors uniform in a {radius} disc on top of the plant's own variation:"
            " grasp offset up to {grasp}, board offset up to {board}, bent pins up to {bent},"
            " lighting gain {gain}, camera calibration error up to {cam_pos} and {cam_rot}."
            " A trial not inserted after {max_time} counts as failed, with that time.",
            {
                "radius": quantity(settings.initial_error_radius, "mm"),
                "grasp": quantity(v.grasp_offset, "mm"),
                "board": quantity(v.board_offset, "mm"),
                "bent": quantity(v.bent_pin, "mm"),
                "gain": f"{v.light_gain[0]:.4g}–{v.light_gain[1]:.4g}",
                "cam_pos": quantity(v.camera_position_error, "mm"),
                "cam_rot": quantity(math.degrees(v.camera_rotation_error), "deg"),
                "max_time": quantity(settings.max_time, "s"),
            },
        )
    )
    return sentences


def _world_timing(card: Card, world_text: str) -> Timing:
    """The sentence stating the world of conditions the trials ran in, from the card's ranges."""
    world = parse_world(world_text)
    if not world.active:
        return ("The world is the clean one ({world}): no conditions.", {"world": world.name})
    r = effective_ranges(card, world)
    fields = {
        "world": world.name,
        "how": "at" if world.extreme else "drawn within",
        "yaw": f"{math.degrees(r.yaw):.4g} deg",
        "tilt": f"{math.degrees(r.tilt):.4g} deg",
        "height": quantity(r.height, "mm"),
        "lights": f"{r.lights:.4g}",
        "shadows": f"{r.shadows:.4g}",
        "read": f"{r.noise.read:.4g}",
        "shot": f"{r.noise.shot:.4g}",
        "occluders": f"{r.occluders:.4g}",
        "clutter": str(r.clutter),
    }
    return (
        "Conditions of the world {world}, {how} the card's ranges scaled by its strengths:"
        " the part turns by up to {yaw} about l and tilts by up to {tilt} in the gripper,"
        " the board sits up to {height} off its nominal height; per capture, local lights of"
        " up to {lights} diffuse intensity, a shadow-casting key light of {shadows}, sensor"
        " read noise up to sigma {read} grey levels with shot noise {shot} per level, and"
        " occluders covering up to {occluders} of a crop; {clutter} components of clutter"
        " around the hole.",
        fields,
    )


def _merge(values: dict[str, str]) -> str:
    """One value where every card has it, else each value with its cards."""
    groups: dict[str, list[str]] = {}
    for card, value in values.items():
        groups.setdefault(value, []).append(card)
    if len(groups) == 1:
        return next(iter(groups))
    return ", ".join(f"{value} ({'/'.join(cards)})" for value, cards in groups.items())


def timing_model(
    cards: Sequence[Card],
    arms: Sequence[Arm],
    models: Mapping[str, ArmModels],
    settings: ExperimentSettings,
    plant_factory: PlantFactory = Plant,
) -> str:
    """One paragraph stating the timing model of the run, every figure read off the cards,
    the settings and the controllers as the trials build them (``models``: per card name, as
    :func:`run_component` gets them)."""
    if not cards:
        raise ExperimentError("no card to state a timing model for")
    per_card = {
        c.name: _card_timing(c, arms, models.get(c.name, {}), settings, plant_factory)
        for c in cards
    }
    first = next(iter(per_card.values()))
    text = []
    for k, (template, fields) in enumerate(first):
        merged = {
            key: _merge({card: s[k][1][key] for card, s in per_card.items()}) for key in fields
        }
        text.append(template.format(**merged))
    return " ".join(text)
