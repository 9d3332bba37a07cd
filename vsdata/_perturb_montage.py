"""``vsdata montage --perturb SPEC``: crops clean and under each perturbation (the paper's Fig. 3).

One row per sample; a group of columns (one per camera) for the clean crops, then one
group per item of the spec (:mod:`vsdata.perturb`), each drawn with its own seed
``(seed, row, item)``, so the same arguments give the same picture.  Each perturbed
tile with a ``patch`` or ``bars`` carries the fraction of the crop it covers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vsdata._montage import _text, check_grid, choose_samples, write_png
from vsdata._reader import Dataset
from vsdata.perturb import Chain, Photos


def draw_perturb_montage(
    dataset: Dataset,
    out: Path,
    chains: tuple[Chain, ...],
    photos: Photos | None,
    *,
    insertion_ids: list[str] | None = None,
    samples: int = 4,
    seed: int = 0,
    tile: int = 160,
) -> dict[str, Any]:
    """Draw the grid into the PNG ``out`` (written atomically); returns what was drawn."""
    check_grid(samples, tile)
    info = dataset.info
    chosen = choose_samples(dataset, insertion_ids, samples, seed)
    cams = info.n_cameras
    groups = ["clean", *map(str, chains)]
    header, label = 40, 20
    gap = 6  # between groups
    group_w = tile * cams
    width = max(len(groups) * (group_w + gap) - gap, 320)
    top = header + label
    canvas = np.full((top + tile * len(chosen), width, 3), 40, dtype=np.uint8)
    _text(canvas, f"{info.component}: crops clean and perturbed (labels unchanged)", (6, 16), 0.45)
    where = f"photos: {photos.name}" if photos is not None else "no patch"
    _text(canvas, f"r {info.resolution} px, seed {seed}, {where}", (6, 34), 0.45)
    for g, name in enumerate(groups):
        _text(canvas, name, (g * (group_w + gap) + 4, header + 14), 0.45)
    covered: list[list[float]] = []
    for row, (ident, k) in enumerate(chosen):
        crops = np.asarray(dataset.insertion(ident).crops[k])  # [cams, r, r, 3]
        sets = [crops]
        fractions = [np.zeros(cams)]
        for c, chain in enumerate(chains):
            result = chain.apply(crops, np.random.default_rng([seed, row, c]), photos)
            sets.append(result.images)
            fractions.append(result.covered)
        covered.append([float(f.mean()) for f in fractions[1:]])
        y0 = top + row * tile
        for g, images in enumerate(sets):
            for cam in range(cams):
                bgr = np.ascontiguousarray(images[cam][:, :, ::-1], dtype=np.uint8)
                img = cv2.resize(bgr, (tile, tile), interpolation=cv2.INTER_NEAREST)
                img = np.ascontiguousarray(img, dtype=np.uint8)
                if g == 0:
                    _text(img, f"{ident} #{k} {info.cameras[cam].name}", (4, 14), 0.4)
                elif chains[g - 1].occludes:
                    _text(img, f"covered {fractions[g][cam]:.2f}", (4, tile - 6), 0.4)
                x0 = g * (group_w + gap) + cam * tile
                canvas[y0 : y0 + tile, x0 : x0 + tile] = img
                cv2.rectangle(canvas, (x0, y0), (x0 + tile - 1, y0 + tile - 1), (90, 90, 90), 1)
    write_png(out, canvas)
    return {
        "out": str(out),
        "samples": [{"insertion": i, "row": k} for i, k in chosen],
        "cameras": [c.name for c in info.cameras],
        "perturbations": groups[1:],
        "photos": photos.describe() if photos is not None else None,
        "covered": covered,
        "width": int(canvas.shape[1]),
        "height": int(canvas.shape[0]),
    }
