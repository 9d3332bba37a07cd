"""The turning plant of the coarse stage: the eye-in-hand camera on a TCP that rotates.

The default plant (:func:`plant.sim.mjcf.build_mjcf`, the FMU's MJCF) moves the TCP on
three slides only, and stays so: every figure, dataset and FMU parity test holds to it.
:class:`EyePlant` is a :class:`plant.sim.physics.Plant` whose model is the eye-in-hand
one (:func:`plant.sim.eye_in_hand.eye_spec`: the camera ``eye`` on the flange and the
textured board) grown, through ``mujoco.MjSpec``, by three hinges of body ``tcp`` after
its slides:

* joints ``tcp_jrx``, ``tcp_jry``, ``tcp_jrz`` (``qpos[3:6]``) about the TCP frame's x, y
  and z axes through the TCP reference point, in that order, so the TCP's rotation is
  ``wRtcp = Rx(qx) Ry(qy) Rz(qz)`` (MuJoCo composes a body's joints in order, each about
  the axes the previous ones left): intrinsic x-y-z Euler angles, singular only at
  ``qy = ±90°``, far beyond a coarse stage's tilt;
* position actuators ``tcp_rx``, ``tcp_ry``, ``tcp_rz`` (``ctrl[3:6]``), critically damped
  with the slides' natural frequency (:data:`KP_ROT`, :data:`KV_ROT`).

Its :attr:`Plant.mjcf` is the MJCF text the model was grown from (the board's texture is
a buffer, which MJCF text cannot carry).

The position API of :class:`Plant` is unchanged (``set_target(p)`` leaves the rotation
target as it is); :meth:`EyePlant.set_pose_target` and :meth:`EyePlant.place_pose` take a
position and a rotation matrix, :attr:`EyePlant.tcp_pose` is the measured TCP pose and
:meth:`EyePlant.render_eye` a capture of the eye-in-hand camera.
"""

from __future__ import annotations

import math

import cv2
import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant.errors import ModelBuildError, SimulationError
from plant.sim import conditions as cond
from plant.sim.eye_in_hand import CAMERA, card_seed, eye_spec, reference_tcp
from plant.sim.mjcf import KP, TCP_MASS, build_mjcf
from plant.sim.physics import Plant
from plant.sim.render import camera_from_mujoco
from plant.sim.variation import Variation
from vsdata.camera import Camera
from vsdata.cards import Card
from vsdata.errors import PoseError
from vsdata.pose import check_rotation, homogeneous, inverse
from vsdata.types import FloatArray

HINGES = ("rx", "ry", "rz")
"""The rotational DOFs, in joint order (joints ``tcp_j{name}``, actuators ``tcp_{name}``)."""
TCP_INERTIA = 1e-3
"""The TCP body's rotational inertia (kg m², :func:`plant.sim.mjcf.build_mjcf`'s
``diaginertia``; the part and pins add < 1e-6)."""
KP_ROT = KP * TCP_INERTIA / TCP_MASS
"""Rotational actuator stiffness (N m/rad): the slides' natural frequency, 500 rad/s."""
KV_ROT = 2.0 * math.sqrt(KP_ROT * TCP_INERTIA)
"""Rotational actuator damping (N m s/rad): critically damped."""
_FLIP = np.diag([1.0, -1.0, -1.0])  # OpenCV camera axes from MuJoCo's
_CACHE: dict[str, tuple[str, mujoco.MjModel, tuple[Camera, ...]]] = {}


def turning_spec(
    card: Card, seed: int | None = None, features: frozenset[str] = frozenset()
) -> mujoco.MjSpec:
    """The eye-in-hand model with the TCP's three hinges and their actuators (not compiled)."""
    spec = eye_spec(card, seed, features)
    tcp = spec.body("tcp")
    for name, axis in zip(HINGES, np.eye(3), strict=True):
        joint = tcp.add_joint()
        joint.name = f"tcp_j{name}"
        joint.type = mujoco.mjtJoint.mjJNT_HINGE
        joint.axis = axis.tolist()
        act = spec.add_actuator()
        act.name = f"tcp_{name}"
        act.target = f"tcp_j{name}"
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.set_to_position(kp=KP_ROT, kv=KV_ROT)
    return spec


