"""Component cards: one TOML file per component, the single source of truth.

``load_card("LED")`` finds ``cards/LED.toml``; ``load_card("path/to/X.toml")``
reads that file.  Quantities carry their units (``"0.9 mm"``) and come out in
SI units (metres, radians, seconds).  Every problem — a missing field, a wrong
unit or type, a negative clearance, an unknown key — raises one
:class:`~vsdata.errors.CardError` naming the file, the field and what is wrong.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vsdata import _camera_fit, _units
from vsdata.errors import CardError, PerturbError
from vsdata.perturb import DEFAULT_SHARE, PerturbSettings

CARDS_ENV = "PEGVS_CARDS"
"""Environment variable naming a directory of cards searched before the built-in ones."""

BUILTIN_CARDS = ("PH", "LED", "C1", "DSUB", "C2")

Colour = tuple[float, float, float, float]


@dataclass(frozen=True)
class Pins:
    """The pins (pegs) of the component, in the part frame centred on the pin pattern."""

    count: int
    layout: str  # "row" | "staggered" (two rows, the second shifted by half a pitch)
    pitch: float
    row_pitch: float
    diameter: float
    length: float
    colour: Colour

    def positions(self) -> NDArray[np.float64]:
        """In-plane pin positions ``[count, 2]`` (x, y), centred on their mean."""
        if self.layout == "row":
            xy = np.array([[i * self.pitch, 0.0] for i in range(self.count)])
        else:
            first = (self.count + 1) // 2
            row0 = [[i * self.pitch, 0.0] for i in range(first)]
            row1 = [[(i + 0.5) * self.pitch, -self.row_pitch] for i in range(self.count - first)]
            xy = np.array(row0 + row1)
        out: NDArray[np.float64] = xy - xy.mean(axis=0)
        return out


@dataclass(frozen=True)
class Body:
    """The component's body above the pins."""

    shape: str  # "box" | "cylinder" | "dome" (a cylinder with a hemispherical top)
    size: tuple[float, float, float]  # x, y, z extent
    colour: Colour
    standoff: float  # gap between body bottom and board top when seated


@dataclass(frozen=True)
class Hole:
    """The plated through-holes of the board."""

    diameter: float
    pad_diameter: float
    board_thickness: float


@dataclass(frozen=True)
class VariationRanges:
    """Ranges of the per-insertion variation of the plant (the drawn values are
    :class:`plant.sim.variation.Variation`)."""

    grasp_offset: float  # radius of the in-plane grasp offset (uniform in a disc)
    board_offset: float  # radius of the in-plane board placement error
    bent_pin: float  # largest in-plane deflection of a pin tip
    light_gain: tuple[float, float]
    camera_position_error: float
    camera_rotation_error: float


@dataclass(frozen=True)
class Cameras:
    """Placement and crop of the cameras looking at the insertion."""

    azimuths: tuple[float, ...]
    elevation: float
    distance: float
    fovy: float
    image_size: tuple[int, int]  # width, height of the rendered image
    crop_side: float  # side of the crop at the hole, metres
    resolution: int  # r, crop pixels fed to the network
    oversample: int
    shadows: bool
    subframes: int = 1  # renders averaged over an exposure taken while the TCP moves (blur)

    @property
    def count(self) -> int:
        """Number of cameras."""
        return len(self.azimuths)


@dataclass(frozen=True)
class Robot:
    """The motion primitive and timing model of the robot cell."""

    max_speed: float
    max_acceleration: float
    approach_height: float
    exposure_time: float
    contact_force: float  # force along l that signals surface contact
    # The guarded descent (optional keys; None: the search's defaults, today's descent).
    guard_height: float | None = None  # stand-off above the contact plane: fast down to it
    descent_speed: float | None = None  # guarded speed from the stand-off onto the board
    in_hole_speed: float | None = None  # speed once the pins are past the board top (None: guarded)
    entry_depth: float | None = None  # past the contact plane at the guarded speed first
    declare_depth: float | None = None  # declare inserted this far past it (None: the detector)
    direct_descent: bool = False  # a search after a positioning stage descends from its end
    # Optional (the eye-in-hand stage turns the TCP): angular speed and acceleration limits.
    max_angular_speed: float = math.radians(30.0)  # rad/s
    max_angular_acceleration: float = math.radians(300.0)  # rad/s^2


