"""Pinhole camera calibration in the OpenCV / ROS ``CameraInfo`` convention.

The camera frame has x right, y down and z forward (optical axis); the
extrinsics are given as the world-from-camera rotation and the camera centre
in world coordinates, so ``x_cam = R_wc.T @ (x_world - position)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from vsdata.errors import CalibrationError
from vsdata.types import FloatArray


@dataclass(frozen=True)
class Camera:
    """Intrinsics and extrinsics of one calibrated camera."""

    name: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    rotation: FloatArray  # world-from-camera, 3x3, OpenCV axes
    position: FloatArray  # camera centre in the world, metres

    def __post_init__(self) -> None:
        rotation = np.asarray(self.rotation, dtype=np.float64)
        position = np.asarray(self.position, dtype=np.float64)
        object.__setattr__(self, "rotation", rotation)
        object.__setattr__(self, "position", position)
        where = f"camera {self.name!r}"
        if rotation.shape != (3, 3) or position.shape != (3,):
            raise CalibrationError(f"{where}: rotation must be 3x3 and position 3-vector")
        if not (np.all(np.isfinite(rotation)) and np.all(np.isfinite(position))):
            raise CalibrationError(f"{where}: extrinsics contain NaN or inf")
        if (
            not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-6)
            or np.linalg.det(rotation) <= 0
        ):
            raise CalibrationError(f"{where}: rotation is not a proper rotation matrix")
        for key in ("fx", "fy", "cx", "cy"):
            value = getattr(self, key)
            if not np.isfinite(value):
                raise CalibrationError(f"{where}: {key} is not finite")
        if self.fx <= 0 or self.fy <= 0:
            raise CalibrationError(f"{where}: focal lengths must be positive")
        if self.width <= 0 or self.height <= 0:
            raise CalibrationError(f"{where}: image size must be positive")

    @property
    def K(self) -> FloatArray:
        """The 3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_camera(self, points: ArrayLike) -> FloatArray:
        """World points ``[..., 3]`` expressed in the camera frame."""
        pts = np.asarray(points, dtype=np.float64)
        out: FloatArray = (pts - self.position) @ self.rotation
        return out

    def depth(self, point: ArrayLike) -> float:
        """Depth (z along the optical axis) of a world point, metres."""
        return float(self.to_camera(point)[..., 2])

    def project(self, points: ArrayLike) -> FloatArray:
        """Pixel coordinates ``[..., 2]`` (x right, y down) of world points."""
        cam = self.to_camera(points)
        if np.any(cam[..., 2] <= 0):
            raise CalibrationError(f"camera {self.name!r}: point behind the camera")
        u = self.fx * cam[..., 0] / cam[..., 2] + self.cx
        v = self.fy * cam[..., 1] / cam[..., 2] + self.cy
        return np.stack([u, v], axis=-1)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (lists of floats)."""
        return {
            "name": self.name,
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "rotation": self.rotation.tolist(),
            "position": self.position.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Camera:
        """Inverse of :meth:`to_dict`; a malformed entry raises :class:`CalibrationError`."""
        try:
            return cls(
                name=str(data["name"]),
                width=int(data["width"]),
                height=int(data["height"]),
                fx=float(data["fx"]),
                fy=float(data["fy"]),
                cx=float(data["cx"]),
                cy=float(data["cy"]),
                rotation=np.asarray(data["rotation"], dtype=np.float64),
                position=np.asarray(data["position"], dtype=np.float64),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"malformed camera calibration: {exc!r}") from None


def look_at(
    name: str,
    position: ArrayLike,
    target: ArrayLike,
    width: int,
    height: int,
    fovy: float,
    up: ArrayLike = (0.0, 0.0, 1.0),
) -> Camera:
    """A zero-roll camera at ``position`` looking at ``target``; ``fovy`` vertical, radians."""
    pos = np.asarray(position, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - pos
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(right) < 1e-9:
        raise CalibrationError(f"camera {name!r}: view direction is parallel to up")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward], axis=1)
    f = 0.5 * height / np.tan(0.5 * fovy)
    # Principal point at the image centre; integer pixel coordinates are pixel centres.
    return Camera(name, width, height, f, f, 0.5 * (width - 1), 0.5 * (height - 1), rotation, pos)
