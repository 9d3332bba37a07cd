"""Photometric refinement of the pose net's estimate: the capture aligned to ``I*``.

Why: at the net's 128 px a tilt and the translation that moves the view's centre alike
differ by a fraction of a pixel (0.25 deg of tilt at 200 mm, what 1 mm of translation
needs, changes the view's scale across its half-width by ~0.16 px), so the net alone
does not separate them and full 6-DOF servoing misses its figures.  The full capture
(384 px for LED) holds that difference, and the board plane makes it measurable: the
plane ``n*ᵀX = d*`` of the desired camera ``c*`` induces a homography between ``I*`` and
the current capture, and with the plane known the homography gives ``c*Tc`` exactly
(:func:`vsdata.pose.pose_from_plane_homography`).

The refiner is a pose estimator of :func:`plant.cell.pbvs_loop.run_pbvs` around the
net's: it starts from the homography of the net's ``c*Tc`` and maximises the enhanced
correlation coefficient (ECC, Evangelidis & Psarakis 2008, ``cv2.findTransformECC``)
between ``I*`` and the capture over homographies, coarse to fine on a pyramid (the net
need only bring the capture within a few pixels of ``I*`` at the coarsest level).  The
images are grey and high-passed (minus a Gaussian blur of ``highpass`` px): ECC is
invariant to a global gain and offset, and the high-pass removes the slow shading that
local lamps and dimmed lights add over that.

It is the photometric final stage of direct visual servoing (Collewet & Marchand's DVS,
which Bateux et al. compare their CNN against), used where DVS is weak no longer: the net
brings the camera into its basin.  Safety: the refined pose is taken only where ECC
converged with a correlation of at least ``min_correlation`` between ``I*`` and the
capture drawn back through the refined homography; otherwise the net's estimate is
returned unchanged and :attr:`PhotometricRefiner.last` says why (an occluder across the
view, or a capture outside the basin, then falls back to the net).  No bound on how far
the refinement moves the net's estimate: the net's error along the direction it cannot
see, tilt against translation, is what the refinement is for (20 mm and 5 deg at the
paper's spread), and at a steep view a right refinement moves the image's corners by
hundreds of pixels; a wrong alignment shows in the correlation instead (in a probe of 30
captures under the eye view's occluders, the one alignment 200 mm off had 0.01, the others,
all within 0.8 mm of the truth, 0.77-0.99).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant.errors import ControllerError
from vsdata.errors import PoseError
from vsdata.pose import (
    check_plane,
    check_pose,
    inverse,
    plane_homography,
    pose_from_plane_homography,
    pose_vector,
)
from vsdata.types import FloatArray

ECC_BLUR = 3
"""Side (px) of the Gaussian ECC smooths both images with at every level."""


@dataclass(frozen=True)
class RefineSettings:
    """The pyramid, the image filter, ECC's stop rule and the correlation it must reach."""

    levels: tuple[int, ...] = (4, 2, 1)  # downscale factors, coarse to fine
    highpass: float = 8.0  # px of the full capture: sigma of the blur subtracted
    iterations: int = 100  # ECC iterations per level
    epsilon: float = 1e-6  # ECC's stop: the correlation's increment
    min_correlation: float = 0.7  # of the finest level

    def __post_init__(self) -> None:
        if not self.levels or any(int(v) != v or v < 1 for v in self.levels):
            raise ControllerError(f"refine levels must be integers >= 1, got {self.levels}")
        if list(self.levels) != sorted(self.levels, reverse=True):
            raise ControllerError(f"refine levels must run coarse to fine, got {self.levels}")
        for name in ("highpass", "epsilon"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ControllerError(f"refine setting {name} must be positive, got {value!r}")
        if self.iterations < 1:
            raise ControllerError("refine setting iterations must be >= 1")
        if not (0.0 <= self.min_correlation < 1.0):
            raise ControllerError("refine setting min_correlation must be in [0, 1)")

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        out = asdict(self)
        out["levels"] = list(self.levels)
        return out


@dataclass(frozen=True)
class Refinement:
    """One capture's refinement: whether it was taken, ECC's correlation (None: ECC did not
    converge), how far it moved the image's corners and the net's estimate."""

    accepted: bool
    correlation: float | None
    shift: float  # px: the largest corner move from the start's warp (nan where ECC failed)
    translation: float  # m: the refined pose from the net's
    rotation: float  # rad
    reason: str | None = None
    start: str = "net"  # where the alignment started: the net's estimate, or the "last" accepted

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (px, mm, degrees)."""
        return {
            "accepted": self.accepted,
            "correlation": self.correlation,
            "shift_px": self.shift,
            "moved_mm": self.translation * 1e3,
            "moved_deg": math.degrees(self.rotation),
            "reason": self.reason,
            "start": self.start,
        }


def _grey(image: NDArray[np.uint8], highpass: float) -> NDArray[np.float32]:
    grey = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY).astype(np.float32)
    out: NDArray[np.float32] = grey - cv2.GaussianBlur(grey, (0, 0), highpass)
    return out


def _pyramid(image: NDArray[np.float32], levels: tuple[int, ...]) -> list[NDArray[np.float32]]:
    h, w = image.shape
    return [
        image
        if s == 1
        else np.asarray(
            cv2.resize(image, (w // s, h // s), interpolation=cv2.INTER_AREA), dtype=np.float32
        )
        for s in levels
    ]


class PhotometricRefiner:
    """A pose estimator: ``coarse(capture)`` refined by aligning the capture to ``I*``.

    ``template`` is ``I*`` (``uint8 [H, W, 3]``, the full capture), ``template_pose`` its
    ``c0Tc*`` (the servo's desired pose), ``K`` the intrinsics of that image, ``plane``
    ``(n*, d*)`` the board in the frame of ``c*``.  Called with a capture of the same size,
    it returns ``c0Tc = c0Tc* · c*Tc``, ``c*Tc`` from the homography ECC finds; the servo's
    error ``(c0Tc*)⁻¹ c0Tc`` is then the photometric measurement itself.
    """

    def __init__(
        self,
        coarse: Callable[[NDArray[np.uint8]], FloatArray],
        template: ArrayLike,
        template_pose: ArrayLike,
        K: ArrayLike,
        plane: tuple[ArrayLike, float],
        settings: RefineSettings | None = None,
    ) -> None:
        self.coarse = coarse
        self.settings = settings or RefineSettings()
        image = np.asarray(template)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ControllerError(
                f"the template I* must be uint8 [H, W, 3], got {image.dtype} {list(image.shape)}"
            )
        try:
            self.template_pose = check_pose(template_pose, "template pose c0Tc*")
            self.n, self.d = check_plane(*plane)
        except PoseError as exc:
            raise ControllerError(str(exc)) from None
        self.K = np.asarray(K, dtype=np.float64)
        if self.K.shape != (3, 3) or not np.all(np.isfinite(self.K)):
            raise ControllerError(f"K must be a finite 3x3 matrix, got {list(self.K.shape)}")
        self.shape = image.shape
        self._template = _pyramid(_grey(image, self.settings.highpass), self.settings.levels)
        self._inverse_template_pose = inverse(self.template_pose)
        self.last: Refinement | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the last accepted refinement (a new run)."""
        self._accepted: FloatArray | None = None

    def __call__(self, image: NDArray[np.uint8]) -> FloatArray:
        """``c0Tc`` of the capture: refined where accepted, else the coarse estimate.

        The alignment starts from the net's estimate, and where that is not accepted, from
        the last accepted refinement (the camera has moved one servo step since): a capture
        the net misjudges by more than the basin is still refined while the run is locked
        on, instead of handing the servo the net's estimate, a jump it would abort on."""
        arr = np.asarray(image)
        if arr.shape != self.shape:
            raise ControllerError(
                f"the capture is {list(arr.shape)}, the template I* {list(self.shape)}:"
                " the refinement needs the full capture"
            )
        coarse = np.asarray(self.coarse(arr), dtype=np.float64)
        grey = _pyramid(_grey(arr, self.settings.highpass), self.settings.levels)
        result, refined = self._refine(grey, coarse, coarse)
        if not result.accepted and self._accepted is not None:
            retry, again = self._refine(grey, self._accepted, coarse)
            if retry.accepted:
                result, refined = dataclasses.replace(retry, start="last"), again
        self.last = result
        if not result.accepted or refined is None:
            return coarse
        self._accepted = refined
        return refined

    def _refine(
        self, grey: list[NDArray[np.float32]], start: FloatArray, coarse: FloatArray
    ) -> tuple[Refinement, FloatArray | None]:
        """The alignment from ``start`` (``c0Tc``) and whether it is accepted; the moves are
        measured from ``start``'s warp and from the net's ``coarse``."""
        nan = math.nan
        try:
            H0 = plane_homography(self.K, self._inverse_template_pose @ start, self.n, self.d)
        except PoseError as exc:
            return Refinement(False, None, nan, nan, nan, f"the start: {exc}"), None
        H, correlation, reason = self._align(grey, H0)
        refined = None
        if H is not None:
            try:
                refined = self.template_pose @ pose_from_plane_homography(H, self.K, self.n, self.d)
            except PoseError as exc:
                reason = f"the aligned homography: {exc}"
        if H is None or refined is None:
            return Refinement(False, correlation, nan, nan, nan, reason), None
        shift = _corner_shift(H0, H, self.shape)
        moved_t = moved_r = nan  # from the net's estimate, where it gave one
        if np.all(np.isfinite(coarse)):
            gap = pose_vector(inverse(coarse) @ refined)
            moved_t, moved_r = float(np.linalg.norm(gap[:3])), float(np.linalg.norm(gap[3:]))
        s = self.settings
        if correlation is not None and correlation < s.min_correlation:
            reason = f"correlation {correlation:.3f} < {s.min_correlation:g}"
        return Refinement(reason is None, correlation, shift, moved_t, moved_r, reason), refined

    def _align(
        self, levels: list[NDArray[np.float32]], H: FloatArray
    ) -> tuple[FloatArray | None, float | None, str | None]:
        """ECC from the homography ``H`` (I* to the capture), coarse to fine on the capture's
        pyramid ``levels``."""
        s = self.settings
        criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, s.iterations, s.epsilon)
        correlation = None
        H = _shifted(H, self._template[0], levels[0], s.levels[0])
        for level, template, current in zip(s.levels, self._template, levels, strict=True):
            S = np.diag([1.0 / level, 1.0 / level, 1.0])
            mask = np.full(current.shape, 255, dtype=np.uint8)  # every pixel of the capture
            warp = (S @ H @ np.linalg.inv(S)).astype(np.float32)
            try:
                correlation, aligned = cv2.findTransformECC(
                    template, current, warp, cv2.MOTION_HOMOGRAPHY, criteria, mask, ECC_BLUR
                )
            except cv2.error:
                return None, None, f"ECC did not converge at 1/{level} scale"
            H = np.linalg.inv(S) @ np.asarray(aligned, dtype=np.float64) @ S
        return H, None if correlation is None else float(correlation), None


def _shifted(
    H: FloatArray, template: NDArray[np.float32], current: NDArray[np.float32], level: int
) -> FloatArray:
    """``H`` with the shift that phase correlation finds between ``I*`` and the capture drawn
    back through ``H`` (both at ``1/level`` scale): the net's error is mostly a shift of the
    view, and phase correlation finds one of up to half the image where ECC's basin is a
    few pixels."""
    S = np.diag([1.0 / level, 1.0 / level, 1.0])
    h, w = template.shape
    warp = S @ H @ np.linalg.inv(S)
    back = cv2.warpPerspective(current, warp, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    window = cv2.createHanningWindow((w, h), cv2.CV_32F)
    (dx, dy), _ = cv2.phaseCorrelate(template, np.asarray(back, dtype=np.float32), window)
    shift = np.array([[1.0, 0.0, dx * level], [0.0, 1.0, dy * level], [0.0, 0.0, 1.0]])
    out: FloatArray = H @ shift
    return out


def _corner_shift(H0: FloatArray, H1: FloatArray, shape: tuple[int, ...]) -> float:
    """The largest distance (px) between where ``H0`` and ``H1`` put the image's corners."""
    h, w = shape[0], shape[1]
    corners = np.array([[0.0, 0.0, 1.0], [w - 1, 0.0, 1.0], [w - 1, h - 1, 1.0], [0.0, h - 1, 1.0]])
    a, b = corners @ H0.T, corners @ H1.T
    return float(np.max(np.linalg.norm(a[:, :2] / a[:, 2:] - b[:, :2] / b[:, 2:], axis=1)))


__all__ = ["PhotometricRefiner", "RefineSettings", "Refinement"]
