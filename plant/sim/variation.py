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

Nothing else is written; call ``mj_forward`` afterwards.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from plant.errors import ModelBuildError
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

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (nested lists of floats)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Variation:
        """Inverse of :meth:`to_dict`."""
        return cls(
            grasp_offset=_vec(data["grasp_offset"], 2),
            board_offset=_vec(data["board_offset"], 2),
            pin_tips=tuple(_vec(v, 2) for v in data["pin_tips"]),
            light_gain=float(data["light_gain"]),
            camera_position_errors=tuple(_vec(v, 3) for v in data["camera_position_errors"]),
            camera_rotation_errors=tuple(_vec(v, 3) for v in data["camera_rotation_errors"]),
            seed=None if data.get("seed") is None else int(data["seed"]),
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


def no_variation(card: Card) -> Variation:
    """The nominal plant: no offsets, straight pins, unit lighting gain, exact cameras."""
    n = card.cameras.count
    return Variation(
        grasp_offset=(0.0, 0.0),
        board_offset=(0.0, 0.0),
        pin_tips=((0.0, 0.0),) * card.pins.count,
        light_gain=1.0,
        camera_position_errors=((0.0, 0.0, 0.0),) * n,
        camera_rotation_errors=((0.0, 0.0, 0.0),) * n,
        seed=None,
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


def sample_variation(card: Card, seed: int) -> Variation:
    """Draw one insertion's variation from ``seed`` and the card's ranges.

    Grasp and board offsets uniform in discs, every pin tip uniform in a disc
    of radius ``bent_pin``, the lighting gain uniform in ``light_gain``, each
    camera's position and rotation-vector errors uniform in balls.
    """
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
