"""``vsplant cameras``: the ``fovy`` and ``image_size`` that a card's cameras need.

From the card's crop side, camera distance and calibration error
(``variation.camera_position_error``, ``camera_rotation_error``) it computes
the smallest square image, in steps of 8 px, that holds the crop moved by the
largest shift the calibration error can give the hole, and the ``fovy`` that
images the crop over ``--crop-pixels`` pixels (default: resolution x
oversample, one rendered pixel per sample of the oversampled warp).  It prints
the two ``[cameras]`` lines to paste into the card (``--json``: the figures),
and says on stderr whether the card's present values pass the load-time check.
It reads the card without the camera checks, so it also works on a card whose
present cameras are refused.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from typing import Any

from plant.errors import PlantError
from vsdata import CameraFit, CardError, check_camera_fit, fit_card_cameras
from vsdata._camera_fit import focal_px, hole_shift_px, required_image_side
from vsdata.cards import Card, load_card
from vsdata.cli_base import print_json


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``cameras`` to ``vsplant``."""
    p = subparsers.add_parser(
        "cameras",
        help="print the fovy and image_size lines a card's cameras need",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--card", required=True, help="card name (e.g. LED) or path to a card file")
    density = p.add_mutually_exclusive_group()
    density.add_argument(
        "--crop-pixels",
        type=float,
        default=None,
        metavar="PX",
        help="image pixels the crop side should span (default: resolution x oversample)",
    )
    density.add_argument(
        "--keep-density",
        action="store_true",
        help="keep the card's present pixel density (focal length) and fit the image to it",
    )
    p.add_argument("--json", action="store_true", help="print the figures as JSON on stdout")
    p.set_defaults(func=run)


def _present(card: Card) -> dict[str, Any]:
    cams, var = card.cameras, card.variation
    focal = focal_px(cams.fovy, cams.image_size[1])
    out: dict[str, Any] = {
        "fovy_deg": math.degrees(cams.fovy),
        "image_size": list(cams.image_size),
        "focal_px": focal,
        "crop_px": cams.crop_side * focal / cams.distance,
    }
    if var.camera_position_error < cams.distance:
        shift = hole_shift_px(
            focal, cams.distance, var.camera_position_error, var.camera_rotation_error
        )
        need = required_image_side(
            focal,
            cams.crop_side,
            cams.distance,
            var.camera_position_error,
            var.camera_rotation_error,
        )
        out.update(shift_px=shift, required_px=need)
    try:
        check_camera_fit(str(card.path), card)
        out.update(ok=True, problem=None)
    except CardError as exc:
        out.update(ok=False, problem=str(exc))
    return out


def _fit_summary(fit: CameraFit) -> dict[str, Any]:
    return {
        "fovy_deg": math.degrees(fit.fovy),
        "fovy": fit.fovy_text,
        "image_size": list(fit.image_size),
        "focal_px": fit.focal_px,
        "crop_px": fit.crop_px,
        "shift_px": fit.shift_px,
        "required_px": fit.required_px,
    }


def run(args: argparse.Namespace) -> int:
    """Fit the card's cameras and print the TOML lines (or JSON)."""
    card = load_card(args.card, check_cameras=False)
    cams, var = card.cameras, card.variation
    if var.camera_position_error >= cams.distance:
        check_camera_fit(str(card.path), card)  # raises the card's one-line error
    if args.crop_pixels is not None and not (
        math.isfinite(args.crop_pixels) and args.crop_pixels > 0
    ):
        raise PlantError(f"--crop-pixels must be a positive number, got {args.crop_pixels!r}")
    present = _present(card)
    pixels = present["crop_px"] if args.keep_density else args.crop_pixels
    fit = fit_card_cameras(card, crop_pixels=pixels)
    fitted = dataclasses.replace(
        card, cameras=dataclasses.replace(cams, fovy=fit.fovy, image_size=fit.image_size)
    )
    # What the fit cannot mend (pins under a pixel, parallel error directions) is refused here.
    check_camera_fit(str(card.path), fitted)
    lines = fit.toml_lines()
    if args.json:
        print_json(
            {
                "card": card.name,
                "path": str(card.path),
                "toml": lines,
                "fit": _fit_summary(fit),
                "present": present,
            }
        )
    else:
        print(
            f"# {card.name}: the {cams.crop_side * 1e3:g} mm crop at {cams.distance * 1e3:g} mm"
            f" over {fit.crop_px:.1f} px; the calibration error"
            f" ({var.camera_position_error * 1e3:g} mm, {math.degrees(var.camera_rotation_error):g}"
            f" deg) moves the hole up to {fit.shift_px:.1f} px; the image needs"
            f" {fit.required_px:.1f} px"
        )
        for line in lines:
            print(line)
    w, h = present["image_size"]
    where = f"present fovy {present['fovy_deg']:.4f} deg, image_size [{w}, {h}]"
    if present["ok"]:
        print(
            f"vsplant cameras: {where} pass: the crop spans {present['crop_px']:.1f} px"
            f" and the image needs {present['required_px']:.1f} px",
            file=sys.stderr,
        )
    else:
        print(f"vsplant cameras: {where} are refused: {present['problem']}", file=sys.stderr)
    return 0
