"""The one-image dataset (Bateux et al. Sec. IV-A): pose draws and views by homography.

From one reference image ``I0`` of a plane (the board), a virtual camera at ``c0Tc``
sees what :func:`vsdata.pose.plane_homography` maps ``I0`` to; pixels it sees beyond
``I0`` are black, as in the paper, unless the views are warped from a wider image of the
same pose (``ViewSynth(..., source=)``).  The poses are drawn as the paper draws them:

* ``coarse``: 10,000 from ``N(0, diag(σ))`` with ``σ = (1 cm, 1 cm, 1 cm, 10°, 10°,
  20°)`` for ``(tx, ty, tz, θux, θuy, θuz)`` at a depth of 20 cm; here the translations
  scale with the card's working distance (``σ_t d / 0.2 m``), the angles do not;
* ``fine``: 1,000 more at 1/100 of the variance (``σ/10``), for the last millimetre.

``θu`` is drawn component-wise (the label's own coordinates).  Views are warped at twice
their side and area-averaged down (less aliasing than one warp at the final size).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vsdata.errors import PoseError
from vsdata.pose import plane_homography, pose_from_vector, rescale_intrinsics
from vsdata.types import FloatArray

PAPER_DEPTH = 0.2
"""The camera-plane depth of the paper's draw (m)."""
PAPER_SIGMA = (0.01, 0.01, 0.01, math.radians(10.0), math.radians(10.0), math.radians(20.0))
"""The paper's standard deviations of ``(tx, ty, tz)`` (m) and ``θu`` (rad) at 20 cm."""
FINE_SHARE = 1.0 / 11.0
"""Share of the fine draw in the paper's 11,000 views."""
OVERSAMPLE = 2


@dataclass(frozen=True)
class Draw:
    """A Gaussian draw of poses: name, count and the six standard deviations."""

    name: str
    count: int
    sigma: tuple[float, float, float, float, float, float]

    def to_dict(self) -> dict[str, object]:
        """JSON form (``info.draws``)."""
        return {"name": self.name, "count": self.count, "sigma": list(self.sigma)}


def paper_draws(views: int, depth: float) -> tuple[Draw, Draw]:
    """The paper's coarse and fine draws for ``views`` views (10:1) at ``depth`` metres."""
    if views < 2:
        raise PoseError(f"views: need at least 2 (a coarse and a fine draw), got {views}")
    fine = max(1, round(views * FINE_SHARE))
    k = depth / PAPER_DEPTH
    coarse_sigma = tuple(s * k for s in PAPER_SIGMA[:3]) + PAPER_SIGMA[3:]
    fine_sigma = tuple(s / 10.0 for s in coarse_sigma)
    return (
        Draw("coarse", views - fine, coarse_sigma),  # type: ignore[arg-type]
        Draw("fine", fine, fine_sigma),  # type: ignore[arg-type]
    )


def draw_poses(draw: Draw, rng: np.random.Generator) -> NDArray[np.float64]:
    """``draw.count`` poses ``c0Tc`` ``[n, 4, 4]``."""
    vectors = rng.normal(size=(draw.count, 6)) * np.asarray(draw.sigma)
    return poses_from_vectors(vectors)


def poses_from_vectors(vectors: ArrayLike) -> NDArray[np.float64]:
    """Poses ``[n, 4, 4]`` of ``(c0tc, θu)`` vectors ``[n, 6]`` (PoseError naming a bad row)."""
    arr = np.asarray(vectors, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 6:
        raise PoseError(f"poses: expected an [n, 6] array of (c0tc, thetau), got {arr.shape}")
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        raise PoseError(
            f"poses: NaN or inf in {int(bad.sum())} rows (first: row {int(np.argmax(bad))})"
        )
    return np.stack([pose_from_vector(v) for v in arr]) if len(arr) else np.zeros((0, 4, 4))


class ViewSynth:
    """Warps one reference image into ``r x r`` views of virtual cameras.

    The views have the reference camera's intrinsics ``K0`` rescaled to ``r``.  ``source``
    (an image and its intrinsics, taken at the same pose ``r0``) is what they are warped
    from instead of ``reference``: a wider image of ``r0`` (the same focal length, more
    pixels) lets views reach beyond ``I0`` without the black border, whose width would
    tell the pose where a real camera sees board."""

    def __init__(
        self,
        reference: NDArray[np.uint8],
        K0: ArrayLike,
        n: ArrayLike,
        d: float,
        r: int,
        source: tuple[NDArray[np.uint8], ArrayLike] | None = None,
    ) -> None:
        h, w = reference.shape[:2]
        self.reference = np.ascontiguousarray(reference)
        self.K0 = np.asarray(K0, dtype=np.float64)
        self.n, self.d, self.r = np.asarray(n, dtype=np.float64), float(d), int(r)
        self.K_big = rescale_intrinsics(self.K0, OVERSAMPLE * r / w)
        self.size = (OVERSAMPLE * r, OVERSAMPLE * r)
        if h != w:
            raise PoseError(f"reference image: must be square, got {w}x{h}")
        if source is None:
            self.source, self.K_source = self.reference, self.K0
        else:
            self.source = np.ascontiguousarray(source[0])
            self.K_source = np.asarray(source[1], dtype=np.float64)
            if self.source.ndim != 3 or self.K_source.shape != (3, 3):
                raise PoseError("source: expected an [H, W, 3] image and its 3x3 intrinsics")

    def homography(self, c0Tc: ArrayLike) -> FloatArray:
        """``H`` from the source's (``I0``'s) pixels to the oversampled view's."""
        return plane_homography(self.K_source, c0Tc, self.n, self.d, self.K_big)

    def view(self, c0Tc: ArrayLike) -> NDArray[np.uint8]:
        """The ``r x r`` view of the camera at ``c0Tc``."""
        big = cv2.warpPerspective(
            self.source,
            self.homography(c0Tc),
            self.size,
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
        small = cv2.resize(big, (self.r, self.r), interpolation=cv2.INTER_AREA)
        return np.asarray(small, dtype=np.uint8)

    def views(self, poses: Sequence[ArrayLike] | NDArray[np.float64]) -> NDArray[np.uint8]:
        """Views ``uint8 [n, r, r, 3]`` of poses ``[n, 4, 4]`` (PoseError naming a pose
        whose camera does not see the plane in front of it)."""
        out = np.empty((len(poses), self.r, self.r, 3), np.uint8)
        for k, T in enumerate(poses):
            try:
                out[k] = self.view(T)
            except PoseError as exc:
                raise PoseError(f"pose {k}: {exc}") from None
        return out
