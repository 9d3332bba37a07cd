"""The FMU's variables: names, value references, types and ranges (one table for all uses).

The value references are fixed by the C core (``plant/fmu/c/pegvs_fmu.h``); the
model description, the exported configuration and the co-simulation master
all read this table.  The variation parameters follow the C core's layout:
grasp offset, board offset, each pin's tip deflection, the lighting gain,
each camera's position error, each camera's rotation error; then (FMUs exported since
the conditions, :mod:`plant.sim.conditions`; the names and value references before them
are unchanged) the conditions of the insertion: the part's yaw and tilt, the board's
height, the shadow light, the clutter's turn, the per-capture strengths of ``lights``,
``occluders`` and ``noise``, whether the world is ``all`` (``extreme``), the seed of the
per-capture draws, and whether each clutter component is there.

The turning eye-in-hand export (``export_fmu(..., eye_in_hand=True)``, ``vsplant export-fmu
--eye-in-hand``: the model of :class:`plant.sim.eye_plant.EyePlant`) keeps every variable
above, with its name and value reference, and adds, in the range 5000..5102 that no other
export uses (``pegvs_fmu.h``):

* inputs ``tcp.target.rx``, ``tcp.target.ry``, ``tcp.target.rz`` (5000..5002): the hinge
  angle targets in radians, ``wRtcp = Rx(rx) Ry(ry) Rz(rz)`` (intrinsic x-y-z, the convention
  of :func:`plant.sim.eye_plant.euler_xyz` and ``EyePlant.set_pose_target``), each within
  ±:data:`ROTATION_LIMIT`;
* parameters ``start.rx``, ``start.ry``, ``start.rz`` (5003..5005): the hinge angles the TCP
  rests at at the start time (``EyePlant.reset(p, rotation)``), same convention and range,
  default 0; the rotation targets follow them unless set, as ``target.*`` follows ``start.*``;
* outputs ``tcp.rx``, ``tcp.ry``, ``tcp.rz`` (5010..5012): the measured hinge angles;
* FMI 3.0 with cameras: ``camera.eye.image`` (5100), the eye-in-hand camera's image as a
  UInt8 array ``[H, W, 3]`` at the card's ``[eye_in_hand] image_size``,
  ``camera.eye.image_bytes`` (5101), the same bytes as one Binary value, and
  ``camera.eye.covered`` (5102, evaluation only), the fraction of that whole image the
  occluders cover at the current state's capture (``EyePlant.eye_occlusion``: a segmentation
  render; 0, and no render, without the eye view's occluder in view).

Its ``target.z`` and ``start.z`` reach up to :data:`EYE_WORKSPACE_MAX` (the eye-in-hand
reference pose puts the TCP at the top of the default workspace).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from plant.sim.conditions import CONDITIONS, TAU, World
from plant.sim.variation import Variation
from vsdata.cards import Card

VR_TIME = 0
VR_TARGET = (1, 2, 3)
VR_START = (4, 5, 6)
VR_TCP = (11, 12, 13)
VR_FORCE = 14
VR_DEPTH = 15
VR_INSERTED = 16
VR_TRUE_HOLE = (17, 18, 19)
VR_SIM_TIME = 20
VR_STEPS = 21
VR_EXPOSE = 22
VR_CAPTURE_TIME = 23
VR_SEED = 100
VR_VARIATION0 = 101
VR_CROP0 = 1000
VR_CROP_BINARY0 = 2000
VR_COVERED0 = 3000
VR_ROT_TARGET = (5000, 5001, 5002)
VR_START_ROT = (5003, 5004, 5005)
VR_TCP_ROT = (5010, 5011, 5012)
VR_EYE = 5100
VR_EYE_BINARY = 5101
VR_EYE_COVERED = 5102

WORKSPACE_MIN = (-0.05, -0.05, -0.02)
WORKSPACE_MAX = (0.05, 0.05, 0.10)
"""The box (world, metres) TCP targets and start positions must lie in; others are rejected."""

EYE_WORKSPACE_MIN = WORKSPACE_MIN
EYE_WORKSPACE_MAX = (0.05, 0.05, 0.20)
"""The turning eye-in-hand export's box: the default one up to 200 mm (the eye-in-hand camera
up to 300 mm above the board, beyond the coarse stage's 150-250 mm)."""
ROTATION_LIMIT = float(np.radians(30.0))
"""The hinge angle targets of the turning export must lie in ±this (radians); others are
rejected, like position targets outside the workspace."""

