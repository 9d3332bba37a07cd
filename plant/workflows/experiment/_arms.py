"""Arms of the experiment: named methods, each a chain of controller stages and its models.

An :class:`Arm` is a name, a chain of stage names — positioning stages, then
one search — and a model reference for every stage that takes one::

    Arm("vs", ("servo", "spiral"), {"servo": "CARD@deployed"})
    Arm("no vs", ("spiral",))

``CARD`` at the start of a reference stands for the card the trial runs on
(``CARD@deployed`` is ``LED@deployed`` on LED).  On the command line an arm
is written ``NAME: STAGE[(REF)] > ... > SEARCH``, e.g.
``"vs: servo(CARD@deployed) > spiral"`` (:meth:`Arm.parse`).  Every arm of a
run inserts on the same draws (initial error and plant variation per trial
index).

A stage is an entry of :data:`POSITIONING_STAGES` (it moves the TCP and hands
over where it ends: ``servo``) or of :data:`SEARCH_STAGES` (it ends the
chain: ``spiral``), with its builder, its model loader if it takes a model,
and the sentence of the timing model it contributes.  A new kind of stage is
a new entry; a new variant of a model is a new reference.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from plant.cell.controllers import Controller, SpiralSearch
from plant.cell.controllers.chain import Chain
from plant.cell.controllers.continuous import ContinuousServo
from plant.cell.controllers.servo import VisualServo
from plant.cell.loop import VERIFY_DEPTH, DrivenPlant
from plant.cell.servo_model import ServoModel, load_servo
from plant.errors import ExperimentError
from plant.workflows.experiment._settings import ExperimentSettings, quantity
from vsdata.cards import Card
from vsdata.types import FloatArray

CARD = "CARD"
"""Placeholder for the trial's card at the start of a model reference."""

Timing = tuple[str, dict[str, str]]
"""A sentence of the timing model (a ``str.format`` template) and its fields for one card."""


@dataclass(frozen=True)
class StageContext:
    """What a stage is built from: the card, the trial's plant, the settings, its model."""

    card: Card
    plant: DrivenPlant
    settings: ExperimentSettings
    model: Any = None  # what the stage's loader returned; None for a stage without a model


@dataclass(frozen=True)
class PositioningStage:
    """A stage that moves the TCP and hands over where it ends (the servo, a pose stage)."""

    name: str
    build: Callable[[StageContext], Controller]
    timing: Callable[[Controller], Timing]
    load: Callable[[str, str | os.PathLike[str] | None, Card], Any] | None = None
    """Loads a model reference for a card (None: the stage takes no model); the result must
    have a ``ref`` (the resolved reference)."""


@dataclass(frozen=True)
class SearchStage:
    """The stage that ends a chain: a search around a centre on the contact plane."""

    name: str
    build: Callable[[StageContext, FloatArray], Controller]
    timing: Callable[[Controller], Timing]


def _build_servo(ctx: StageContext) -> Controller:
    model: ServoModel = ctx.model
    return VisualServo.from_regressor(
        model.regressor,
        model.geometry,
        ctx.card,
        l=ctx.plant.l,
        contact_plane=ctx.plant.nominal_hole,
        n_iters=ctx.settings.n_iters,
        inference_time=ctx.settings.inference_time,
        servo_height=ctx.settings.servo_height,
    )


def _load_servo(ref: str, registry: str | os.PathLike[str] | None, card: Card) -> ServoModel:
    model = load_servo(ref, registry)
    model.require_card(card)
    return model


def _servo_timing(controller: Controller) -> Timing:
    assert isinstance(controller, VisualServo)
    inference = (
        "the measured wall time of each forward pass"
        if controller.inference_time is None
        else f"{quantity(controller.inference_time, 'ms')} per forward pass"
    )
    return (
        "The servo descends to {servo_height} above the contact plane and runs {n_iters}"
        " iterations; each capture holds the robot for the exposure, each inference for"
        " {inference}.",
        {
            "servo_height": quantity(controller.servo_height, "mm"),
            "n_iters": str(controller.n_iters),
            "inference": inference,
        },
    )


