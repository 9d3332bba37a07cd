"""Per-insertion variation of the plant: drawn from a seed and the card's ranges.

:func:`apply_variation` changes a *freshly compiled* model (compiled from
:func:`plant.sim.mjcf.build_mjcf`) by plain model-field writes, so the native C
FMU can apply exactly the same writes from the same parameter values.
"nominal" below means the value in the freshly compiled model.  Every write,
field by field (``id(name)`` is ``mj_name2id`` of that name):

1. Grasp offset ``(gx, gy)``::

       body_pos[id("part")] = (gx, gy, 0)              # nominal (0, 0, 0)

2. Board offset ``(bx, by)``::

       body_pos[id("board")] = (bx, by, 0)             # nominal (0, 0, 0)

3. Bent pins: for pin ``k`` with tip deflection ``(dx, dy)``, the body
   ``pin{k}`` turns about its root so that its tip moves by ``(dx, dy)`` in
   the plane; with ``L = 2 * geom_size[id("pin{k}")][1]`` (the pin length)
   and ``c = sqrt(L*L - dx*dx - dy*dy)``::

       body_quat[id("pin{k}")] = normalize((1 + c/L, dy/L, -dx/L, 0))   # nominal (1, 0, 0, 0)

4. Lighting gain ``g``, for each light named in :data:`plant.sim.mjcf.LIGHTS`
   (``key``, ``fill``)::

       light_diffuse[id(name)] = g * nominal light_diffuse[id(name)]

5. Camera calibration error of camera ``cam{j}`` (position error ``dp``,
   world frame; rotation error ``w``, a rotation vector in the camera's own
   MuJoCo frame)::

       cam_pos[id("cam{j}")]  = nominal cam_pos + dp
       theta = |w|; dq = (1, 0, 0, 0) if theta == 0
                    else (cos(theta/2), sin(theta/2) * w / theta)
       cam_quat[id("cam{j}")] = normalize(nominal cam_quat * dq)   # mju_mulQuat(nominal, dq)

   The renders use these perturbed (true) cameras; the servo, the crops and
   the dataset use the nominal calibration.

The conditions drawn per insertion (:mod:`plant.sim.conditions`; zero in the clean world,
where items 6 and 7 write the nominal values and 8 and 9 have nothing to write):

6. Part yaw ``psi`` about ``l`` and tilt ``t = (tx, ty)`` (a rotation vector in the plane),
   about the part's origin (the pin-pattern centre at the tip plane)::

       qy = (cos(psi/2), 0, 0, sin(psi/2))
       theta = sqrt(tx*tx + ty*ty); qt = (1, 0, 0, 0) if theta == 0
                    else (cos(theta/2), sin(theta/2) * tx/theta, sin(theta/2) * ty/theta, 0)
       body_quat[id("part")] = mju_mulQuat(qt, qy)       # nominal (1, 0, 0, 0)

7. Board height ``dz`` (along ``-l``: positive raises the board)::

       body_pos[id("board")][2] = dz                      # nominal 0

8. The shadow light (the MJCF has the light ``shadow`` when the world has shadows), of
   intensity ``I`` and unit direction ``d`` (towards the hole)::

       light_dir[id("shadow")] = d
       light_pos[id("shadow")] = h - SHADOW_DISTANCE * d   # h the nominal hole
       light_diffuse[id("shadow")] = (I, I, I)             # float32
       light_active[id("shadow")] = I > 0

9. The clutter (bodies ``clutter`` and ``clutter{k}`` when the world has clutter), turned by
   ``psi_c`` about the hole, slot ``k`` there (1) or not (0)::

       body_quat[id("clutter")] = (cos(psi_c/2), 0, 0, sin(psi_c/2))
       body_pos[id("clutter{k}")] = nominal + (0, 0, 0 if there else -CLUTTER_HIDE)

Nothing else is written; call ``mj_forward`` afterwards.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from plant.errors import ModelBuildError
from plant.sim.conditions import (
    CLUTTER_HIDE,
    NONE,
    SHADOW_DISTANCE,
    World,
    parse_world,
    sample_conditions,
)
from plant.sim.mjcf import LIGHTS
from vsdata.cards import Card

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Variation:
    """The variation values of one insertion (metres, radians), drawn from the card's
    :class:`vsdata.cards.VariationRanges`."""

    grasp_offset: Vec2
    board_offset: Vec2
    pin_tips: tuple[Vec2, ...]  # in-plane tip deflection of each pin
    light_gain: float
    camera_position_errors: tuple[Vec3, ...]  # per camera, world frame
    camera_rotation_errors: tuple[Vec3, ...]  # per camera, rotation vector in the camera frame
    seed: int | None = None
    # the conditions drawn per insertion (plant.sim.conditions); their defaults: the clean world
    part_yaw: float = 0.0  # radians about l
    part_tilt: Vec2 = (0.0, 0.0)  # rotation vector in the plane, radians
    board_height: float = 0.0  # metres along -l
    shadow_light: tuple[float, float, float, float] = (0.0, 0.0, 0.0, -1.0)  # intensity, dir
    clutter_yaw: float = 0.0  # radians about the hole
    clutter_slots: tuple[float, ...] = ()  # per clutter component: 1 there, 0 away
    world: World = NONE  # the world drawn in; its per-capture strengths act at every capture

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (nested lists of floats; the world as its dict)."""
        out = asdict(self)
        out["world"] = self.world.to_dict()
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Variation:
        """Inverse of :meth:`to_dict`; a dict written before the conditions existed reads as
        the clean world."""
        shadow = data.get("shadow_light", (0.0, 0.0, 0.0, -1.0))
        return cls(
            grasp_offset=_vec(data["grasp_offset"], 2),
            board_offset=_vec(data["board_offset"], 2),
            pin_tips=tuple(_vec(v, 2) for v in data["pin_tips"]),
            light_gain=float(data["light_gain"]),
            camera_position_errors=tuple(_vec(v, 3) for v in data["camera_position_errors"]),
            camera_rotation_errors=tuple(_vec(v, 3) for v in data["camera_rotation_errors"]),
            seed=None if data.get("seed") is None else int(data["seed"]),
            part_yaw=float(data.get("part_yaw", 0.0)),
            part_tilt=_vec(data.get("part_tilt", (0.0, 0.0)), 2),
            board_height=float(data.get("board_height", 0.0)),
            shadow_light=_vec(shadow, 4),
            clutter_yaw=float(data.get("clutter_yaw", 0.0)),
            clutter_slots=tuple(float(v) for v in data.get("clutter_slots", ())),
            world=World.from_dict(data.get("world")),
        )

    @property
    def mean_tip_deflection(self) -> NDArray[np.float64]:
        """Mean in-plane tip deflection over the pins ``[2]``."""
        if not self.pin_tips:
            return np.zeros(2)
        out: NDArray[np.float64] = np.mean(np.asarray(self.pin_tips, dtype=np.float64), axis=0)
        return out


