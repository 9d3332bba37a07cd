"""What a card's cameras must satisfy for its crops to work, and a fovy and image size that do.

The cameras of a card (``[cameras]``) look at the hole from ``distance`` ``d``
with zero roll, one per azimuth, so the hole projects to the principal point,
the image centre.  ``fovy`` spans the full image height (MuJoCo's
convention): ``f = (H / 2) / tan(fovy / 2)`` pixels.  The crop is a square of
side ``s`` at the hole, orthogonal to the view ray, with ``u`` along the
image's x axis, so it covers ``s f / d`` image pixels on each axis.

The calibration error of the card's ``[variation]`` moves each camera by up to
``camera_position_error`` ``δ`` (a ball) and turns it by up to
``camera_rotation_error`` ``ρ`` (a rotation-vector ball).  The ray to the hole
then leaves the optical axis by at most ``ρ + asin(δ / d)``: the rotation
turns the axis by at most ``ρ`` and the move turns the ray by at most
``asin(δ / d)``.  The hole therefore lands within
``f tan(ρ + asin(δ / d))`` pixels of the image centre (:func:`hole_shift_px`;
the bound is reached when both errors are orthogonal to the view and add up).

Three checks run when a card loads (:func:`check_camera_fit`), each raising a
:class:`~vsdata.errors.CardError` that names the file and the field:

- ``cameras.resolution``: a pin spans at least :data:`MIN_PIN_PIXELS` crop
  pixels (:func:`pin_pixels`); the message says how to fix it with either the
  resolution or the crop side.
- ``cameras.azimuths``: the error directions ``u_j``, written in a 2-D basis
  of the plane, have a condition number at most
  :data:`MAX_ERROR_CONDITION` (:func:`error_condition`).
- ``cameras.image_size``: the image holds the crop moved by the largest shift
  of the hole, with half a pixel to spare on each side for the bilinear warp
  (:func:`required_image_side`); otherwise the warp would fill the crop by
  repeating the image border.

:func:`fit_cameras` computes a ``fovy`` and an ``image_size`` that pass, from
the crop side, the distance and the calibration error (``vsplant cameras``
prints them as TOML lines).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from vsdata.errors import CardError
from vsdata.labels import error_directions, unit
from vsdata.types import FloatArray

if TYPE_CHECKING:
    from vsdata.cards import Card


L_FLAT = np.array([0.0, 0.0, -1.0])
"""The insertion direction of a card's cell: the board lies flat, the hole at the origin."""

MAX_ERROR_CONDITION = 2.0 + math.sqrt(3.0)
"""Largest condition number of ``U`` (in the plane's 2-D basis) that a card may have (≈ 3.73).

The servo solves ``U e = q`` by least squares, so an error ``σ`` on every
``q_j`` becomes an in-plane RMS error ``σ sqrt(trace((UᵀU)⁻¹))``.  For two
cameras whose azimuths differ by ``Δ`` that is ``σ √2 / sin Δ``: ``1 / sin Δ``
times what perpendicular cameras (the paper's, and the shipped cards') give,
and the condition number is ``cot(Δ / 2)`` (or ``tan(Δ / 2)`` past 90 deg).
At ``2 + √3`` (``Δ`` = 30 or 150 deg) the error is twice that of perpendicular
cameras.  The deploy gate is 0.25 x clearance for a model whose own error is
measured with perpendicular cameras; a doubled error uses the whole gate on
the geometry alone, and equal or opposite azimuths (``Δ`` = 0 or 180 deg, an
infinite condition number) leave one direction of ``e`` unobservable.
"""

MIN_PIN_PIXELS = 1.0
"""Fewest crop pixels a pin's diameter may span: a pin narrower than a pixel is not imaged.

Below one pixel the pin is averaged into its neighbours by the crop's area
resampling and its position (what the label measures) is no longer seen.
"""

INTERPOLATION_BORDER_PX = 0.5
"""Pixels the crop must keep from the image's outer edge on each side.

The bilinear warp reads the two pixel centres around each sample, and the
outermost pixel centres lie half a pixel inside the image's edge: a crop
within them reads no pixel outside the image.
"""

ROI_STEP = 8
""":func:`fit_cameras` rounds the image side up to a multiple of this (ROIs come in steps)."""


