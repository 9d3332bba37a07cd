"""``vsplant show``: a picture of the simulated scene and of what every camera sees.

The picture has three rows: the overview camera; each camera's full image
(true cameras) with the crop outline (nominal calibration) and the projected
nominal hole; each camera's crop, enlarged without smoothing, with ``u``
running to the right.  ``--conditions WORLD`` (default ``default``, the card's ranges)
draws the world's conditions: the part's turn, the board's height, the clutter, the
shadow light, and one capture's local lights, occluders and sensor noise.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from plant.errors import PlantError
from plant.sim.conditions import add_conditions_argument, parse_world
from plant.sim.physics import Plant
from plant.sim.variation import no_variation, sample_variation
from vsdata.cards import load_card

_OVERVIEW_SIZE = (640, 480)
_TILE = 256
_LABEL = (255, 255, 255)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``show`` to ``vsplant``."""
    p = subparsers.add_parser(
        "show",
        help="write a picture of the scene and of each camera's image and crop",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--card", required=True, help="card name (e.g. LED) or path to a card file")
    p.add_argument("--out", required=True, type=Path, help="PNG file to write")
    p.add_argument(
        "--seed", type=int, default=None, help="draw the plant's variation from this seed"
    )
    p.add_argument(
        "--height-mm",
        type=float,
        default=None,
        help="pin tips this far above the board (default: the card's approach height)",
    )
    p.add_argument(
        "--offset-mm",
        type=float,
        nargs=2,
        default=(0.0, 0.0),
        metavar=("X", "Y"),
        help="in-plane TCP offset from the nominal hole (default 0 0)",
    )
    add_conditions_argument(p)
    p.add_argument("--json", action="store_true", help="print a summary as JSON on stdout")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Render the scene and write the picture atomically."""
    if args.out.suffix.lower() != ".png":
        raise PlantError(f"--out must name a .png file, got {str(args.out)!r}")
    if args.out.parent and not args.out.parent.exists():
        raise PlantError(f"--out: directory {str(args.out.parent)!r} does not exist")
    card = load_card(args.card)
    world = parse_world(args.conditions)  # ConditionsError: exit 2, nothing written
    seed = args.seed or 0
    # without --seed the nominal plant, with the world's conditions drawn from seed 0
    variation = (
        sample_variation(card, seed, world)
        if args.seed is not None
        else no_variation(card, world, seed)
    )
    plant = Plant(card, variation, seed=seed)
    height = card.robot.approach_height if args.height_mm is None else args.height_mm * 1e-3
    if not np.isfinite(height):
        raise PlantError("--height-mm must be finite")
    offset = np.array([args.offset_mm[0] * 1e-3, args.offset_mm[1] * 1e-3, 0.0])
    tcp = plant.nominal_hole + offset - height * plant.l
    plant.reset(tcp)
    picture = compose(plant)
    _write_png(args.out, picture)
    if args.json:
        summary = {
            "out": str(args.out),
            "card": card.name,
            "tcp": plant.tcp_position.tolist(),
            "world": world.name,
            "variation": plant.variation.to_dict(),
            "occlusion": [float(v) for v in plant.occlusion],
            "cameras": [c.to_dict() for c in plant.true_cameras],
            "size": [int(picture.shape[1]), int(picture.shape[0])],
        }
        print(json.dumps(summary, indent=2))
    return 0


def compose(plant: Plant) -> NDArray[np.uint8]:
    """The picture (RGB): overview, full camera images with crop outlines, enlarged crops."""
    overview = plant.render_camera("overview", *_OVERVIEW_SIZE)
    images = plant.render()
    crops = plant.crops_from(images)
    marked = []
    for img, geo, cam in zip(images, plant.crop_geometries, plant.nominal_cameras, strict=True):
        out = np.ascontiguousarray(img.copy())
        corners = np.round(geo.corners_px).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(out, [corners], True, (255, 255, 0), 1, cv2.LINE_AA)
        cx, cy = np.round(cam.project(plant.nominal_hole)).astype(int)
        cv2.drawMarker(out, (int(cx), int(cy)), (255, 255, 0), cv2.MARKER_CROSS, 9, 1)
        marked.append(_fit(out, _TILE))
    enlarged = [cv2.resize(c, (_TILE, _TILE), interpolation=cv2.INTER_NEAREST) for c in crops]
    for k, tile in enumerate(marked):
        cv2.putText(tile, f"cam{k}", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, _LABEL, 1)
    for k, tile in enumerate(enlarged):
        cv2.putText(tile, f"crop {k}  u ->", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, _LABEL, 1)
    width = max(_OVERVIEW_SIZE[0], _TILE * len(images))
    rows = [_pad(overview, width), _pad(np.hstack(marked), width), _pad(np.hstack(enlarged), width)]
    cv2.putText(
        rows[0],
        f"{plant.card.name}: {plant.card.description}",
        (8, 22),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.55,
        _LABEL,
        1,
    )
    return np.vstack(rows)


def _fit(image: NDArray[np.uint8], side: int) -> NDArray[np.uint8]:
    if image.shape[0] == side and image.shape[1] == side:
        return image
    return np.ascontiguousarray(cv2.resize(image, (side, side), interpolation=cv2.INTER_AREA))


def _pad(image: NDArray[np.uint8], width: int) -> NDArray[np.uint8]:
    out = np.zeros((image.shape[0], width, 3), dtype=np.uint8)
    x0 = (width - image.shape[1]) // 2
    out[:, x0 : x0 + image.shape[1]] = image
    return out


def _write_png(path: Path, rgb: NDArray[np.uint8]) -> None:
    ok, data = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]))
    if not ok:
        raise PlantError("could not encode the picture as PNG")
    fd, tmp = tempfile.mkstemp(prefix=".show-", suffix=".png", dir=path.parent or ".")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.tobytes())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