def _build_continuous(ctx: StageContext) -> Controller:
    model: ServoModel = ctx.model
    return ContinuousServo.from_regressor(
        model.regressor,
        model.geometry,
        ctx.card,
        l=ctx.plant.l,
        contact_plane=ctx.plant.nominal_hole,
        end_height=ctx.settings.servo_height,
        capture_band=max(ctx.card.collection.offset_depth, ctx.settings.servo_height),
        inference_time=ctx.settings.inference_time,
    )


def _continuous_timing(controller: Controller) -> Timing:
    assert isinstance(controller, ContinuousServo)
    c = controller
    inference = (
        "the measured wall time of each forward pass"
        if c.inference_time is None
        else f"{quantity(c.inference_time, 'ms')} per forward pass"
    )
    return (
        "The continuous servo moves straight towards {end_height} above the contact plane"
        " and captures while moving (the first capture once below {band}, the next ones once"
        " within {close} of the target; each exposure the mean of the card's sub-frames"
        " along the moving TCP, charged to no category); each estimate, available"
        " {inference} after its exposure, corrects the target relative to the TCP at"
        " mid-exposure, estimates within {agree} of it averaged; it stops at rest on the"
        " target once {min_agree} close estimates agree and the last moved it by less than"
        " {threshold}, after {max_captures} estimates, or {budget} after its start.",
        {
            "end_height": quantity(c.end_height, "mm"),
            "band": quantity(c.capture_band, "mm"),
            "close": quantity(c.close_radius, "mm"),
            "inference": inference,
            "agree": quantity(c.agree_radius, "mm"),
            "min_agree": str(c.min_agree),
            "threshold": quantity(c.stop_threshold, "mm"),
            "max_captures": str(c.max_captures),
            "budget": quantity(c.time_budget, "s"),
        },
    )


def _build_spiral(ctx: StageContext, centre: FloatArray) -> Controller:
    return SpiralSearch.from_card(
        ctx.card,
        centre,
        ctx.plant.l,
        tolerance=ctx.settings.tolerance,
        height_range=getattr(ctx.plant, "board_height_range", None),
    )


def _spiral_timing(controller: Controller) -> Timing:
    assert isinstance(controller, SpiralSearch)
    s = controller
    return (
        "The spiral search attempts the nodes of a hex grid of {tolerance} tolerance out to"
        " {radius}: each attempt moves to {hop} above the node, descends at full speed to"
        " {guard} above the contact plane, then at {descent_speed} up to {depth} past it, and"
        " stops on {contact_force} of contact force (braking at {braking}); a miss dwells"
        " {dwell}.{faster}",
        {
            "tolerance": quantity(s.tolerance, "mm"),
            "radius": quantity(s.search_radius, "mm"),
            "hop": quantity(s.hop_height, "mm"),
            "guard": quantity(s.guard_height, "mm"),
            "descent_speed": quantity(s.descent_speed, "mm/s"),
            "depth": quantity(s.descent_depth, "mm"),
            "contact_force": quantity(s.contact_force, "N"),
            "braking": quantity(s.motion.max_acceleration, "mm/s²"),
            "dwell": quantity(s.dwell_time, "ms"),
            "faster": _descent_options(s),
        },
    )


def _descent_options(s: SpiralSearch) -> str:
    """The faster-descent options of a search, as sentences ('' where none is on)."""
    out = []
    if s.in_hole_speed is not None:
        out.append(
            f" Past {quantity(s.entry_depth, 'mm')} below the lowest board without contact"
            f" (the pins in their holes) it goes on at {quantity(s.in_hole_speed, 'mm/s')}."
        )
    if s.declare_depth is not None:
        out.append(
            f" It declares the insertion {quantity(s.declare_depth, 'mm')} below the lowest"
            " board with the force under the limit, which counts only where the plant's"
            f" pin tips are then more than {quantity(VERIFY_DEPTH, 'mm')} below its board top."
        )
    if s.direct_descent:
        out.append(" After a positioning stage the first attempt descends from where it ended.")
    return "".join(out)


