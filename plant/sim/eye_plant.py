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
from plant.sim.physics import VISIBLE_GROUPS, Plant
from plant.sim.render import camera_from_mujoco
from plant.sim.variation import Variation
from vsdata.camera import Camera
from vsdata.cards import Card
from vsdata.errors import PoseError
from vsdata.pose import check_rotation, homogeneous, inverse
from vsdata.types import FloatArray

EYE_OCCLUDER = "occ_eye_"
"""Name prefix of the eye-in-hand camera's occluder bodies and geoms (slots 0..3, as a fixed
camera's ``occ{j}_{s}``): things between the camera and the board (a cable, a second
finger, a tweezer tip) that enter its view per capture in a world with ``occluders``."""
EYE_OCCLUDER_GROUP = 4
"""Their geom group, which only the eye-in-hand camera renders (:data:`EYE_GROUPS`): they
hang in the frame of ``r0``, in front of the eye camera there, and at the in-plane stage,
the TCP at the board, they would cut the fixed cameras' lines of sight whole (covering
more than half of a fixed camera's crop in 3.8 % of the captures of an eye-cell collection
at the code of 45ea788), where the ``occluders`` condition covers at most the card's
fraction of a crop."""
EYE_GROUPS = (*VISIBLE_GROUPS, EYE_OCCLUDER_GROUP)
"""The geom groups the eye-in-hand camera renders."""
EYE_LAMPS = 3
"""Lamps of the eye-in-hand view in a world with ``lights`` (the paper's three, Bateux et al.
Sec. V-B): spot lights ``eye_lamp{i}`` above the board, each drawn per capture."""
EYE_LAMP_HEIGHT = (0.06, 0.15)
"""Their height above the board (m), drawn per capture."""
EYE_LAMP_CUTOFF = 20.0
"""Their cone's half angle (deg): a spot tens of millimetres across in the view."""
EYE_LAMP_LEAN = 0.3
"""How far off vertical a lamp may aim: the aim point lies within this times its height of
the point below it, per axis."""
EYE_LAMP_GAIN = 2.0
"""A lamp's diffuse and specular at most this times the card's ``lights`` (a desk lamp close
to the board outshines the cell's key light)."""
EYE_DIMMED = ("key", "fill")
"""The cell's lights that dim per capture in a world with ``lights`` (the paper's global
change), with the headlight, to as little as ``1 -`` :data:`EYE_DIM` of theirs at the
world's full strength.  Fixed-function lighting clamps the lit colour before the texture
modulates it, and these lights saturate the textured board 1.6 times over (LED): it
darkens only below ~60 % of them, and a lamp's spot shows only there."""
EYE_DIM = 0.8
"""The deepest dimming of :data:`EYE_DIMMED` (a fraction of theirs) at full strength."""
STREAM_EYE_LAMPS = 0x45594C
"""The per-capture stream of the eye lamps (:func:`plant.sim.conditions.capture_key`)."""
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
    """The eye-in-hand model with the TCP's three hinges and their actuators (not compiled);
    with ``lights``, also the eye view's lamps (:data:`EYE_LAMPS`), with ``occluders`` its
    occluder bodies (:data:`EYE_OCCLUDER`)."""
    spec = eye_spec(card, seed, features)
    if "lights" in features:
        for i in range(EYE_LAMPS):
            lamp = spec.worldbody.add_light()
            lamp.name = f"eye_lamp{i}"
            lamp.pos = [0.0, 0.0, 0.2]
            lamp.dir = [0.0, 0.0, -1.0]
            lamp.active = False
            lamp.cutoff = EYE_LAMP_CUTOFF
            lamp.exponent = 2
            lamp.castshadow = False
            lamp.diffuse = lamp.specular = lamp.ambient = [0.0, 0.0, 0.0]
    if "occluders" in features:
        for s in range(cond.OCCLUDER_SLOTS):
            body = spec.worldbody.add_body()
            body.name = f"{EYE_OCCLUDER}{s}"
            body.pos = list(cond.OCCLUDER_AWAY)
            geom = body.add_geom()
            geom.name = f"{EYE_OCCLUDER}{s}"
            geom.type = mujoco.mjtGeom.mjGEOM_BOX
            geom.size = [0.001, 0.001, 0.0005]
            geom.contype = geom.conaffinity = 0
            geom.group = EYE_OCCLUDER_GROUP
            geom.material = f"occ_{cond.OCCLUDER_KINDS[min(s, 2)]}"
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