@dataclass(frozen=True)
class Collection:
    """Self-supervised collection after each successful insertion."""

    insertions: int
    samples: int
    offset_radius: float
    offset_depth: float
    search_tolerance: float
    search_radius: float
    centring_resolution: float  # metres; 0: the label is the raw success position
    # optional: the configure loop's first training waits for this many insertions
    # (None: half of ``insertions``, plant.workflows.configure.default_min_insertions)
    first_training: int | None = None


@dataclass(frozen=True)
class Augment:
    """Label-preserving augmentation of crops during training."""

    translate: float  # metres, whole-crop shift (peg and hole move together)
    mirror: bool  # horizontal flip with y -> -y
    colour_gain: float  # per-channel gain in [1 - g, 1 + g]


@dataclass(frozen=True)
class Training:
    """Training settings of the component's regressor."""

    arch: str
    learning_rate: float
    batch_size: int
    max_epochs: int
    patience: int
    val_fraction: float
    test_fraction: float  # held out from training and selection; decides the deploy gate
    seed: int
    augment: Augment
    # [training.perturb], optional: the paper's image perturbations (vsdata.perturb) applied
    # on the fly to training crops; None (no section): none
    perturb: PerturbSettings | None = None
    # optional: CPUs a training takes (Ray's num_cpus for it, its torch/OpenMP threads;
    # None: one on Ray, min(2, cores) in one process) and where it runs (auto, cpu, cuda)
    cpus: int | None = None
    device: str = "auto"


DEFAULT_TEST_FRACTION = 0.1
"""``[training] test_fraction`` of a card that has none: cards written before the test split
existed (and the cards inside FMUs exported then) keep loading, holding out this share."""

DEVICES = ("auto", "cpu", "cuda")
"""Where a training may run: ``auto`` (CUDA where torch sees a GPU, else the CPU), or either."""


@dataclass(frozen=True)
class Deploy:
    """The deploy gate: the largest validation error (mm) allowed for the ``deployed`` alias."""

    gate_fraction: float  # of the clearance


@dataclass(frozen=True)
class NoiseRanges:
    """``[conditions.noise]``: the camera's sensor noise at full strength (grey levels of 8 bits).

    Applied by :mod:`plant.sim.conditions` to every rendered image before it is cropped."""

    read: float = 0.0  # read-noise sigma, grey levels
    shot: float = 0.0  # shot-noise variance per grey level of signal (sigma^2 = shot * I)
    gain: float = 0.0  # gain jitter per capture and camera, relative (+-)
    defocus: float = 0.0  # largest blend towards a 3x3 binomial blur (0..1) per capture


@dataclass(frozen=True)
class ConditionRanges:
    """``[conditions]``: the ranges of the plant's disturbances (:mod:`plant.sim.conditions`).

    Optional in a card: absent, every range is zero and the plant is the clean world of the
    first Table I.  A world's strength of a condition is a fraction of its range here."""

    yaw: float = 0.0  # radians: the part turns in the gripper about l, within +-yaw
    tilt: float = 0.0  # radians: and tilts about an in-plane axis by up to this
    height: float = 0.0  # metres: board height error along l, within +-height
    lights: float = 0.0  # peak diffuse intensity of each extra local light (key light: 0.65)
    shadows: float = 0.0  # diffuse intensity of the shadow-casting key light
    noise: NoiseRanges = NoiseRanges()
    occluders: float = 0.0  # the largest fraction of a crop an occluder covers
    clutter: int = 0  # components placed around the hole (with traces and silkscreen text)

    @property
    def any(self) -> bool:
        """Whether any range is non-zero."""
        return self != ConditionRanges()