def _vec(values: Any, n: int) -> Any:
    out = tuple(float(v) for v in values)
    if len(out) != n:
        raise ValueError(f"expected {n} numbers, got {values!r}")
    return out


def no_variation(card: Card, world: World | str = NONE, seed: int | None = None) -> Variation:
    """The nominal plant: no offsets, straight pins, unit lighting gain, exact cameras; in
    ``world`` (default the clean one) with its conditions drawn from ``seed`` (default 0)."""
    n = card.cameras.count
    base = Variation(
        grasp_offset=(0.0, 0.0),
        board_offset=(0.0, 0.0),
        pin_tips=((0.0, 0.0),) * card.pins.count,
        light_gain=1.0,
        camera_position_errors=((0.0, 0.0, 0.0),) * n,
        camera_rotation_errors=((0.0, 0.0, 0.0),) * n,
        seed=seed,
    )
    w = parse_world(world)
    if not w.active:
        return base
    c = sample_conditions(card, w, 0 if seed is None else seed)
    return replace(
        base,
        part_yaw=c.part_yaw,
        part_tilt=c.part_tilt,
        board_height=c.board_height,
        shadow_light=c.shadow_light,
        clutter_yaw=c.clutter_yaw,
        clutter_slots=c.clutter_slots,
        world=w,
    )


def _in_disc(rng: np.random.Generator, radius: float) -> Vec2:
    angle = rng.uniform(0.0, 2.0 * math.pi)
    rad = radius * math.sqrt(rng.uniform(0.0, 1.0))
    return (rad * math.cos(angle), rad * math.sin(angle))


def _in_ball(rng: np.random.Generator, radius: float) -> Vec3:
    direction = rng.normal(size=3)
    direction /= max(float(np.linalg.norm(direction)), 1e-12)
    rad = radius * rng.uniform(0.0, 1.0) ** (1.0 / 3.0)
    return (float(rad * direction[0]), float(rad * direction[1]), float(rad * direction[2]))


def sample_variation(card: Card, seed: int, world: World | str = NONE) -> Variation:
    """Draw one insertion's variation from ``seed`` and the card's ranges.

    Grasp and board offsets uniform in discs, every pin tip uniform in a disc
    of radius ``bent_pin``, the lighting gain uniform in ``light_gain``, each
    camera's position and rotation-vector errors uniform in balls.  The conditions of
    ``world`` (default the clean world; :func:`plant.sim.conditions.sample_conditions`)
    come from a stream of their own: the same seed draws the same variation above in
    every world.
    """
    w = parse_world(world)
    base = _sample_base(card, seed)
    if not w.active:
        return base
    c = sample_conditions(card, w, seed)
    return replace(
        base,
        part_yaw=c.part_yaw,
        part_tilt=c.part_tilt,
        board_height=c.board_height,
        shadow_light=c.shadow_light,
        clutter_yaw=c.clutter_yaw,
        clutter_slots=c.clutter_slots,
        world=w,
    )