AXES = ("x", "y", "z")
HINGE_AXES = ("rx", "ry", "rz")


@dataclass(frozen=True)
class Var:
    """One FMU variable."""

    name: str
    vr: int
    type: str  # Real (FMI 3: Float64), Integer (Int32), Int64, Boolean, UInt8, Binary
    causality: str  # input, output, parameter, independent
    variability: str  # continuous, discrete, fixed
    description: str
    start: float | int | bool | None = None
    min: float | None = None
    max: float | None = None
    unit: str | None = None
    dims: tuple[int, ...] = ()  # array dimensions (FMI 3 only)
    evaluation_only: bool = False
    fmi3_only: bool = False


def variation_names(card: Card, clutter: int = 0) -> list[tuple[str, str, float, float]]:
    """``(name, unit, min, max)`` of every variation parameter, in the C core's order
    (``clutter``: the clutter components of the FMU's MJCF)."""
    v = card.variation
    out: list[tuple[str, str, float, float]] = []
    for axis in "xy":
        out.append((f"variation.grasp_offset.{axis}", "m", -v.grasp_offset, v.grasp_offset))
    for axis in "xy":
        out.append((f"variation.board_offset.{axis}", "m", -v.board_offset, v.board_offset))
    for k in range(card.pins.count):
        for axis in "xy":
            out.append((f"variation.pin{k}.tip.{axis}", "m", -v.bent_pin, v.bent_pin))
    out.append(("variation.light_gain", "1", v.light_gain[0], v.light_gain[1]))
    n = card.cameras.count
    rp, rr = v.camera_position_error, v.camera_rotation_error
    for j in range(n):
        for axis in AXES:
            out.append((f"variation.cam{j}.position_error.{axis}", "m", -rp, rp))
    for j in range(n):
        for axis in AXES:
            out.append((f"variation.cam{j}.rotation_error.{axis}", "rad", -rr, rr))
    c = card.conditions
    out += [
        ("variation.part_yaw", "rad", -c.yaw, c.yaw),
        ("variation.part_tilt.x", "rad", -c.tilt, c.tilt),
        ("variation.part_tilt.y", "rad", -c.tilt, c.tilt),
        ("variation.board_height", "m", -c.height, c.height),
        ("variation.shadow_light.intensity", "1", 0.0, c.shadows),
        *((f"variation.shadow_light.dir.{axis}", "1", -1.0, 1.0) for axis in AXES),
        ("variation.clutter.yaw", "rad", 0.0, TAU),
        *((f"conditions.{name}", "1", 0.0, 1.0) for name in PER_CAPTURE_ORDER),
        ("conditions.extreme", "1", 0.0, 1.0),
        ("conditions.seed", "1", 0.0, float(2**64)),
        *((f"variation.clutter{k}", "1", 0.0, 1.0) for k in range(clutter)),
    ]
    return out


PER_CAPTURE_ORDER = ("lights", "occluders", "noise")
"""The per-capture strengths in the parameter vector, in this order."""
CONDITION_PARAMETERS = 14
"""Condition parameters before the clutter components' (``PV_C_FIXED`` in the C core)."""


def base_parameters(card: Card) -> int:
    """Variation parameters of an FMU made before the conditions."""
    return 5 + 2 * card.pins.count + 6 * card.cameras.count