@dataclass(frozen=True)
class EyeInHand:
    """``[eye_in_hand]``: a wide-angle camera on the TCP flange for the coarse 6-DOF stage
    (Bateux et al.), looking along ``l`` with its image x along the TCP's +x turned by ``yaw``.

    The reference pose ``r0``: the TCP over the nominal hole with the camera ``height``
    above the board top.  The one-image dataset's views are ``resolution`` px squares of
    the ``image_size`` render."""

    offset: tuple[float, float, float]  # camera centre from the TCP, TCP frame, metres
    yaw: float  # image x from the TCP's +x about the optical axis, radians
    fovy: float  # radians, the full image height
    image_size: tuple[int, int]  # width, height of the render (square)
    resolution: int  # side of the dataset's views, px
    height: float  # camera above the board top at r0, metres
    # the pose regressor's deploy gate on the fine draw's held-out views
    gate_translation: float = 0.3e-3  # lateral RMSE, metres
    gate_rotation: float = math.radians(0.3)  # rotation RMSE, radians
    # the pose regressor's training, where it differs from [training] (models.pose):
    keypoints: int = 0  # soft-argmax keypoints of the compact backbone (0: none)
    learning_rate: float | None = None  # None: [training] learning_rate
    warmup_epochs: float = 0.0  # the learning rate's linear ramp from 0


@dataclass(frozen=True)
class Card:
    """A validated component card."""

    name: str
    description: str
    path: Path
    pins: Pins
    body: Body
    hole: Hole
    variation: VariationRanges
    cameras: Cameras
    robot: Robot
    collection: Collection
    training: Training
    deploy: Deploy
    # [conditions], optional: the plant's disturbances (plant.sim.conditions); absent: zero
    conditions: ConditionRanges = ConditionRanges()
    # [eye_in_hand], optional: the coarse stage's camera on the flange; absent: none
    eye_in_hand: EyeInHand | None = None

    @property
    def clearance(self) -> float:
        """Hole diameter minus pin diameter, metres: the real insertion tolerance."""
        return self.hole.diameter - self.pins.diameter

    @property
    def gate_threshold(self) -> float:
        """Deploy-gate threshold on the validation in-plane error, metres."""
        return self.deploy.gate_fraction * self.clearance

    def fingerprint(self) -> str:
        """sha256 of the card file's bytes, recorded with datasets and models."""
        import hashlib

        return hashlib.sha256(self.path.read_bytes()).hexdigest()


# --- schema -----------------------------------------------------------------

Parser = Callable[[Any], Any]


def _quantity(dimension: str, positive: bool = True, allow_zero: bool = False) -> Parser:
    def parse(value: Any) -> float:
        number = _units.parse_quantity(value, dimension)
        if not math.isfinite(number):
            raise ValueError("must be finite")
        if positive and (number < 0 or (number == 0 and not allow_zero)):
            sign = "non-negative" if allow_zero else "positive"
            raise ValueError(f"must be {sign}, got {value!r}")
        return number

    return parse


def _integer(minimum: int) -> Parser:
    def parse(value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"expected an integer, got {value!r}")
        if value < minimum:
            raise ValueError(f"must be at least {minimum}, got {value}")
        return value

    return parse


def _number(lo: float, hi: float) -> Parser:
    def parse(value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"expected a number, got {value!r}")
        if not (lo <= value <= hi):
            raise ValueError(f"must lie in [{lo}, {hi}], got {value}")
        return float(value)

    return parse


def _choice(*choices: str) -> Parser:
    def parse(value: Any) -> str:
        if value not in choices:
            raise ValueError(f"must be one of {', '.join(choices)}; got {value!r}")
        return str(value)

    return parse


def _text(value: Any) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ValueError(f"expected a non-empty string, got {value!r}")
    return value


def _boolean(value: Any) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"expected true or false, got {value!r}")
    return value


def _colour(value: Any) -> Colour:
    if (
        not isinstance(value, list)
        or len(value) not in (3, 4)
        or not all(isinstance(c, int | float) and not isinstance(c, bool) for c in value)
        or not all(0.0 <= c <= 1.0 for c in value)
    ):
        raise ValueError(f"expected [r, g, b] or [r, g, b, a] in 0..1, got {value!r}")
    rgba = [float(c) for c in value] + ([1.0] if len(value) == 3 else [])
    return (rgba[0], rgba[1], rgba[2], rgba[3])