def _sample_base(card: Card, seed: int) -> Variation:
    v = card.variation
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x9E65]))
    grasp = _in_disc(rng, v.grasp_offset)
    board = _in_disc(rng, v.board_offset)
    tips = tuple(_in_disc(rng, v.bent_pin) for _ in range(card.pins.count))
    gain = float(rng.uniform(v.light_gain[0], v.light_gain[1]))
    n = card.cameras.count
    pos = tuple(_in_ball(rng, v.camera_position_error) for _ in range(n))
    rot = tuple(_in_ball(rng, v.camera_rotation_error) for _ in range(n))
    return Variation(grasp, board, tips, gain, pos, rot, seed=int(seed))


def _id(model: mujoco.MjModel, kind: int, name: str) -> int:
    i = int(mujoco.mj_name2id(model, kind, name))
    if i < 0:
        raise ModelBuildError(f"the model has no {name!r}: was it built by plant.mjcf.build_mjcf?")
    return i


def apply_variation(model: mujoco.MjModel, card: Card, variation: Variation) -> None:
    """Write ``variation`` into a freshly compiled model (the field list is in the module doc)."""
    if len(variation.pin_tips) != card.pins.count:
        raise ModelBuildError(
            f"variation has {len(variation.pin_tips)} pin tips, card {card.name} has"
            f" {card.pins.count} pins"
        )
    n = card.cameras.count
    if len(variation.camera_position_errors) != n or len(variation.camera_rotation_errors) != n:
        raise ModelBuildError(f"variation must give errors for the {n} cameras of card {card.name}")
    body, geom = mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_GEOM
    gx, gy = variation.grasp_offset
    model.body_pos[_id(model, body, "part")] = (gx, gy, 0.0)
    bx, by = variation.board_offset
    model.body_pos[_id(model, body, "board")] = (bx, by, 0.0)
    for k, (dx, dy) in enumerate(variation.pin_tips):
        length = 2.0 * float(model.geom_size[_id(model, geom, f"pin{k}")][1])
        if dx * dx + dy * dy >= length * length:
            raise ModelBuildError(f"pin {k}: tip deflection exceeds the pin length")
        c = math.sqrt(length * length - dx * dx - dy * dy)
        q = np.array([1.0 + c / length, dy / length, -dx / length, 0.0])
        model.body_quat[_id(model, body, f"pin{k}")] = q / np.linalg.norm(q)
    for name in LIGHTS:
        i = _id(model, mujoco.mjtObj.mjOBJ_LIGHT, name)
        model.light_diffuse[i] = variation.light_gain * model.light_diffuse[i]
    for j in range(n):
        i = _id(model, mujoco.mjtObj.mjOBJ_CAMERA, f"cam{j}")
        model.cam_pos[i] = model.cam_pos[i] + np.asarray(variation.camera_position_errors[j])
        w = np.asarray(variation.camera_rotation_errors[j], dtype=np.float64)
        theta = float(np.linalg.norm(w))
        dq = np.array([1.0, 0.0, 0.0, 0.0])
        if theta > 0.0:
            dq = np.concatenate([[math.cos(theta / 2)], math.sin(theta / 2) * w / theta])
        q = np.zeros(4)
        mujoco.mju_mulQuat(q, np.array(model.cam_quat[i]), dq)
        model.cam_quat[i] = q / np.linalg.norm(q)
    _apply_conditions(model, variation)


def part_quaternion(yaw: float, tilt: Vec2) -> NDArray[np.float64]:
    """The part's turn in the gripper (write 6 of the module docstring)."""
    qy = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    tx, ty = tilt
    theta = math.sqrt(tx * tx + ty * ty)
    qt = np.array([1.0, 0.0, 0.0, 0.0])
    if theta > 0.0:
        s = math.sin(theta / 2)
        qt = np.array([math.cos(theta / 2), s * tx / theta, s * ty / theta, 0.0])
    q = np.zeros(4)
    mujoco.mju_mulQuat(q, qt, qy)
    return q


def _apply_conditions(model: mujoco.MjModel, variation: Variation) -> None:
    """Writes 6 to 9 of the module docstring."""
    body = mujoco.mjtObj.mjOBJ_BODY
    model.body_quat[_id(model, body, "part")] = part_quaternion(
        variation.part_yaw, variation.part_tilt
    )
    model.body_pos[_id(model, body, "board")][2] = variation.board_height
    light = int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_LIGHT, "shadow"))
    if light >= 0:
        intensity, dx, dy, dz = variation.shadow_light
        model.light_dir[light] = (dx, dy, dz)
        model.light_pos[light] = (
            0.0 - SHADOW_DISTANCE * dx,
            0.0 - SHADOW_DISTANCE * dy,
            0.0 - SHADOW_DISTANCE * dz,
        )
        model.light_diffuse[light] = (intensity, intensity, intensity)
        model.light_active[light] = 1 if intensity > 0 else 0
    group = int(mujoco.mj_name2id(model, body, "clutter"))
    if group >= 0:
        psi = variation.clutter_yaw
        model.body_quat[group] = (math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2))
        slots = variation.clutter_slots
        k = 0
        while (i := int(mujoco.mj_name2id(model, body, f"clutter{k}"))) >= 0:
            if not (k < len(slots) and slots[k] > 0.0):  # a slot not drawn stays away
                model.body_pos[i][2] = model.body_pos[i][2] - CLUTTER_HIDE
            k += 1