def variation_vector(variation: Variation, clutter: int = 0, capture_seed: int = 0) -> list[float]:
    """The variation as the C core's parameter vector (same order as :func:`variation_names`);
    ``capture_seed`` stands in for a variation without a seed."""
    values = [*variation.grasp_offset, *variation.board_offset]
    for tip in variation.pin_tips:
        values += list(tip)
    values.append(variation.light_gain)
    for p in variation.camera_position_errors:
        values += list(p)
    for r in variation.camera_rotation_errors:
        values += list(r)
    w = variation.world
    values += [variation.part_yaw, *variation.part_tilt, variation.board_height]
    values += [*variation.shadow_light, variation.clutter_yaw]
    values += [w.strength(name) for name in PER_CAPTURE_ORDER]
    values.append(1.0 if w.extreme else 0.0)
    values.append(float(variation.seed if variation.seed is not None else capture_seed))
    slots = list(variation.clutter_slots[:clutter])
    values += slots + [0.0] * (clutter - len(slots))
    return [float(x) for x in values]


def variation_from_vector(
    card: Card, values: list[float], seed: int | None = None, world: World | None = None
) -> Variation:
    """Inverse of :func:`variation_vector` for ``card`` (a vector of an FMU made before the
    conditions: the clean world); ``world`` names the world (default: one made of the
    vector's per-capture strengths)."""
    it = iter(float(x) for x in values)

    def take(n: int) -> tuple[float, ...]:
        return tuple(next(it) for _ in range(n))

    grasp = take(2)
    board = take(2)
    tips = tuple(take(2) for _ in range(card.pins.count))
    gain = next(it)
    n = card.cameras.count
    pos = tuple(take(3) for _ in range(n))
    rot = tuple(take(3) for _ in range(n))
    base = Variation(grasp, board, tips, gain, pos, rot, seed=seed)  # type: ignore[arg-type]
    rest = list(it)
    if not rest:
        return base
    yaw, tx, ty, height, i, dx, dy, dz, turn, s_l, s_o, s_n, extreme, cseed = rest[:14]
    if world is None:
        strengths = {"lights": s_l, "occluders": s_o, "noise": s_n}
        world = World(
            "fmu", tuple(strengths.get(c, 0.0) for c in CONDITIONS), extreme=extreme > 0.5
        )
    return replace(
        base,
        seed=int(cseed) if seed is None else seed,
        part_yaw=yaw,
        part_tilt=(tx, ty),
        board_height=height,
        shadow_light=(i, dx, dy, dz),
        clutter_yaw=turn,
        clutter_slots=tuple(rest[14:]),
        world=world,
    )