def _list_of(item: Parser, length: int | None = None, min_length: int = 1) -> Parser:
    def parse(value: Any) -> tuple[Any, ...]:
        if not isinstance(value, list):
            raise ValueError(f"expected a list, got {value!r}")
        if length is not None and len(value) != length:
            raise ValueError(f"expected {length} entries, got {len(value)}")
        if len(value) < min_length:
            raise ValueError(f"expected at least {min_length} entries, got {len(value)}")
        out = []
        for i, entry in enumerate(value):
            try:
                out.append(item(entry))
            except (ValueError, _units.UnitError) as exc:
                raise ValueError(f"entry {i}: {exc}") from None
        return tuple(out)

    return parse


_LENGTH = _quantity(_units.LENGTH)
_LENGTH0 = _quantity(_units.LENGTH, allow_zero=True)
_ANGLE0 = _quantity(_units.ANGLE, allow_zero=True)

_SCHEMA: dict[str, dict[str, Parser]] = {
    "component": {"name": _text, "description": _text},
    "pins": {
        "count": _integer(1),
        "layout": _choice("row", "staggered"),
        "pitch": _LENGTH,
        "row_pitch": _LENGTH0,
        "diameter": _LENGTH,
        "length": _LENGTH,
        "colour": _colour,
    },
    "body": {
        "shape": _choice("box", "cylinder", "dome"),
        "size": _list_of(_LENGTH, length=3),
        "colour": _colour,
        "standoff": _LENGTH0,
    },
    "hole": {"diameter": _LENGTH, "pad_diameter": _LENGTH, "board_thickness": _LENGTH},
    "variation": {
        "grasp_offset": _LENGTH0,
        "board_offset": _LENGTH0,
        "bent_pin": _LENGTH0,
        "light_gain": _list_of(_number(0.0, 10.0), length=2),
        "camera_position_error": _LENGTH0,
        "camera_rotation_error": _ANGLE0,
    },
    "cameras": {
        "azimuths": _list_of(_quantity(_units.ANGLE, positive=False), min_length=2),
        "elevation": _quantity(_units.ANGLE),
        "distance": _LENGTH,
        "fovy": _quantity(_units.ANGLE),
        "image_size": _list_of(_integer(16), length=2),
        "crop_side": _LENGTH,
        "resolution": _integer(8),
        "oversample": _integer(1),
        "shadows": _boolean,
        "subframes": _integer(1),
    },
    "robot": {
        "max_speed": _quantity(_units.SPEED),
        "max_acceleration": _quantity(_units.ACCELERATION),
        "approach_height": _LENGTH,
        "exposure_time": _quantity(_units.TIME, allow_zero=True),
        "contact_force": _quantity(_units.FORCE),
        "guard_height": _LENGTH,
        "descent_speed": _quantity(_units.SPEED),
        "in_hole_speed": _quantity(_units.SPEED),
        "entry_depth": _LENGTH0,
        "declare_depth": _LENGTH,
        "direct_descent": _boolean,
    },
    "collection": {
        "insertions": _integer(1),
        "samples": _integer(1),
        "offset_radius": _LENGTH0,
        "offset_depth": _LENGTH0,
        "search_tolerance": _LENGTH,
        "search_radius": _LENGTH,
        "centring_resolution": _LENGTH0,
        "first_training": _integer(3),
    },
    "training": {
        "arch": _text,
        "learning_rate": _number(1e-8, 1.0),
        "batch_size": _integer(1),
        "max_epochs": _integer(1),
        "patience": _integer(1),
        "val_fraction": _number(0.01, 0.9),
        "test_fraction": _number(0.0, 0.9),
        "seed": _integer(0),
        "augment": lambda v: v,  # validated as its own section below
    },
    "deploy": {"gate_fraction": _number(1e-6, 1.0)},
}

_OPTIONAL: dict[str, frozenset[str]] = {
    "cameras": frozenset({"subframes"}),
    "collection": frozenset({"first_training"}),
    "robot": frozenset(
        {
            "guard_height",
            "descent_speed",
            "in_hole_speed",
            "entry_depth",
            "declare_depth",
            "direct_descent",
        }
    ),
}
"""Keys a section may leave out (the dataclass default applies): cards written before them,
and the cards inside FMUs exported before, keep loading and behaving as they did."""

_AUGMENT: dict[str, Parser] = {
    "translate": _LENGTH0,
    "mirror": _boolean,
    "colour_gain": _number(0.0, 0.9),
}