POSITIONING_STAGES: dict[str, PositioningStage] = {
    "servo": PositioningStage("servo", _build_servo, _servo_timing, _load_servo),
    "continuous": PositioningStage(
        "continuous", _build_continuous, _continuous_timing, _load_servo
    ),
}
"""Stages that position the TCP before the search, by name."""

SEARCH_STAGES: dict[str, SearchStage] = {
    "spiral": SearchStage("spiral", _build_spiral, _spiral_timing),
}
"""Stages that end a chain, by name."""


_STAGE = re.compile(r"^\s*([A-Za-z][\w-]*)\s*(?:\(\s*([^()\s]+)\s*\))?\s*$")
"""One stage of an arm's spec: ``NAME`` or ``NAME(MODEL_REF)``."""


def _known() -> str:
    return (
        f"positioning stages: {', '.join(POSITIONING_STAGES)}; searches: {', '.join(SEARCH_STAGES)}"
    )


@dataclass(frozen=True)
class Arm:
    """A named method: positioning stages then a search, and the model of each stage."""

    name: str
    chain: tuple[str, ...]
    models: Mapping[str, str] = field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "chain", tuple(self.chain))
        object.__setattr__(self, "models", dict(self.models))
        where = f"arm {self.name!r}"
        if not self.name.strip() or self.name != self.name.strip() or ":" in self.name:
            raise ExperimentError(
                f"arm name {self.name!r}: must be non-empty, without ':' or outer spaces"
            )
        if not self.chain:
            raise ExperimentError(f"{where}: the chain names no stage")
        *positioning, search = self.chain
        if search not in SEARCH_STAGES:
            raise ExperimentError(
                f"{where}: the chain must end with a search, not {search!r} ({_known()})"
            )
        for stage in positioning:
            if stage not in POSITIONING_STAGES:
                raise ExperimentError(f"{where}: unknown positioning stage {stage!r} ({_known()})")
        if len(set(self.chain)) != len(self.chain):
            raise ExperimentError(f"{where}: a stage appears twice in {' > '.join(self.chain)}")
        for stage, ref in self.models.items():
            if stage not in self.chain:
                raise ExperimentError(f"{where}: a model for {stage!r}, which is not in the chain")
            if stage in SEARCH_STAGES or POSITIONING_STAGES[stage].load is None:
                raise ExperimentError(f"{where}: stage {stage!r} takes no model (got {ref!r})")
            if not ref or any(c.isspace() for c in ref):
                raise ExperimentError(f"{where}: bad model reference {ref!r} for {stage!r}")
        for stage in positioning:
            if POSITIONING_STAGES[stage].load is not None and stage not in self.models:
                raise ExperimentError(
                    f"{where}: stage {stage!r} needs a model, e.g. {stage}({CARD}@deployed)"
                )

    @property
    def positioning(self) -> tuple[str, ...]:
        """The stages before the search."""
        return self.chain[:-1]

    @property
    def search(self) -> str:
        """The search that ends the chain."""
        return self.chain[-1]

    @property
    def spiral_only(self) -> bool:
        """The chain is the spiral search alone (the baseline of the speed-ups)."""
        return self.chain == ("spiral",)

    def model_ref(self, stage: str, card: str) -> str:
        """The reference of ``stage``'s model on ``card`` (``CARD`` replaced by its name)."""
        ref = self.models[stage]
        if ref == CARD or ref.startswith((f"{CARD}@", f"{CARD}/")):
            return card + ref[len(CARD) :]
        return ref

    def spec(self) -> str:
        """The arm as :meth:`parse` reads it."""
        stages = [f"{s}({self.models[s]})" if s in self.models else s for s in self.chain]
        return f"{self.name}: {' > '.join(stages)}"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"name": self.name, "chain": list(self.chain), "models": dict(self.models)}

    @classmethod
    def parse(cls, spec: str) -> Arm:
        """``"NAME: STAGE[(REF)] > ... > SEARCH"``, e.g. ``"vs: servo(CARD@deployed) > spiral"``."""
        name, sep, chain = spec.partition(":")
        if not sep:
            raise ExperimentError(
                f"arm {spec!r}: write NAME: STAGE[(MODEL)] > ... > SEARCH,"
                " e.g. 'vs: servo(CARD@deployed) > spiral'"
            )
        stages: list[str] = []
        models: dict[str, str] = {}
        for token in chain.split(">"):
            m = _STAGE.match(token)
            if m is None:
                raise ExperimentError(f"arm {spec!r}: cannot read the stage {token.strip()!r}")
            stages.append(m.group(1))
            if m.group(2) is not None:
                models[m.group(1)] = m.group(2)
        return cls(name.strip(), tuple(stages), models)