def euler_xyz(R: ArrayLike) -> FloatArray:
    """The hinge angles ``(qx, qy, qz)`` (radians) with ``Rx(qx) Ry(qy) Rz(qz) = R``."""
    rot = check_rotation(R)
    qy = math.asin(max(-1.0, min(1.0, float(rot[0, 2]))))
    if abs(math.cos(qy)) < 1e-9:
        raise PoseError("rotation at the hinges' singularity (qy = ±90 deg)")
    qx = math.atan2(-float(rot[1, 2]), float(rot[2, 2]))
    qz = math.atan2(-float(rot[0, 1]), float(rot[0, 0]))
    return np.array([qx, qy, qz])


def rotation_xyz(q: ArrayLike) -> FloatArray:
    """``Rx(qx) Ry(qy) Rz(qz)`` of the hinge angles (radians)."""
    qx, qy, qz = (float(v) for v in np.asarray(q, dtype=np.float64).reshape(3))
    cx, sx, cy, sy, cz, sz = (
        math.cos(qx),
        math.sin(qx),
        math.cos(qy),
        math.sin(qy),
        math.cos(qz),
        math.sin(qz),
    )
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    out: FloatArray = rx @ ry @ rz
    return out


def _compiled(card: Card, features: frozenset[str]) -> tuple[str, str, mujoco.MjModel, tuple]:
    key = f"{card.path}:{card.fingerprint()}:eye-turning"
    if features:
        key += ":" + "+".join(sorted(features))
    if key not in _CACHE:
        spec = turning_spec(card, card_seed(card), features)
        try:
            model = spec.compile()
        except (ValueError, mujoco.FatalError) as exc:
            raise ModelBuildError(
                f"the turning eye-in-hand model does not compile: {exc}"
            ) from None
        for k, name in enumerate(HINGES):
            j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"tcp_j{name}")
            a = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"tcp_{name}")
            if model.jnt_qposadr[j] != 3 + k or a != 3 + k:
                raise ModelBuildError(f"hinge tcp_j{name} is not at qpos/ctrl {3 + k}")
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        w, h = card.cameras.image_size
        cams = tuple(
            camera_from_mujoco(model, data, f"cam{j}", w, h) for j in range(card.cameras.count)
        )
        # the texture is a buffer, which MJCF text cannot carry: the text it was grown from
        _CACHE[key] = (build_mjcf(card, features), model, cams)
    xml, model, cams = _CACHE[key]
    return key, xml, model, cams