def _perturb(source: str, raw: Any) -> PerturbSettings:
    """``[training.perturb]``: ``spec`` (required), ``share`` and ``photos`` (optional)."""
    name = "training.perturb"
    if not isinstance(raw, dict):
        raise CardError(source, name, "expected a table")
    known = ("spec", "share", "photos")
    unknown = sorted(set(raw) - set(known))
    if unknown:
        raise CardError(source, f"{name}.{unknown[0]}", f"unknown key (known: {', '.join(known)})")
    if "spec" not in raw:
        raise CardError(source, f"{name}.spec", "missing")
    values = {"spec": raw["spec"], "share": raw.get("share", DEFAULT_SHARE)}
    values["photos"] = raw.get("photos", "train")
    for key in ("spec", "photos"):
        try:
            _text(values[key])
        except ValueError as exc:
            raise CardError(source, f"{name}.{key}", str(exc)) from None
    try:
        share = _number(0.0, 1.0)(values["share"])
    except ValueError as exc:
        raise CardError(source, f"{name}.share", str(exc)) from None
    try:
        return PerturbSettings.parse(values["spec"], share, values["photos"])
    except PerturbError as exc:
        field = "share" if "share" in str(exc) else "spec"
        raise CardError(source, f"{name}.{field}", str(exc)) from None


MAX_CLUTTER = 12
"""The most components a card's ``[conditions] clutter`` may place around the hole."""

_CONDITIONS: dict[str, Parser] = {
    "yaw": _quantity(_units.ANGLE, allow_zero=True),
    "tilt": _quantity(_units.ANGLE, allow_zero=True),
    "height": _LENGTH0,
    "lights": _number(0.0, 2.0),
    "shadows": _number(0.0, 2.0),
    "occluders": _number(0.0, 0.5),
    "clutter": _integer(0),
}
_NOISE: dict[str, Parser] = {
    "read": _number(0.0, 50.0),
    "shot": _number(0.0, 4.0),
    "gain": _number(0.0, 0.5),
    "defocus": _number(0.0, 1.0),
}
_CONDITION_LIMITS = {
    "yaw": (math.radians(10.0), "10 deg"),
    "tilt": (math.radians(5.0), "5 deg"),
    "height": (1e-3, "1 mm"),
}


def _optional_section(
    source: str, name: str, raw: Any, schema: dict[str, Parser]
) -> dict[str, Any]:
    """A section whose keys are all optional (absent: the dataclass default)."""
    if not isinstance(raw, dict):
        raise CardError(source, name, "expected a table")
    unknown = sorted(set(raw) - set(schema))
    if unknown:
        raise CardError(
            source, f"{name}.{unknown[0]}", f"unknown key (known: {', '.join(sorted(schema))})"
        )
    values: dict[str, Any] = {}
    for key, value in raw.items():
        try:
            values[key] = schema[key](value)
        except (ValueError, _units.UnitError) as exc:
            raise CardError(source, f"{name}.{key}", str(exc)) from None
    return values


def _conditions(source: str, raw: Any) -> ConditionRanges:
    """``[conditions]`` (optional, every key optional) with its ``[conditions.noise]``."""
    if raw is None:
        return ConditionRanges()
    if not isinstance(raw, dict):
        raise CardError(source, "conditions", "expected a table")
    raw = dict(raw)
    noise_raw = raw.pop("noise", {})
    values = _optional_section(source, "conditions", raw, _CONDITIONS)
    noise = NoiseRanges(**_optional_section(source, "conditions.noise", noise_raw, _NOISE))
    for key, (limit, text) in _CONDITION_LIMITS.items():
        if values.get(key, 0.0) > limit:
            raise CardError(source, f"conditions.{key}", f"must be at most {text}")
    if values.get("clutter", 0) > MAX_CLUTTER:
        raise CardError(source, "conditions.clutter", f"must be at most {MAX_CLUTTER}")
    return ConditionRanges(**values, noise=noise)


