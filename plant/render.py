"""Offscreen rendering of the plant and the conversion of MuJoCo cameras to OpenCV calibrations.

Rendering goes through :class:`mujoco.Renderer` (``MUJOCO_GL=egl`` by
default here).  Shadows and reflections are off unless the card asks for
shadows, and the MJCF turns multisampling off, so 2 cameras at 256 px render
at hundreds of frames per second on a CPU.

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
from collections.abc import Sequence

import mujoco
import numpy as np
from numpy.typing import NDArray

from vsdata.camera import Camera
from vsdata.crop import CropGeometry, crop_geometry, extract_crop

os.environ.setdefault("MUJOCO_GL", "egl")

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


class SceneRenderer:
    """A :class:`mujoco.Renderer` of fixed size with shadows and reflections set once."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int, shadows: bool = False):
        self.model = model
        self.width = width
        self.height = height
        self._renderer = mujoco.Renderer(model, height=height, width=width)
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(shadows)
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False
        self.option = mujoco.MjvOption()

    def set_groups(self, groups: Sequence[int]) -> None:
        """Render only the geoms of these groups (0..5)."""
        show = set(groups)
        for g in range(len(self.option.geomgroup)):
            self.option.geomgroup[g] = 1 if g in show else 0

    def render(self, data: mujoco.MjData, camera: str | int) -> NDArray[np.uint8]:
        """One RGB image ``uint8 [H, W, 3]`` of ``camera`` (rows top to bottom)."""
        self._renderer.update_scene(data, camera=camera, scene_option=self.option)
        image: NDArray[np.uint8] = self._renderer.render()
        return image

    def close(self) -> None:
        """Free the GL context."""
        self._renderer.close()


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