DEFAULT_ARMS: tuple[Arm, ...] = (
    Arm("vs", ("servo", "spiral"), {"servo": f"{CARD}@deployed"}),
    Arm("no vs", ("spiral",)),
)
"""The two methods of the paper's Table I."""


def check_arms(arms: Sequence[Arm]) -> None:
    """Raise :class:`ExperimentError` unless ``arms`` is non-empty with unique names."""
    if not arms:
        raise ExperimentError("no arm to run")
    names = [a.name for a in arms]
    if len(set(names)) != len(names):
        raise ExperimentError(f"arm names must be unique, got {names}")


ArmModels = dict[str, dict[str, Any]]
"""Per arm name, the loaded model of each of its stages that takes one (for one card)."""


def load_models(
    arms: Sequence[Arm], card: Card, registry: str | os.PathLike[str] | None
) -> ArmModels:
    """Every model the arms need on ``card``, each reference loaded once."""
    loaded: dict[str, Any] = {}
    out: ArmModels = {}
    for arm in arms:
        out[arm.name] = {}
        for stage in arm.models:
            ref = arm.model_ref(stage, card.name)
            if ref not in loaded:
                load = POSITIONING_STAGES[stage].load
                assert load is not None  # Arm checked it
                loaded[ref] = load(ref, registry, card)
            out[arm.name][stage] = loaded[ref]
    return out


def resolved_refs(models: ArmModels) -> dict[str, dict[str, str]]:
    """Per arm, each stage's resolved model reference (``LED/3``)."""
    return {
        arm: {stage: str(getattr(m, "ref", m)) for stage, m in by.items()}
        for arm, by in models.items()
    }


def build_chain(
    arm: Arm,
    card: Card,
    plant: DrivenPlant,
    settings: ExperimentSettings,
    models: Mapping[str, Any],
) -> Chain:
    """The controller of ``arm`` for one trial on ``plant`` (``models``: its stages' models)."""
    stages: list[tuple[str, Controller]] = []
    for name in arm.positioning:
        ctx = StageContext(card, plant, settings, models.get(name))
        if POSITIONING_STAGES[name].load is not None and ctx.model is None:
            raise ExperimentError(f"arm {arm.name!r}: no model loaded for {name!r}")
        stages.append((name, POSITIONING_STAGES[name].build(ctx)))
    search = SEARCH_STAGES[arm.search]
    ctx = StageContext(card, plant, settings)
    return Chain(stages, lambda centre: search.build(ctx, centre), plant.l, plant.nominal_hole)


def stage_timing(name: str, controller: Controller) -> Timing:
    """The timing sentence of stage ``name`` as built."""
    if name in POSITIONING_STAGES:
        return POSITIONING_STAGES[name].timing(controller)
    return SEARCH_STAGES[name].timing(controller)