def _training_fleet(source: str, raw: Any) -> dict[str, Any]:
    """The optional ``[training]`` keys ``cpus`` (an integer >= 1) and ``device`` (one of
    :data:`DEVICES`), taken out of ``raw``."""
    out: dict[str, Any] = {}
    if not isinstance(raw, dict):
        return out
    if "cpus" in raw:
        cpus = raw.pop("cpus")
        if isinstance(cpus, bool) or not isinstance(cpus, int) or cpus < 1:
            raise CardError(source, "training.cpus", f"expected an integer >= 1, got {cpus!r}")
        out["cpus"] = cpus
    if "device" in raw:
        device = raw.pop("device")
        if device not in DEVICES:
            raise CardError(
                source, "training.device", f"expected one of {', '.join(DEVICES)}, got {device!r}"
            )
        out["device"] = device
    return out


_EYE: dict[str, Parser] = {
    "offset": _list_of(_quantity(_units.LENGTH, positive=False), length=3),
    "yaw": _quantity(_units.ANGLE, positive=False),
    "fovy": _quantity(_units.ANGLE),
    "image_size": _list_of(_integer(16), length=2),
    "resolution": _integer(16),
    "height": _LENGTH,
    "gate_translation": _LENGTH,
    "gate_rotation": _quantity(_units.ANGLE),
    "keypoints": _integer(0),
    "learning_rate": _number(1e-8, 1.0),
    "warmup_epochs": _number(0.0, 1000.0),
}
_EYE_REQUIRED = ("offset", "yaw", "fovy", "image_size", "resolution", "height")
EYE_FOVY = (math.radians(20.0), math.radians(120.0))
"""The lenses ``[eye_in_hand] fovy`` may have (the coarse stage wants a wide one, 50-70 deg)."""
EYE_MAX_IMAGE = (1280, 1024)
"""The largest eye-in-hand render (the MJCF's offscreen buffer)."""


def _eye_in_hand(source: str, raw: Any) -> EyeInHand | None:
    """``[eye_in_hand]`` (optional): every key but the gate's required."""
    if raw is None:
        return None
    values = _optional_section(source, "eye_in_hand", raw, _EYE)
    for key in _EYE_REQUIRED:
        if key not in values:
            raise CardError(source, f"eye_in_hand.{key}", "missing")
    w, h = values["image_size"]
    if w != h:
        raise CardError(source, "eye_in_hand.image_size", f"must be square, got {w}x{h}")
    if w > min(EYE_MAX_IMAGE):
        raise CardError(source, "eye_in_hand.image_size", f"must be at most {min(EYE_MAX_IMAGE)}")
    if values["resolution"] > w:
        raise CardError(source, "eye_in_hand.resolution", f"must not exceed the image's {w} px")
    lo, hi = EYE_FOVY
    if not lo <= values["fovy"] <= hi:
        raise CardError(
            source,
            "eye_in_hand.fovy",
            f"must lie in [{math.degrees(lo):g}, {math.degrees(hi):g}] deg",
        )
    if values["offset"][2] <= 0:
        raise CardError(source, "eye_in_hand.offset", "the camera must sit above the TCP (z > 0)")
    values["offset"] = tuple(values["offset"])
    values["image_size"] = (w, h)
    return EyeInHand(**values)


def _robot_angular(source: str, raw: Any) -> tuple[float, float]:
    """The optional ``[robot]`` keys ``max_angular_speed`` and ``max_angular_acceleration``
    (absent: :class:`Robot`'s defaults), taken out of ``raw``."""
    out = {
        "max_angular_speed": Robot.max_angular_speed,
        "max_angular_acceleration": Robot.max_angular_acceleration,
    }
    if not isinstance(raw, dict):
        return out["max_angular_speed"], out["max_angular_acceleration"]
    for key, dim in (
        ("max_angular_speed", _units.ANGULAR_SPEED),
        ("max_angular_acceleration", _units.ANGULAR_ACCELERATION),
    ):
        if key in raw:
            try:
                out[key] = _quantity(dim)(raw.pop(key))
            except (ValueError, _units.UnitError) as exc:
                raise CardError(source, f"robot.{key}", str(exc)) from None
    return out["max_angular_speed"], out["max_angular_acceleration"]