class EyePlant(Plant):
    """The plant with the eye-in-hand camera and a TCP that turns (see the module
    docstring); starts at the reference pose ``r0`` unless told otherwise."""

    def __init__(
        self,
        card: Card,
        variation: Variation | None = None,
        seed: int = 0,
        world: cond.World | str | None = None,
    ) -> None:
        if card.eye_in_hand is None:
            raise ModelBuildError(f"card {card.name!r} has no [eye_in_hand] section")
        super().__init__(card, variation, seed, world)
        self._tcp_body = int(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "tcp"))
        cam = int(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA))
        quat = np.array(self.model.cam_quat[cam])
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, quat)
        self._tcp_T_eye = homogeneous(mat.reshape(3, 3) @ _FLIP, self.model.cam_pos[cam])

    def _pristine_model(self) -> tuple[str, str, mujoco.MjModel, tuple[Camera, ...]]:
        return _compiled(self.card, self.features)

    # --- poses ----------------------------------------------------------------

    @property
    def start_position(self) -> FloatArray:
        """Where :meth:`reset` puts the TCP: the reference pose ``r0`` of the eye-in-hand
        camera (:func:`plant.sim.eye_in_hand.reference_tcp`)."""
        return reference_tcp(self.card)

    def reset(self, start: ArrayLike | None = None, rotation: ArrayLike | None = None) -> None:
        """Back to rest at ``start`` (default :attr:`start_position`) turned by ``rotation``
        (``wRtcp``, default none), time 0."""
        super().reset(start)
        q = np.zeros(3) if rotation is None else self._angles(rotation)
        self.data.qpos[3:6] = q
        self.data.ctrl[3:6] = q

    def _angles(self, rotation: ArrayLike) -> FloatArray:
        try:
            return euler_xyz(rotation)
        except PoseError as exc:
            raise SimulationError(f"TCP rotation target: {exc}") from None

    def set_pose_target(self, p: ArrayLike, rotation: ArrayLike) -> None:
        """Set the TCP target pose: position (world, metres) and rotation ``wRtcp``."""
        q = self._angles(rotation)
        self.set_target(p)
        self.data.ctrl[3:6] = q

    def place_pose(self, p: ArrayLike, rotation: ArrayLike) -> None:
        """Put the TCP at rest at the pose, its target there (no motion simulated; see
        :meth:`Plant.place`)."""
        q = self._angles(rotation)
        self.data.ctrl[3:6] = q
        self.data.qpos[3:6] = q
        self.place(p)

    @property
    def target_rotation(self) -> FloatArray:
        """The TCP rotation target ``wRtcp``."""
        return rotation_xyz(self.data.ctrl[3:6])

    @property
    def tcp_rotation(self) -> FloatArray:
        """The measured TCP rotation ``wRtcp``."""
        self._sync()
        out: FloatArray = self.data.xmat[self._tcp_body].reshape(3, 3).copy()
        return out

    @property
    def tcp_pose(self) -> FloatArray:
        """The measured TCP pose ``wTtcp`` (4x4, metres)."""
        return homogeneous(self.tcp_rotation, self.tcp_position)

    @property
    def hand_eye(self) -> FloatArray:
        """``tcpTc``: the eye-in-hand camera (OpenCV axes) in the TCP frame."""
        return self._tcp_T_eye.copy()

    def camera_pose(self, tcp_pose: ArrayLike | None = None) -> FloatArray:
        """``wTc`` of the eye-in-hand camera with the TCP at ``tcp_pose`` (default: the
        measured one)."""
        T = self.tcp_pose if tcp_pose is None else np.asarray(tcp_pose, dtype=np.float64)
        out: FloatArray = T @ self._tcp_T_eye
        return out

    def tcp_pose_of_camera(self, wTc: ArrayLike) -> FloatArray:
        """``wTtcp`` that puts the eye-in-hand camera at ``wTc``."""
        out: FloatArray = np.asarray(wTc, dtype=np.float64) @ inverse(self._tcp_T_eye)
        return out

    # --- the eye-in-hand camera ------------------------------------------------

    def render_eye(self) -> NDArray[np.uint8]:
        """A capture of the eye-in-hand camera, ``uint8 [H, W, 3]`` at the card's image size
        (its lights and occluders; no sensor noise)."""
        w, h = self.card.eye_in_hand.image_size  # type: ignore[union-attr]
        return self.render_camera(CAMERA, w, h).copy()

    def eye_view(self, image: NDArray[np.uint8] | None = None) -> NDArray[np.uint8]:
        """The pose net's input: ``image`` (default a new :meth:`render_eye`) area-averaged to
        the card's ``[eye_in_hand] resolution``, as the one-image dataset's views are."""
        img = self.render_eye() if image is None else image
        r = self.card.eye_in_hand.resolution  # type: ignore[union-attr]
        return np.asarray(cv2.resize(img, (r, r), interpolation=cv2.INTER_AREA), dtype=np.uint8)

    def eye_camera(self) -> Camera:
        """The eye-in-hand camera's calibration at the current state (world-from-camera)."""
        self._sync()
        w, h = self.card.eye_in_hand.image_size  # type: ignore[union-attr]
        return camera_from_mujoco(self.model, self.data, CAMERA, w, h)


__all__ = [
    "HINGES",
    "KP_ROT",
    "KV_ROT",
    "EyePlant",
    "euler_xyz",
    "rotation_xyz",
    "turning_spec",
]