def eye_occluder_frame(card: Card, wTc0: ArrayLike) -> cond.OccluderFrame:
    """Where the eye-in-hand camera's occluders go: its centre and axes at ``r0`` (``wTc0``,
    OpenCV axes), the board point on its optical axis, and the side of its square view
    there, so that an occluder covers up to the card's ``occluders`` fraction of the image."""
    T = np.asarray(wTc0, dtype=np.float64)
    c, R = T[:3, 3], T[:3, :3]
    w = R[:, 2]
    if w[2] >= -1e-9:
        raise ModelBuildError("the eye-in-hand camera does not look down at the board")
    dist = float(-c[2] / w[2])
    h = c + dist * w
    fovy = card.eye_in_hand.fovy  # type: ignore[union-attr]
    side = 2.0 * dist * math.tan(0.5 * fovy)
    t3 = lambda v: (float(v[0]), float(v[1]), float(v[2]))  # noqa: E731
    return cond.OccluderFrame(c=t3(c), h=t3(h), u=t3(R[:, 0]), v=t3(R[:, 1]), w=t3(w), side=side)


def _frame_quat(frame: cond.OccluderFrame) -> NDArray[np.float64]:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.array([frame.u, frame.v, frame.w]).T.reshape(9))
    return quat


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
        at_r0 = homogeneous(np.eye(3), reference_tcp(card))
        self._eye_frame = eye_occluder_frame(card, self.camera_pose(at_r0))
        self._eye_quat = _frame_quat(self._eye_frame)
        self._eye_slots = [
            (
                int(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, f"{EYE_OCCLUDER}{k}")),
                int(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, f"{EYE_OCCLUDER}{k}")),
            )
            for k in range(cond.OCCLUDER_SLOTS)
            if "occluders" in self.features
        ]
        self._eye_occluder: cond.OccluderDraw | None = None
        self._dimmed = [
            int(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_LIGHT, name))
            for name in EYE_DIMMED
            if "lights" in self.features
        ]
        m = self.model
        self._undimmed = (
            [(m.light_diffuse[i].copy(), m.light_ambient[i].copy()) for i in self._dimmed],
            (m.vis.headlight.diffuse.copy(), m.vis.headlight.ambient.copy()),
        )
        self._eye_lamps = [
            int(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_LIGHT, f"eye_lamp{i}"))
            for i in range(EYE_LAMPS)
            if "lights" in self.features
        ]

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

    def _ensure_capture(self) -> None:
        fresh = self._capture_generation != self._generation
        super()._ensure_capture()
        if fresh and (self._eye_slots or self._eye_lamps):
            self._place_eye_conditions()

    def _place_eye_conditions(self) -> None:
        """Put the eye-in-hand view's lamps, the dimming (:data:`EYE_DIMMED`) and the occluder
        of the current capture in the scene.  The lamps (stream :data:`STREAM_EYE_LAMPS`):
        each over a uniform point of the view, aimed near the point below it
        (:data:`EYE_LAMP_LEAN`), its diffuse and specular :data:`EYE_LAMP_GAIN` times the
        card's ``lights`` times a uniform.  The occluder:
        :func:`plant.sim.conditions.draw_occluder`, camera index the card's count."""
        m = self.model
        key = cond.capture_key(self.capture_seed, self._capture.index, STREAM_EYE_LAMPS)
        f = self._eye_frame
        strength = cond.effective_ranges(self.card, self.world).lights
        for i, lamp in enumerate(self._eye_lamps):
            u = [cond.uniform(key, 8 * i + k) for k in range(6)]
            at = [(u[0] - 0.5) * f.side, (u[1] - 0.5) * f.side]
            lo, hi = EYE_LAMP_HEIGHT
            z = lo + (hi - lo) * u[4]
            lean = EYE_LAMP_LEAN * z  # the aim point's offset from the point below the lamp
            pos = np.array([f.h[0] + at[0], f.h[1] + at[1], f.h[2] + z])
            aim = np.array([(2.0 * u[2] - 1.0) * lean, (2.0 * u[3] - 1.0) * lean, -z])
            gain = EYE_LAMP_GAIN * strength * (1.0 if self.world.extreme else u[5])
            m.light_pos[lamp] = pos
            m.light_dir[lamp] = aim / np.linalg.norm(aim)
            m.light_diffuse[lamp] = m.light_specular[lamp] = (gain,) * 3
            m.light_active[lamp] = 1 if gain > 0 else 0
        share = 1.0 if self.world.extreme else cond.uniform(key, 8 * EYE_LAMPS)
        dim = 1.0 - EYE_DIM * self.world.strength("lights") * share
        lights, (head_diffuse, head_ambient) = self._undimmed
        for i, (diffuse, ambient) in zip(self._dimmed, lights, strict=True):
            m.light_diffuse[i] = diffuse * dim
            m.light_ambient[i] = ambient * dim
        if self._dimmed:
            m.vis.headlight.diffuse = head_diffuse * dim
            m.vis.headlight.ambient = head_ambient * dim
        if not self._eye_slots:
            mujoco.mj_camlight(m, self.data)
            return
        occ = cond.draw_occluder(
            self.card,
            self.world,
            self.capture_seed,
            self._capture.index,
            self._eye_frame,
            self.card.cameras.count,
        )
        for (b, g), box in zip(self._eye_slots, occ.boxes, strict=True):
            if box is None:
                m.body_pos[b] = cond.OCCLUDER_AWAY
            else:
                m.body_pos[b] = box.centre
                m.body_quat[b] = self._eye_quat
                m.geom_size[g] = box.half
        mujoco.mj_kinematics(m, self.data)
        mujoco.mj_camlight(m, self.data)
        self._eye_occluder = occ

    @property
    def eye_occlusion(self) -> float:
        """The fraction of the eye-in-hand image an occluder covers at the current capture
        (a segmentation render; 0 with none in view)."""
        self._sync()
        self._ensure_capture()
        if self._eye_occluder is None or self._eye_occluder.kind is None:
            return 0.0
        w, h = self.card.eye_in_hand.image_size  # type: ignore[union-attr]
        renderer = self._renderer_for(w, h, segment=True)
        renderer.set_groups(EYE_GROUPS)
        objid = renderer.segment(self.model, self.data, CAMERA)
        geoms = self._occluder_geoms()[0] + [g for _, g in self._eye_slots]
        return float(np.isin(objid, geoms).mean())

    def render_eye(self) -> NDArray[np.uint8]:
        """A capture of the eye-in-hand camera, ``uint8 [H, W, 3]`` at the card's image size
        (its lights and occluders, and the fixed cameras' occluders where they are in its
        view; no sensor noise)."""
        w, h = self.card.eye_in_hand.image_size  # type: ignore[union-attr]
        return self.render_camera(CAMERA, w, h, EYE_GROUPS).copy()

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
    "EYE_GROUPS",
    "EYE_LAMPS",
    "EYE_OCCLUDER",
    "EYE_OCCLUDER_GROUP",
    "HINGES",
    "KP_ROT",
    "KV_ROT",
    "EyePlant",
    "euler_xyz",
    "eye_occluder_frame",
    "rotation_xyz",
    "turning_spec",
]