@dataclass(frozen=True)
class CameraFit:
    """A ``fovy`` and ``image_size`` for a card, and the figures they were computed from."""

    fovy: float  # radians, as written in the TOML line (rounded down to 1e-4 deg)
    image_size: tuple[int, int]  # width, height in pixels (square)
    focal_px: float  # f = (H / 2) / tan(fovy / 2)
    crop_px: float  # the crop side in image pixels, s f / d
    shift_px: float  # the largest shift of the hole, f tan(rho + asin(delta / d))
    required_px: float  # the smallest image side that holds the crop and the shift

    @property
    def fovy_text(self) -> str:
        """``fovy`` as the card writes it."""
        return f"{math.degrees(self.fovy):.4f} deg"

    def toml_lines(self) -> list[str]:
        """The two ``[cameras]`` lines of this fit, ready to paste into a card."""
        w, h = self.image_size
        return [f'fovy = "{self.fovy_text}"', f"image_size = [{w}, {h}]"]


def focal_px(fovy: float, height: int) -> float:
    """Focal length in pixels of a camera of vertical field of view ``fovy`` over ``height`` px."""
    return 0.5 * height / math.tan(0.5 * fovy)


def hole_shift_px(
    focal: float, distance: float, position_error: float, rotation_error: float
) -> float:
    """Largest distance (pixels) from the image centre at which the calibration error puts the hole.

    ``f tan(ρ + asin(δ / d))``; see the module docstring.  ``δ`` must be below ``d``.
    """
    if not 0.0 <= position_error < distance:
        raise ValueError("the position error must be below the distance")
    angle = rotation_error + math.asin(position_error / distance)
    if angle >= 0.5 * math.pi:
        return math.inf
    return focal * math.tan(angle)


def required_image_side(
    focal: float, crop_side: float, distance: float, position_error: float, rotation_error: float
) -> float:
    """The smallest image side (pixels) that holds the crop moved by the largest shift of the hole.

    The crop's ``s f / d`` pixels, the shift on both sides and
    :data:`INTERPOLATION_BORDER_PX` on both sides.
    """
    crop = crop_side * focal / distance
    shift = hole_shift_px(focal, distance, position_error, rotation_error)
    return crop + 2.0 * shift + 2.0 * INTERPOLATION_BORDER_PX


def camera_positions(azimuths: tuple[float, ...], elevation: float, distance: float) -> FloatArray:
    """Camera centres ``[n, 3]`` of a card, the hole at the origin (x, y on the board, z up)."""
    az = np.asarray(azimuths, dtype=np.float64)
    ce = math.cos(elevation)
    out: FloatArray = distance * np.stack(
        [ce * np.cos(az), ce * np.sin(az), np.full_like(az, math.sin(elevation))], axis=1
    )
    return out


def plane_basis(l: FloatArray) -> FloatArray:  # noqa: E741
    """An orthonormal basis ``[2, 3]`` of the plane orthogonal to ``l``."""
    lv = unit(l)
    helper = np.eye(3)[int(np.argmin(np.abs(lv)))]
    first = unit(np.cross(lv, helper))
    return np.stack([first, np.cross(lv, first)])


def error_condition(U: FloatArray, l: FloatArray) -> float:  # noqa: E741
    """Condition number of the error directions ``U [n, 3]`` written in the plane's 2-D basis.

    ``U`` itself has rank 2 at most (every ``u_j`` is orthogonal to ``l``), so
    its 3-D condition number is always infinite; in the plane's basis it is
    ``σ_max / σ_min`` of an ``[n, 2]`` matrix: 1 for perpendicular cameras and
    infinite for parallel ones.
    """
    planar = np.asarray(U, dtype=np.float64) @ plane_basis(l).T
    sv = np.linalg.svd(planar, compute_uv=False)
    if sv[-1] <= 1e-12 * sv[0]:
        return math.inf
    return float(sv[0] / sv[-1])


def card_error_condition(azimuths: tuple[float, ...], elevation: float, distance: float) -> float:
    """:func:`error_condition` of a card's cameras (board flat, hole at the origin)."""
    positions = camera_positions(azimuths, elevation, distance)
    return error_condition(error_directions(L_FLAT, np.zeros(3), positions), L_FLAT)


def pin_pixels(pin_diameter: float, crop_side: float, resolution: int) -> float:
    """Crop pixels that a pin's diameter spans: ``diameter r / s``."""
    return pin_diameter * resolution / crop_side


