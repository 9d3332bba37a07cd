"""The eye-in-hand camera of a card's ``[eye_in_hand]`` and its reference image ``I0``.

The plant's MJCF (:func:`plant.sim.mjcf.build_mjcf`, unchanged) is loaded as an
``mujoco.MjSpec`` and grows, for this use only:

* the camera ``eye`` in the body ``tcp`` at the card's flange offset, looking along
  ``l`` (MuJoCo's camera axes: −z forward, +y up), its image x along the TCP's +x turned
  by ``yaw``; fovy and resolution from the card;
* the board's look across the whole view: a textured visual plate ``pcb`` (group 1,
  ``contype = conaffinity = 0``) :data:`PLATE_LIFT` above the board top, round a plain
  keep-out square over the holes where the MJCF's own board shows; its texture is
  :func:`plant.sim.pcb.pcb_texture` of the card's seed.

The reference pose ``r0``: the TCP over the nominal hole, the camera ``height`` above
the board top.  :func:`render_reference` gives ``I0`` there with the camera's
calibration and the board plane in its frame (``n``, ``d``: :mod:`vsdata.pose`).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from plant.errors import ModelBuildError
from plant.sim.mjcf import build_mjcf
from plant.sim.pcb import pcb_texture
from plant.sim.render import SceneRenderer, camera_from_mujoco
from vsdata.camera import Camera
from vsdata.cards import Card, EyeInHand
from vsdata.pose import check_pose
from vsdata.types import FloatArray

CAMERA = "eye"
PLATE_LIFT = 1e-6
"""Height of the textured plate above the board top (m): under the traces and pads."""
KEEPOUT = 0.015
"""Half side of the square over the holes the plate leaves to the MJCF's board (m)."""
_FLIP = np.diag([1.0, -1.0, -1.0])  # OpenCV camera axes from MuJoCo's
LIT_CELL = 4e-3
"""Side of the plate's squares (m) in a scene with local lights: a light's cone is ~30 mm
across at the board (:mod:`plant.sim.conditions`)."""
TEXEL = 0.2e-3
"""Texture resolution (m per texel): ~4 texels per pixel of LED's view at 128 px."""


def _eye(card: Card) -> EyeInHand:
    if card.eye_in_hand is None:
        raise ModelBuildError(f"card {card.name!r} has no [eye_in_hand] section")
    return card.eye_in_hand


def reference_tcp(card: Card) -> FloatArray:
    """The TCP position at the reference pose ``r0`` (world, metres)."""
    eye = _eye(card)
    return np.array([0.0, 0.0, eye.height - eye.offset[2]])


def plate_square(card: Card) -> tuple[tuple[float, float], float]:
    """Centre (board x, y) and side of the textured plate: the view at ``r0`` with room for
    its diagonal."""
    eye = _eye(card)
    half = 1.5 * eye.height * math.tan(0.5 * eye.fovy)
    return (eye.offset[0], eye.offset[1]), 2.0 * half


def _plate_mesh(
    spec: mujoco.MjSpec, centre: tuple[float, float], side: float, cell: float | None = None
) -> None:
    """The plate round the keep-out: four quads, each cut into squares of ``cell`` (m) at
    most where the scene has local lights (MuJoCo lights per vertex: a light's spot on the
    board shows only where the mesh has vertices to light)."""
    x0, x1 = centre[0] - side / 2, centre[0] + side / 2
    y0, y1 = centre[1] - side / 2, centre[1] + side / 2
    k = KEEPOUT
    if not (x0 < -k and x1 > k and y0 < -k and y1 > k):
        raise ModelBuildError("the eye-in-hand view does not surround the holes' keep-out")
    quads = [(x0, x1, y0, -k), (x0, x1, k, y1), (x0, -k, -k, k), (k, x1, -k, k)]
    verts: list[float] = []
    tex: list[float] = []
    faces: list[int] = []
    for a, b, c, d in quads:
        nx = 1 if cell is None else max(1, math.ceil((b - a) / cell))
        ny = 1 if cell is None else max(1, math.ceil((d - c) / cell))
        base = len(verts) // 3
        for iy in range(ny + 1):
            for ix in range(nx + 1):
                x, y = a + (b - a) * ix / nx, c + (d - c) * iy / ny
                verts += [x, y, PLATE_LIFT]
                # texture row 0 is board +y: v runs down the image
                tex += [(x - x0) / side, (y1 - y) / side]
        for iy in range(ny):
            for ix in range(nx):
                v = base + iy * (nx + 1) + ix
                w = v + nx + 1
                faces += [v, v + 1, w + 1, v, w + 1, w]
    mesh = spec.add_mesh()
    mesh.name = "pcb"
    mesh.uservert = verts
    mesh.usertexcoord = tex
    mesh.userface = faces
    mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL


def card_seed(card: Card) -> int:
    """The seed of the card's board look (its name's CRC, as the clutter's)."""
    return zlib.crc32(card.name.encode())


def eye_spec(
    card: Card, seed: int | None = None, features: frozenset[str] = frozenset()
) -> mujoco.MjSpec:
    """The plant's MJCF (with the conditions' ``features``, :func:`build_mjcf`) with the
    eye-in-hand camera and the textured board (not compiled)."""
    eye = _eye(card)
    spec = mujoco.MjSpec.from_string(build_mjcf(card, features))
    centre, side = plate_square(card)
    texels = math.ceil(side / TEXEL)
    image = pcb_texture(card_seed(card) if seed is None else seed, centre, side, texels, KEEPOUT)
    tex = spec.add_texture()
    tex.name = "pcb"
    tex.type = mujoco.mjtTexture.mjTEXTURE_2D
    tex.width, tex.height, tex.nchannel = texels, texels, 3
    tex.data = image.tobytes()
    mat = spec.add_material()
    mat.name = "pcb"
    mat.specular, mat.shininess = 0.3, 0.5
    textures = [""] * len(mat.textures)
    textures[int(mujoco.mjtTextureRole.mjTEXROLE_RGB)] = "pcb"
    mat.textures = textures
    _plate_mesh(spec, centre, side, LIT_CELL if "lights" in features else None)
    board = spec.body("board")
    plate = board.add_geom()
    plate.name = "pcb"
    plate.type = mujoco.mjtGeom.mjGEOM_MESH
    plate.meshname = "pcb"
    plate.material = "pcb"
    plate.contype = plate.conaffinity = 0
    plate.group = 1
    tcp = spec.body("tcp")
    cam = tcp.add_camera()
    cam.name = CAMERA
    cam.pos = list(eye.offset)
    cam.quat = [math.cos(eye.yaw / 2), 0.0, 0.0, math.sin(eye.yaw / 2)]
    cam.fovy = math.degrees(eye.fovy)
    cam.resolution = list(eye.image_size)
    return spec


@dataclass(frozen=True)
class Reference:
    """``I0`` and what the pose task needs of it: the camera's calibration at ``r0``
    (world-from-camera) and the board plane in its frame (``nᵀ X0 = d``)."""

    image: NDArray[np.uint8]  # [H, W, 3] RGB
    camera: Camera
    n: FloatArray
    d: float


def board_plane(camera: Camera) -> tuple[FloatArray, float]:
    """The nominal board top (world ``z = 0``) in the frame of ``camera`` as ``nᵀX = d``:
    ``n`` towards the board, ``d`` the camera's height above it."""
    n: FloatArray = camera.rotation.T @ np.array([0.0, 0.0, -1.0])
    return n, float(camera.position[2])