def _check_eye_in_hand(source: str, card: Card) -> None:
    """An eye-in-hand reference pose that would put the part into the board."""
    eye = card.eye_in_hand
    if eye is not None and eye.height - eye.offset[2] < card.robot.approach_height:
        raise CardError(
            source,
            "eye_in_hand.height",
            "puts the TCP below the approach height at the reference pose"
            f" (height - offset z = {(eye.height - eye.offset[2]) * 1e3:.1f} mm)",
        )


def _section(source: str, name: str, raw: Any, schema: dict[str, Parser]) -> dict[str, Any]:
    if not isinstance(raw, dict):
        raise CardError(source, name, "expected a table")
    unknown = sorted(set(raw) - set(schema))
    if unknown:
        raise CardError(
            source, f"{name}.{unknown[0]}", f"unknown key (known: {', '.join(sorted(schema))})"
        )
    values: dict[str, Any] = {}
    optional = _OPTIONAL.get(name, frozenset())
    for key, parse in schema.items():
        field = f"{name}.{key}"
        if key not in raw:
            if key in optional:
                continue
            raise CardError(source, field, "missing")
        try:
            values[key] = parse(raw[key])
        except (ValueError, _units.UnitError) as exc:
            raise CardError(source, field, str(exc)) from None
    return values


def resolve_card_path(name_or_path: str | os.PathLike[str]) -> Path:
    """The file of a card given by name (``"LED"``) or by path."""
    text = os.fspath(name_or_path)
    as_path = Path(text)
    if as_path.suffix == ".toml" or os.sep in text or as_path.exists():
        if not as_path.is_file():
            raise CardError(text, "", "no such card file")
        return as_path
    search = []
    if os.environ.get(CARDS_ENV):
        search.append(Path(os.environ[CARDS_ENV]))
    # The built-in cards: the checkout's cards/ (the user's layout), which the wheel maps
    # into the package as vsdata/_cards (pyproject.toml, [tool.setuptools.package-dir]).
    packaged = Path(__file__).resolve().parent / "_cards"
    search.append(packaged if packaged.is_dir() else packaged.parent.parent / "cards")
    for folder in search:
        candidate = folder / f"{text}.toml"
        if candidate.is_file():
            return candidate
    known = sorted({p.stem for folder in search if folder.is_dir() for p in folder.glob("*.toml")})
    raise CardError(text, "", f"unknown card (known: {', '.join(known) or 'none'})")