def check_camera_fit(source: str, card: Card) -> None:
    """Refuse a card whose cameras cannot work (see the module doc); ``source`` names the file."""
    cams, var = card.cameras, card.variation
    if var.camera_position_error >= cams.distance:
        raise CardError(
            source,
            "variation.camera_position_error",
            f"{var.camera_position_error * 1e3:.3g} mm is not below cameras.distance"
            f" ({cams.distance * 1e3:.3g} mm)",
        )
    pixels = pin_pixels(card.pins.diameter, cams.crop_side, cams.resolution)
    if pixels < MIN_PIN_PIXELS:
        fewest = math.ceil(MIN_PIN_PIXELS * cams.crop_side / card.pins.diameter)
        widest = card.pins.diameter * cams.resolution / MIN_PIN_PIXELS
        raise CardError(
            source,
            "cameras.resolution",
            f"a {card.pins.diameter * 1e3:.3g} mm pin spans {pixels:.2f} px of a"
            f" {cams.resolution} px crop over cameras.crop_side {cams.crop_side * 1e3:.3g} mm,"
            f" less than {MIN_PIN_PIXELS:g} px: raise the resolution to at least {fewest}"
            f" or narrow the crop side to at most {widest * 1e3:.3g} mm",
        )
    cond = card_error_condition(cams.azimuths, cams.elevation, cams.distance)
    if cond > MAX_ERROR_CONDITION:
        degrees = ", ".join(f"{math.degrees(a):g} deg" for a in cams.azimuths)
        raise CardError(
            source,
            "cameras.azimuths",
            f"the cameras' error directions are (nearly) parallel: the condition number of U"
            f" in the plane is {cond:.3g}, above {MAX_ERROR_CONDITION:.3g} (azimuths {degrees};"
            " two cameras need 30 to 150 deg between them, equal or opposite azimuths never work)",
        )
    width, height = cams.image_size
    focal = focal_px(cams.fovy, height)
    need = required_image_side(
        focal, cams.crop_side, cams.distance, var.camera_position_error, var.camera_rotation_error
    )
    if min(width, height) < need:
        crop = cams.crop_side * focal / cams.distance
        shift = hole_shift_px(
            focal, cams.distance, var.camera_position_error, var.camera_rotation_error
        )
        raise CardError(
            source,
            "cameras.image_size",
            f"a {width}x{height} px image does not hold the crop: at fovy"
            f" {math.degrees(cams.fovy):.4f} deg the {cams.crop_side * 1e3:.3g} mm crop spans"
            f" {crop:.1f} px and the calibration error can move the hole {shift:.1f} px, so the"
            f" image needs at least {math.ceil(need)}x{math.ceil(need)} px"
            " (`vsplant cameras --card` prints a fovy and image_size that fit)",
        )


def fit_cameras(
    crop_side: float,
    distance: float,
    position_error: float,
    rotation_error: float,
    crop_pixels: float,
) -> CameraFit:
    """The ``fovy`` and square ``image_size`` that image the crop over ``crop_pixels`` pixels.

    The focal length follows from the pixel density, ``f = crop_pixels d / s``;
    the image side is :func:`required_image_side` rounded up to a multiple of
    :data:`ROI_STEP`; ``fovy`` is rounded down to 1e-4 deg as the card writes
    it (a slightly longer focal length), and the result is checked again with
    that rounded value.
    """
    if not (crop_side > 0 and distance > 0 and crop_pixels > 0):
        raise ValueError("crop side, distance and crop pixels must be positive")
    target = crop_pixels * distance / crop_side
    side = ROI_STEP * math.ceil(
        required_image_side(target, crop_side, distance, position_error, rotation_error) / ROI_STEP
    )
    while True:
        exact = math.degrees(2.0 * math.atan(0.5 * side / target))
        fovy = math.radians(float(f"{math.floor(exact * 1e4) / 1e4:.4f}"))  # as the card reads it
        focal = focal_px(fovy, side)
        need = required_image_side(focal, crop_side, distance, position_error, rotation_error)
        if need <= side:
            return CameraFit(
                fovy=fovy,
                image_size=(side, side),
                focal_px=focal,
                crop_px=crop_side * focal / distance,
                shift_px=hole_shift_px(focal, distance, position_error, rotation_error),
                required_px=need,
            )
        side += ROI_STEP


def fit_card_cameras(card: Card, crop_pixels: float | None = None) -> CameraFit:
    """:func:`fit_cameras` for a card; ``crop_pixels`` defaults to ``resolution x oversample``.

    That default renders one image pixel per sample of the oversampled warp, so
    the crop is neither upsampled nor decimated before its area averaging.
    """
    cams, var = card.cameras, card.variation
    pixels = float(cams.resolution * cams.oversample) if crop_pixels is None else crop_pixels
    return fit_cameras(
        cams.crop_side,
        cams.distance,
        var.camera_position_error,
        var.camera_rotation_error,
        pixels,
    )
