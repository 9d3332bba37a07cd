"""Offscreen rendering of the plant and the conversion of MuJoCo cameras to OpenCV calibrations.

Rendering goes through MuJoCo's OpenGL renderer (``MUJOCO_GL=egl`` by
default here).  Shadows and reflections are off unless the card asks for
shadows, and the MJCF turns multisampling off and keeps the scene to a dozen
geoms of few vertices (see :mod:`plant.sim.mjcf`), so a camera at the cards' 160 px
renders in about a millisecond on a 2-core CPU (Mesa llvmpipe, whose cost is
per vertex and per draw call more than per pixel).

A MuJoCo camera looks along its -z axis with +y up; the OpenCV camera of
:class:`vsdata.camera.Camera` has x right, y down, z forward, so
``R_opencv = cam_xmat @ diag(1, -1, -1)``.  MuJoCo puts the optical axis
through the image centre and ``fovy`` spans the full image height:
``f = (H / 2) / tan(fovy / 2)``, ``cx = (W - 1) / 2``, ``cy = (H - 1) / 2``
(integer pixel coordinates are pixel centres).
"""

from __future__ import annotations

import math
import os
import threading
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from vsdata.camera import Camera
from vsdata.crop import CropGeometry, crop_geometry, extract_crop

_FLIP = np.diag([1.0, -1.0, -1.0])


def camera_from_mujoco(
    model: mujoco.MjModel, data: mujoco.MjData, name: str, width: int, height: int
) -> Camera:
    """The OpenCV-convention calibration of MuJoCo camera ``name`` as posed in ``data``.

    ``data`` must have had its kinematics computed (``mj_forward`` or ``mj_kinematics``
    followed by ``mj_camlight``).
    """
    cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    if cam_id < 0:
        from plant.errors import ModelBuildError

        raise ModelBuildError(f"the model has no camera {name!r}")
    rotation = data.cam_xmat[cam_id].reshape(3, 3) @ _FLIP
    fovy = math.radians(float(model.cam_fovy[cam_id]))
    f = 0.5 * height / math.tan(0.5 * fovy)
    # Re-orthonormalise: cam_xmat is float64 but may carry rounding from quaternions.
    u, _, vt = np.linalg.svd(rotation)
    rotation = u @ vt
    return Camera(
        name=name,
        width=width,
        height=height,
        fx=f,
        fy=f,
        cx=0.5 * (width - 1),
        cy=0.5 * (height - 1),
        rotation=rotation,
        position=data.cam_xpos[cam_id].copy(),
    )


def _gl_context_class() -> Any:
    """The GL context class for ``MUJOCO_GL`` (default ``egl``), whatever was imported first."""
    backend = os.environ.get("MUJOCO_GL", "egl").lower()
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    else:
        GLContext = mujoco.GLContext
    return GLContext