class EyeRenderer:
    """Renders the eye-in-hand camera of one card: the model compiled and the GL context
    made once."""

    def __init__(self, card: Card, seed: int | None = None) -> None:
        self.card = card
        self.eye = _eye(card)
        try:
            self.model = eye_spec(card, seed).compile()
        except (ValueError, mujoco.FatalError) as exc:
            raise ModelBuildError(f"the eye-in-hand model does not compile: {exc}") from None
        self.data = mujoco.MjData(self.model)
        w, h = self.eye.image_size
        self._renderer = SceneRenderer(self.model, w, h)

    def render(self, tcp: FloatArray) -> Reference:
        """The image with the TCP at ``tcp`` (world; the TCP does not turn yet)."""
        self.data.qpos[:3] = tcp
        mujoco.mj_forward(self.model, self.data)
        w, h = self.eye.image_size
        image = self._renderer.render(self.model, self.data, CAMERA)
        camera = camera_from_mujoco(self.model, self.data, CAMERA, w, h)
        n, d = board_plane(camera)
        return Reference(image.copy(), camera, n, d)

    def render_at(self, c0Tc: FloatArray) -> NDArray[np.uint8]:
        """The plant's own image of a virtual camera at ``c0Tc`` from the reference camera
        (the TCP at ``r0``, the camera moved and turned on the flange): what the homography
        of the board plane approximates (exactly, for the board without the parts on it)."""
        T = check_pose(c0Tc, "c0Tc")
        cam_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA)
        pos0 = self.model.cam_pos[cam_id].copy()
        quat0 = self.model.cam_quat[cam_id].copy()
        ref = self.render(reference_tcp(self.card)).camera
        R = ref.rotation @ T[:3, :3]  # world-from-camera, OpenCV axes (the TCP does not turn)
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, (R @ _FLIP).ravel())
        try:
            self.model.cam_pos[cam_id] = pos0 + ref.rotation @ T[:3, 3]
            self.model.cam_quat[cam_id] = quat
            mujoco.mj_forward(self.model, self.data)
            return self._renderer.render(self.model, self.data, CAMERA).copy()
        finally:
            self.model.cam_pos[cam_id] = pos0
            self.model.cam_quat[cam_id] = quat0

    def close(self) -> None:
        """Free the GL context."""
        self._renderer.close()


MAX_MARGIN = 3.0
"""Widest :func:`render_wide` (the MJCF's offscreen buffer is 1280 px)."""


def render_wide(
    card: Card, margin: float, seed: int | None = None
) -> tuple[NDArray[np.uint8], FloatArray]:
    """The eye-in-hand image at ``r0`` ``margin`` times as wide (``ceil(margin w)`` px, the
    same focal length: ``fovy = 2 atan(W/w tan(fovy/2))``) and its intrinsics: the source
    of one-image views that reach beyond ``I0`` (:class:`vsdata.single_image.ViewSynth`).
    Beyond the textured plate it shows what the plant's camera would: the rest of the
    scene."""
    eye = _eye(card)
    if not (math.isfinite(margin) and 1.0 <= margin <= MAX_MARGIN):
        raise ModelBuildError(f"margin must be in [1, {MAX_MARGIN:g}], got {margin!r}")
    w = eye.image_size[0]
    width = math.ceil(margin * w - 1e-9)
    spec = eye_spec(card, seed)
    cam = spec.camera(CAMERA)
    cam.fovy = math.degrees(2.0 * math.atan(width / w * math.tan(0.5 * eye.fovy)))
    cam.resolution = [width, width]
    try:
        model = spec.compile()
    except (ValueError, mujoco.FatalError) as exc:
        raise ModelBuildError(f"the eye-in-hand model does not compile: {exc}") from None
    data = mujoco.MjData(model)
    data.qpos[:3] = reference_tcp(card)
    mujoco.mj_forward(model, data)
    renderer = SceneRenderer(model, width, width)
    try:
        image = renderer.render(model, data, CAMERA).copy()
    finally:
        renderer.close()
    return image, camera_from_mujoco(model, data, CAMERA, width, width).K


def render_reference(card: Card, seed: int | None = None) -> Reference:
    """``I0``: the eye-in-hand image at the reference pose ``r0`` of ``card``."""
    renderer = EyeRenderer(card, seed)
    try:
        return renderer.render(reference_tcp(card))
    finally:
        renderer.close()
