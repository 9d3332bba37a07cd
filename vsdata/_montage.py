"""``vsdata montage``: crops with each camera's ``l``, ``u`` and ``q·u`` drawn (the paper's Fig. 4).

One row per sample, one column per camera.  From the crop centre (the
projected nominal hole ``h``) each tile shows the insertion direction ``l``
projected into the crop (red) and the error direction ``u`` (black; +x by the
crop layout); ``q·u``, the sample's correction along ``u``, is drawn to the
crop's true scale (white) as an arrow that ends at the centre, i.e. from where
the peg's offset puts it towards the hole.  Each tile carries ``y`` and ``q``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vsdata import _store
from vsdata._reader import Dataset
from vsdata.errors import DatasetError
from vsdata.labels import error_from_offsets, unit

RED, BLACK, WHITE, YELLOW = (0, 0, 255), (0, 0, 0), (255, 255, 255), (0, 230, 255)  # BGR
FONT = cv2.FONT_HERSHEY_SIMPLEX


def _text(img: np.ndarray, text: str, org: tuple[int, int], scale: float) -> None:
    (w, h), base = cv2.getTextSize(text, FONT, scale, 1)
    x, y = org
    cv2.rectangle(img, (x - 2, y - h - 2), (x + w + 2, y + base), (30, 30, 30), -1)
    cv2.putText(img, text, org, FONT, scale, YELLOW, 1, cv2.LINE_AA)


def _arrow(
    img: np.ndarray,
    start: np.ndarray,
    vec: np.ndarray,
    colour: tuple[int, int, int],
    thickness: int = 2,
) -> None:
    end = start + vec
    if float(np.hypot(*vec)) < 1.0:
        cv2.circle(img, (round(start[0]), round(start[1])), 2, colour, -1, cv2.LINE_AA)
        return
    p0 = (round(start[0]), round(start[1]))
    p1 = (round(end[0]), round(end[1]))
    tip = min(0.4, 8.0 / max(1.0, float(np.hypot(*vec))))
    cv2.arrowedLine(img, p0, p1, colour, thickness, cv2.LINE_AA, tipLength=tip)


def choose_samples(
    dataset: Dataset, insertion_ids: list[str] | None, samples: int, seed: int
) -> list[tuple[str, int]]:
    """``samples`` (insertion id, row) pairs drawn without replacement, seeded, in stored order."""
    ids = insertion_ids if insertion_ids else dataset.insertion_ids
    for ident in ids:
        if ident not in dataset:
            raise DatasetError(f"{dataset.root}: no insertion {ident!r}")
    if not ids:
        raise DatasetError(f"{dataset.root}: the dataset has no insertion to draw")
    per = dataset.samples_per_insertion()
    pairs = [(ident, row) for ident in ids for row in range(per[ident])]
    rng = np.random.default_rng(seed)
    pick = np.sort(rng.choice(len(pairs), size=min(samples, len(pairs)), replace=False))
    return [pairs[int(k)] for k in pick]


def check_grid(samples: int, tile: int) -> None:
    """A :class:`DatasetError` unless a montage of ``samples`` rows of ``tile`` px can be drawn."""
    if samples < 1:
        raise DatasetError(f"montage: samples must be positive, got {samples}")
    if tile < 32:
        raise DatasetError(f"montage: tile must be at least 32 px, got {tile}")


def write_png(out: Path, canvas: np.ndarray) -> None:
    """``canvas`` (uint8 BGR) as the PNG ``out``, written atomically; a :class:`DatasetError`
    if it cannot be."""
    ok, png = cv2.imencode(".png", canvas)
    if not ok:  # pragma: no cover - cv2 always encodes a uint8 BGR image
        raise DatasetError(f"{out}: PNG encoding failed")
    try:
        _store.write_atomic(out, png.tobytes())
    except OSError as exc:
        raise DatasetError(f"{out}: cannot write: {exc.strerror}") from None


def draw_montage(
    dataset: Dataset,
    out: Path,
    *,
    insertion_ids: list[str] | None = None,
    samples: int = 6,
    seed: int = 0,
    tile: int = 224,
) -> dict[str, Any]:
    """Draw the grid into the PNG ``out`` (written atomically); returns what was drawn."""
    check_grid(samples, tile)
    info = dataset.info
    chosen = choose_samples(dataset, insertion_ids, samples, seed)
    cams = info.n_cameras
    header = 40
    width = max(tile * cams, 320)
    canvas = np.full((header + tile * len(chosen), width, 3), 40, dtype=np.uint8)
    _text(canvas, f"{info.component}: l red, u black, q.u white", (6, 16), 0.45)
    side = f"crop {info.crop_side * 1e3:.1f} mm, r {info.resolution} px, q.u to scale"
    _text(canvas, side, (6, 34), 0.45)
    px_per_m = tile / info.crop_side
    centre = np.array([tile / 2 - 0.5, tile / 2 - 0.5])
    # l in each crop's axes: x along u, y along the crop's "down" (view x u).
    l_in_crop = []
    for cam, g in zip(info.cameras, info.geometry, strict=True):
        down = unit(np.cross(unit(info.h - cam.position), g.u))
        l_in_crop.append(np.array([info.l @ g.u, info.l @ down]))
    for row, (ident, k) in enumerate(chosen):
        ins = dataset.insertion(ident)
        e = error_from_offsets(ins.offsets[k], info.l)
        q = info.U @ e
        for c in range(cams):
            rgb = np.asarray(ins.crops[k, c])
            img = cv2.resize(rgb[:, :, ::-1], (tile, tile), interpolation=cv2.INTER_NEAREST)
            img = np.ascontiguousarray(img, dtype=np.uint8)
            _arrow(img, centre, 0.3 * tile * l_in_crop[c], RED)
            _arrow(img, centre, np.array([0.3 * tile, 0.0]), BLACK, 4)
            qu = np.array([q[c] * px_per_m, 0.0])
            _arrow(img, centre - qu, qu, WHITE)  # from the peg's offset to the hole
            _text(img, f"{ident} #{k} {info.cameras[c].name}", (4, 14), 0.4)
            _text(
                img, f"y {float(ins.labels[k, c]):+.3f}  q {q[c] * 1e3:+.3f} mm", (4, tile - 6), 0.4
            )
            y0 = header + row * tile
            canvas[y0 : y0 + tile, c * tile : (c + 1) * tile] = img
            cv2.rectangle(
                canvas, (c * tile, y0), ((c + 1) * tile - 1, y0 + tile - 1), (90, 90, 90), 1
            )
    write_png(out, canvas)
    return {
        "out": str(out),
        "samples": [{"insertion": i, "row": k} for i, k in chosen],
        "cameras": [c.name for c in info.cameras],
        "width": int(canvas.shape[1]),
        "height": int(canvas.shape[0]),
    }