def fmu_variables(
    card: Card,
    variation: Variation,
    seed: int,
    start_position: np.ndarray,
    fmi_version: int,
    *,
    cameras: bool = True,
    clutter: int = 0,
    eye_in_hand: bool = False,
) -> list[Var]:
    """Every variable of the FMU for ``card``, with the start values of ``variation``.

    ``cameras=False`` leaves out the camera crops (FMI 3.0's UInt8 arrays and Binary
    outputs), for masters that cannot read them.  ``eye_in_hand`` adds the turning
    export's variables (the module docstring).
    """
    box_lo, box_hi = (
        (EYE_WORKSPACE_MIN, EYE_WORKSPACE_MAX) if eye_in_hand else (WORKSPACE_MIN, WORKSPACE_MAX)
    )
    out: list[Var] = []
    if fmi_version == 3:
        out.append(Var("time", VR_TIME, "Real", "independent", "continuous", "Simulation time"))
    for k, axis in enumerate(AXES):
        out.append(
            Var(
                f"target.{axis}",
                VR_TARGET[k],
                "Real",
                "input",
                "continuous",
                f"TCP target position {axis} (world): the position actuators' setpoint",
                start=float(start_position[k]),
                min=box_lo[k],
                max=box_hi[k],
                unit="m",
            )
        )
    for k, axis in enumerate(AXES):
        out.append(
            Var(
                f"start.{axis}",
                VR_START[k],
                "Real",
                "parameter",
                "fixed",
                f"TCP position {axis} at rest at the start time (world); the target follows it"
                " unless set",
                start=float(start_position[k]),
                min=box_lo[k],
                max=box_hi[k],
                unit="m",
            )
        )
    for k, axis in enumerate(AXES):
        out.append(
            Var(
                f"tcp.{axis}",
                VR_TCP[k],
                "Real",
                "output",
                "continuous",
                f"Measured TCP position {axis} (world)",
                unit="m",
            )
        )
    if eye_in_hand:
        out += turning_variables(card, fmi_version, cameras)
    out.append(
        Var(
            "force",
            VR_FORCE,
            "Real",
            "output",
            "continuous",
            "Force along the insertion direction l with which the part pushes into the board",
            unit="N",
        )
    )
    out.append(
        Var(
            "depth",
            VR_DEPTH,
            "Real",
            "output",
            "continuous",
            "Depth of the pin tips below the board top surface along l",
            unit="m",
        )
    )
    out.append(
        Var(
            "inserted",
            VR_INSERTED,
            "Boolean",
            "output",
            "discrete",
            "Pins in their holes: depth beyond half the board thickness",
        )
    )
    for k, axis in enumerate(AXES):
        out.append(
            Var(
                f"true_hole_offset.{axis}",
                VR_TRUE_HOLE[k],
                "Real",
                "output",
                "continuous",
                f"EVALUATION ONLY (simulator truth, never for control): true hole position minus"
                f" the nominal hole, {axis}",
                unit="m",
                evaluation_only=True,
            )
        )
    out.append(
        Var(
            "sim_time",
            VR_SIM_TIME,
            "Real",
            "output",
            "continuous",
            "MuJoCo's time (whole physics steps; within half a step of the master's time)",
            unit="s",
        )
    )
    out.append(
        Var(
            "steps",
            VR_STEPS,
            "Integer" if fmi_version == 2 else "Int64",
            "output",
            "discrete",
            "MuJoCo steps taken since the start",
        )
    )
    out.append(
        Var(
            "seed",
            VR_SEED,
            "Integer",
            "parameter",
            "fixed",
            "Per-insertion variation: a seed >= 0 takes the values plant.variation.sample_variation"
            " drew for it (the FMU's seed table); -1 takes the variation.* parameters",
            start=int(seed),
            min=-1,
            max=2147483647,
        )
    )
    values = variation_vector(variation, clutter, seed)
    for i, (name, unit, lo, hi) in enumerate(variation_names(card, clutter)):
        out.append(
            Var(
                name,
                VR_VARIATION0 + i,
                "Real",
                "parameter",
                "fixed",
                "Per-insertion variation value (used when seed = -1)"
                if name.startswith("variation.")
                else "The world's strength of this per-capture condition, 0..1 (used when"
                " seed = -1)"
                if name in ("conditions.lights", "conditions.occluders", "conditions.noise")
                else "1: the world 'all' (every condition at its card maximum); 0: within"
                " the ranges (used when seed = -1)"
                if name == "conditions.extreme"
                else "Seed of the per-capture draws of lights, occluders and noise"
                " (used when seed = -1)",
                start=values[i],
                min=lo,
                max=hi,
                unit=None if unit == "1" else unit,
            )
        )
    if fmi_version == 3 and cameras:
        out.append(
            Var(
                "camera.expose",
                VR_EXPOSE,
                "Integer",
                "input",
                "discrete",
                "Exposure trigger: each increment starts an exposure of the card's exposure"
                " time at the next doStep, the mean of its sub-frames along the moving TCP"
                " (motion blur); from then on the crops are those of the last finished"
                " exposure",
                start=0,
                min=0,
                max=2147483647,
            )
        )
        out.append(
            Var(
                "camera.capture_time",
                VR_CAPTURE_TIME,
                "Real",
                "output",
                "discrete",
                "Middle of the last finished exposure (-1: none yet)",
                unit="s",
            )
        )
        r = card.cameras.resolution
        for j in range(card.cameras.count):
            out.append(
                Var(
                    f"camera.cam{j}.crop",
                    VR_CROP0 + j,
                    "UInt8",
                    "output",
                    "discrete",
                    f"Crop of camera cam{j} around the nominal hole, [row, column, RGB], rows"
                    " top-down, u along +column; rendered on demand",
                    dims=(r, r, 3),
                    fmi3_only=True,
                )
            )
        for j in range(card.cameras.count):
            out.append(
                Var(
                    f"camera.cam{j}.crop_bytes",
                    VR_CROP_BINARY0 + j,
                    "Binary",
                    "output",
                    "discrete",
                    f"The same crop of cam{j} as {r * r * 3} raw bytes (one Binary value)",
                    fmi3_only=True,
                )
            )
        for j in range(card.cameras.count):
            out.append(
                Var(
                    f"camera.cam{j}.covered",
                    VR_COVERED0 + j,
                    "Real",
                    "output",
                    "discrete",
                    f"EVALUATION ONLY (simulator truth): the share of cam{j}'s crop an occluder"
                    " covers at the capture its crop shows (an exposure's: where it began),"
                    " measured by a segmentation render; 0 without an occluder in view",
                    min=0.0,
                    max=1.0,
                    evaluation_only=True,
                    fmi3_only=True,
                )
            )
    return out


