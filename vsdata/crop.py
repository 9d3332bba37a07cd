"""Crops around the projected approximate hole position, laid out so ``u`` runs along +x.

A crop is a square of side ``side`` (metres, in the plane through ``h``
orthogonal to the view ray) resampled to ``r x r`` pixels.  Its horizontal axis
is the camera's error direction ``u`` and its vertical axis points down in the
image, so a horizontal mirror of a crop maps ``y`` to ``-y``.  The crop's
focal length in crop pixels is ``f = r z / side``, hence ``y = q / side``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vsdata.camera import Camera
from vsdata.labels import error_directions, unit
from vsdata.types import FloatArray


@dataclass(frozen=True)
class CropGeometry:
    """Where one camera's crop lies: its error direction, depth and focal length in crop pixels."""

    u: FloatArray
    z: float
    f: float
    corners_px: FloatArray  # image pixels of the crop corners (tl, tr, br, bl)


def crop_geometry(camera: Camera, h: ArrayLike, l: ArrayLike, side: float, r: int) -> CropGeometry:  # noqa: E741
    """Geometry of the crop of ``camera`` around ``h`` with the calibrated (nominal) camera."""
    hv = np.asarray(h, dtype=np.float64)
    u = error_directions(l, hv, camera.position[None, :])[0]
    view = unit(hv - camera.position)
    down = unit(np.cross(view, u))
    half = 0.5 * side
    corners = np.array(
        [
            hv - half * u - half * down,
            hv + half * u - half * down,
            hv + half * u + half * down,
            hv - half * u + half * down,
        ]
    )
    z = camera.depth(hv)
    return CropGeometry(u=u, z=z, f=r * z / side, corners_px=camera.project(corners))


def extract_crop(
    image: NDArray[np.uint8], geometry: CropGeometry, r: int, oversample: int = 2
) -> NDArray[np.uint8]:
    """Resample ``image [H, W, 3]`` into the ``r x r`` crop described by ``geometry``.

    The plane is warped exactly (a homography) at ``oversample * r`` pixels and
    area-averaged down to ``r``, which anti-aliases without blurring the label.
    """
    big = r * oversample
    # OpenCV convention: integer coordinates are pixel centres, so the crop's
    # outer edges lie half a pixel outside its first and last pixel centres.
    lo, hi = -0.5, big - 0.5
    dst = np.array([[lo, lo], [hi, lo], [hi, hi], [lo, hi]], dtype=np.float32)
    src = geometry.corners_px.astype(np.float32)
    homography = cv2.getPerspectiveTransform(src, dst)
    warped = cv2.warpPerspective(
        image, homography, (big, big), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    if oversample == 1:
        return np.ascontiguousarray(warped)
    return np.ascontiguousarray(cv2.resize(warped, (r, r), interpolation=cv2.INTER_AREA))