class SceneRenderer:
    """Offscreen renderer of fixed size: one GL context, shadows and reflections set once.

    Built from the low-level API (``MjrContext``, ``mjv_updateScene``,
    ``mjr_render``) so one context serves every model compiled from the same
    MJCF (the variation changes no asset): :func:`shared_renderer` keeps one
    per thread, MJCF and size, and a new plant does not pay for a new context.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        width: int,
        height: int,
        shadows: bool = False,
        segment: bool = False,
    ):
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            from plant.errors import ModelBuildError

            raise ModelBuildError(
                f"image {width}x{height} exceeds the offscreen buffer"
                f" {model.vis.global_.offwidth}x{model.vis.global_.offheight} of the MJCF"
            )
        self.width = width
        self.height = height
        self._gl = _gl_context_class()(width, height)
        self._gl.make_current()
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scene = mujoco.MjvScene(model, maxgeom=max(1000, 4 * model.ngeom))
        flags = self._scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(shadows)
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False
        # segmentation: every geom drawn flat in the colour of its scene index + 1
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = bool(segment)
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = bool(segment)
        self.segmenting = bool(segment)
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._buffer = np.empty((height, width, 3), dtype=np.uint8)
        self.option = mujoco.MjvOption()

    def set_groups(self, groups: Sequence[int]) -> None:
        """Render only the geoms of these groups (0..5)."""
        show = set(groups)
        for g in range(len(self.option.geomgroup)):
            self.option.geomgroup[g] = 1 if g in show else 0

    def render(
        self, model: mujoco.MjModel, data: mujoco.MjData, camera: str | int
    ) -> NDArray[np.uint8]:
        """One RGB image ``uint8 [H, W, 3]`` (rows top to bottom) of a model camera."""
        cam_id = camera
        if isinstance(camera, str):
            cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if not 0 <= int(cam_id) < model.ncam:
            from plant.errors import ModelBuildError

            raise ModelBuildError(f"the model has no camera {camera!r}")
        self._gl.make_current()
        self._camera.fixedcamid = int(cam_id)
        mujoco.mjv_updateScene(
            model, data, self.option, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        mujoco.mjr_render(self._rect, self._scene, self._con)
        mujoco.mjr_readPixels(self._buffer, None, self._rect, self._con)
        return np.ascontiguousarray(self._buffer[::-1])

    def segment(
        self, model: mujoco.MjModel, data: mujoco.MjData, camera: str | int
    ) -> NDArray[np.int32]:
        """The geom id seen at every pixel ``int32 [H, W]`` (-1: none), from a renderer made
        with ``segment=True`` (as ``mujoco.Renderer`` decodes it)."""
        if not self.segmenting:
            raise ValueError("this renderer was not made for segmentation")
        rgb = self.render(model, data, camera).astype(np.int64)
        seg = rgb[:, :, 0] + rgb[:, :, 1] * 256 + rgb[:, :, 2] * 65536
        n = self._scene.ngeom
        lookup = np.full(n + 1, -1, dtype=np.int32)
        for i in range(n):
            g = self._scene.geoms[i]
            if g.segid >= 0 and g.objtype == int(mujoco.mjtObj.mjOBJ_GEOM):
                lookup[g.segid + 1] = g.objid
        seg[(seg < 0) | (seg > n)] = 0
        out: NDArray[np.int32] = lookup[seg]
        return out

    def close(self) -> None:
        """Free the GL context (the renderer is unusable afterwards)."""
        if self._con is not None:
            self._gl.make_current()
            self._con.free()
            self._con = None
            self._gl.free()


_SHARED: dict[tuple[int, int, str, int, int, bool, bool], SceneRenderer] = {}


def shared_renderer(
    model: mujoco.MjModel,
    mjcf_key: str,
    width: int,
    height: int,
    shadows: bool = False,
    segment: bool = False,
) -> SceneRenderer:
    """This thread's renderer for models of the MJCF named by ``mjcf_key`` at this size."""
    # Keyed by process too: a forked child must not reuse its parent's GL context.
    key = (os.getpid(), threading.get_ident(), mjcf_key, width, height, bool(shadows), segment)
    renderer = _SHARED.get(key)
    if renderer is None:
        renderer = _SHARED[key] = SceneRenderer(model, width, height, shadows, segment)
    return renderer


def close_shared_renderers() -> None:
    """Free this thread's shared GL contexts (a later render creates them again)."""
    me = (os.getpid(), threading.get_ident())
    for key in [k for k in _SHARED if k[:2] == me]:
        _SHARED.pop(key).close()


class CropSet:
    """The crops of several cameras around the same hole estimate, geometry computed once."""

    def __init__(
        self,
        cameras: Sequence[Camera],
        h: NDArray[np.float64],
        l: NDArray[np.float64],  # noqa: E741
        side: float,
        r: int,
        oversample: int,
    ):
        self.geometries: tuple[CropGeometry, ...] = tuple(
            crop_geometry(cam, h, l, side, r) for cam in cameras
        )
        self.r = r
        self.oversample = oversample

    def extract(self, images: Sequence[NDArray[np.uint8]]) -> NDArray[np.uint8]:
        """Crops ``uint8 [cams, r, r, 3]`` of the full images, one per camera."""
        if len(images) != len(self.geometries):
            raise ValueError(f"expected {len(self.geometries)} images, got {len(images)}")
        return np.stack(
            [
                extract_crop(img, geo, self.r, self.oversample)
                for img, geo in zip(images, self.geometries, strict=True)
            ]
        )