def load_card(name_or_path: str | os.PathLike[str], *, check_cameras: bool = True) -> Card:
    """Load and validate a card by name or path.

    ``check_cameras=False`` skips the checks that the cameras can work
    (:func:`vsdata._camera_fit.check_camera_fit`: the image holds the crop,
    the error directions are not parallel, the pins span a pixel), for the
    helper that fits a card's cameras; everything else loads a card checked.
    """
    path = resolve_card_path(name_or_path)
    source = str(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise CardError(source, "", f"not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CardError(source, "", f"cannot read: {exc}") from None
    unknown = sorted(set(raw) - set(_SCHEMA) - {"conditions", "eye_in_hand"})
    if unknown:
        known = ", ".join([*_SCHEMA, "conditions", "eye_in_hand"])
        raise CardError(source, unknown[0], f"unknown section (known: {known})")
    conditions = _conditions(source, raw.get("conditions"))
    eye = _eye_in_hand(source, raw.get("eye_in_hand"))
    angular = _robot_angular(source, raw.get("robot"))
    training_raw = raw.get("training")
    perturb_raw = training_raw.pop("perturb", None) if isinstance(training_raw, dict) else None
    fleet = _training_fleet(source, training_raw)
    if isinstance(training_raw, dict):  # cards from before the test split keep loading
        training_raw.setdefault("test_fraction", DEFAULT_TEST_FRACTION)
    s = {name: _section(source, name, raw.get(name), schema) for name, schema in _SCHEMA.items()}
    augment = _section(source, "training.augment", s["training"].pop("augment"), _AUGMENT)
    perturb = _perturb(source, perturb_raw) if perturb_raw is not None else None
    s["cameras"]["image_size"] = tuple(s["cameras"]["image_size"])
    card = Card(
        name=s["component"]["name"],
        description=s["component"]["description"],
        path=path.resolve(),
        pins=Pins(**s["pins"]),
        body=Body(**s["body"]),
        hole=Hole(**s["hole"]),
        variation=VariationRanges(**s["variation"]),
        cameras=Cameras(**s["cameras"]),
        robot=Robot(
            **s["robot"], max_angular_speed=angular[0], max_angular_acceleration=angular[1]
        ),
        collection=Collection(**s["collection"]),
        training=Training(**s["training"], augment=Augment(**augment), perturb=perturb, **fleet),
        deploy=Deploy(**s["deploy"]),
        conditions=conditions,
        eye_in_hand=eye,
    )
    _check_consistency(source, card)
    _check_conditions(source, card)
    _check_eye_in_hand(source, card)
    if check_cameras:
        _camera_fit.check_camera_fit(source, card)
    return card


YAW_SHARE = 0.5
"""At its largest yaw a part's outermost pin may move by at most this share of clearance/2:
the rest is left to the grasp, the bent pins and the search grid."""


def _check_conditions(source: str, card: Card) -> None:
    """Condition ranges the plant cannot honour: a yaw that turns the outermost pin out of
    its hole, a board height error the approach cannot clear."""
    c = card.conditions
    if c.yaw > 0 and card.pins.count > 1:
        radius = float(np.max(np.hypot(*card.pins.positions().T)))
        shift = radius * math.sin(c.yaw)
        if shift > YAW_SHARE * card.clearance / 2:
            raise CardError(
                source,
                "conditions.yaw",
                f"{math.degrees(c.yaw):.3g} deg moves the outermost pin by {shift * 1e3:.3f} mm,"
                f" more than {YAW_SHARE} x clearance/2 ({YAW_SHARE * card.clearance / 2 * 1e3:.3f}"
                " mm): the part could not insert",
            )
    if c.height > 0 and 2 * c.height >= card.robot.approach_height:
        raise CardError(
            source, "conditions.height", "must be below half the robot's approach height"
        )


def _check_consistency(source: str, card: Card) -> None:
    if card.clearance <= 0:
        raise CardError(
            source,
            "hole.diameter",
            f"clearance is {card.clearance * 1e3:.3f} mm: the hole must be wider than the pin"
            f" ({card.pins.diameter * 1e3:.3f} mm)",
        )
    if card.hole.pad_diameter <= card.hole.diameter:
        raise CardError(source, "hole.pad_diameter", "must exceed hole.diameter")
    if card.pins.count > 1 and card.pins.pitch <= card.hole.pad_diameter * 0.5:
        raise CardError(source, "pins.pitch", "pitch too small for the pads")
    if card.pins.layout == "staggered" and card.pins.row_pitch <= 0:
        raise CardError(source, "pins.row_pitch", "a staggered layout needs a positive row pitch")
    if card.variation.light_gain[0] > card.variation.light_gain[1]:
        raise CardError(source, "variation.light_gain", "expected [low, high] with low <= high")
    resolution = card.collection.centring_resolution
    if resolution > 0 and resolution >= card.clearance / 2:
        raise CardError(
            source, "collection.centring_resolution", "must be below half the clearance (or 0: off)"
        )
    if card.collection.search_radius < card.collection.search_tolerance:
        raise CardError(source, "collection.search_radius", "must be at least the search tolerance")
    first = card.collection.first_training
    if first is not None and first > card.collection.insertions:
        raise CardError(
            source, "collection.first_training", "must not exceed collection.insertions"
        )
    robot = card.robot
    if robot.guard_height is not None and robot.guard_height > robot.approach_height:
        raise CardError(source, "robot.guard_height", "must not exceed the approach height")
    depth = card.hole.board_thickness
    for key in ("entry_depth", "declare_depth"):
        value = getattr(robot, key)
        if value is not None and value >= depth:
            raise CardError(source, f"robot.{key}", "must be below the board thickness")
    if (
        robot.declare_depth is not None
        and robot.entry_depth is not None
        and robot.declare_depth < robot.entry_depth
    ):
        raise CardError(source, "robot.declare_depth", "must be at least robot.entry_depth")
    if not (0 < card.cameras.elevation < math.pi / 2):
        raise CardError(source, "cameras.elevation", "must lie strictly between 0 and 90 deg")