def turning_variables(card: Card, fmi_version: int, cameras: bool = True) -> list[Var]:
    """The turning eye-in-hand export's own variables (the module docstring)."""
    out: list[Var] = []
    convention = (
        "wRtcp = Rx(rx) Ry(ry) Rz(rz), intrinsic x-y-z hinge angles about the TCP frame's"
        " axes (plant.sim.eye_plant.euler_xyz)"
    )
    for k, axis in enumerate(HINGE_AXES):
        out.append(
            Var(
                f"tcp.target.{axis}",
                VR_ROT_TARGET[k],
                "Real",
                "input",
                "continuous",
                f"TCP rotation target {axis}: the setpoint of hinge tcp_j{axis}, {convention};"
                f" start.{axis} at the start, within +-{np.degrees(ROTATION_LIMIT):g} deg",
                start=0.0,
                min=-ROTATION_LIMIT,
                max=ROTATION_LIMIT,
                unit="rad",
            )
        )
    for k, axis in enumerate(HINGE_AXES):
        out.append(
            Var(
                f"start.{axis}",
                VR_START_ROT[k],
                "Real",
                "parameter",
                "fixed",
                f"TCP rotation {axis} at rest at the start time: the angle of hinge"
                f" tcp_j{axis}, {convention}; the rotation target follows it unless set",
                start=0.0,
                min=-ROTATION_LIMIT,
                max=ROTATION_LIMIT,
                unit="rad",
            )
        )
    for k, axis in enumerate(HINGE_AXES):
        out.append(
            Var(
                f"tcp.{axis}",
                VR_TCP_ROT[k],
                "Real",
                "output",
                "continuous",
                f"Measured TCP rotation {axis}: the angle of hinge tcp_j{axis}, {convention}",
                unit="rad",
            )
        )
    eye = card.eye_in_hand
    if fmi_version == 3 and cameras and eye is not None:
        w, h = eye.image_size
        what = (
            "The eye-in-hand camera's image (plant.sim.eye_plant.EyePlant.render_eye): the"
            " current state under its capture's lights and occluders, no sensor noise, no"
            " exposure; rendered on demand"
        )
        out.append(
            Var(
                "camera.eye.image",
                VR_EYE,
                "UInt8",
                "output",
                "discrete",
                f"{what}; [row, column, RGB], rows top-down",
                dims=(h, w, 3),
                fmi3_only=True,
            )
        )
        out.append(
            Var(
                "camera.eye.image_bytes",
                VR_EYE_BINARY,
                "Binary",
                "output",
                "discrete",
                f"The same eye-in-hand image as {w * h * 3} raw bytes (one Binary value)",
                fmi3_only=True,
            )
        )
        out.append(
            Var(
                "camera.eye.covered",
                VR_EYE_COVERED,
                "Real",
                "output",
                "discrete",
                "EVALUATION ONLY (simulator truth): the share of the whole eye-in-hand image"
                " the occluders cover at the current state's capture"
                " (plant.sim.eye_plant.EyePlant.eye_occlusion), measured by a segmentation"
                " render; 0 without the eye view's occluder in view",
                min=0.0,
                max=1.0,
                evaluation_only=True,
                fmi3_only=True,
            )
        )
    return out
