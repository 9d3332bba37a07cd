"""A small drawn dataset for the zoo's fast tests, written with the real vsdata.DatasetWriter.

Each crop shows a dark hole and a bright peg tip whose horizontal distance is
the label's error along ``u`` in crop pixels (``y * r``), plus a per-insertion
shift of the whole scene (the nominal hole is off a little) and pixel noise:
a learnable stand-in for rendered crops.  The learning test itself uses the
simulator's rendered data.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from vsdata import DatasetInfo, DatasetWriter, look_at


def make_info(
    component: str = "LED", r: int = 32, side: float = 0.008, cams: int = 2
) -> DatasetInfo:
    """Two cameras at 35 deg elevation looking at the origin, board flat."""
    cameras = []
    for j in range(cams):
        az = math.radians(-45.0 - 90.0 * j)
        el = math.radians(35.0)
        pos = 0.2 * np.array(
            [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
        )
        cameras.append(look_at(f"cam{j}", pos, (0, 0, 0), 256, 256, math.radians(5.0)))
    return DatasetInfo(
        component=component,
        cameras=tuple(cameras),
        l=np.array([0.0, 0.0, -1.0]),
        h=np.zeros(3),
        resolution=r,
        crop_side=side,
        source="synthetic",
    )


def draw(labels: np.ndarray, r: int, shift: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Crops ``uint8 [N, cams, r, r, 3]`` for labels ``[N, cams]``."""
    n, cams = labels.shape
    yy, xx = np.mgrid[0:r, 0:r].astype(np.float64)
    out = np.empty((n, cams, r, r, 3), dtype=np.uint8)
    for i in range(n):
        for j in range(cams):
            cx, cy = r / 2 + shift[0], r / 2 + shift[1]
            img = np.full((r, r, 3), 90.0)
            hole = (xx - cx) ** 2 + (yy - cy) ** 2 < (0.12 * r) ** 2
            img[hole] = 20.0
            px = cx - labels[i, j] * r  # peg sits opposite the correction
            peg = ((xx - px) / 0.08) ** 2 + ((yy - (cy - 0.15 * r)) / 0.25) ** 2 < r**2 * 0.01
            img[peg] = (220.0, 200.0, 180.0)
            img += rng.normal(0, 6.0, img.shape)
            out[i, j] = np.clip(img, 0, 255).astype(np.uint8)
    return out


def write_dataset(
    root: Path,
    insertions: int = 6,
    samples: int = 40,
    r: int = 32,
    seed: int = 0,
    component: str = "LED",
    splits: bool = True,
    test: bool = True,
) -> Path:
    """A dataset of ``insertions`` x ``samples`` drawn samples and a stored insertion split.

    The split: the first ``max(1, insertions // 5)`` ids validate, the next one
    tests (with ``test``, from 3 insertions on), the rest train.
    """
    info = make_info(component, r)
    rng = np.random.default_rng(seed)
    writer = DatasetWriter.create(root, info)
    ids = []
    for k in range(insertions):
        radius = rng.uniform(0, 1e-3, samples)
        angle = rng.uniform(0, 2 * math.pi, samples)
        offsets = np.stack(
            [radius * np.cos(angle), radius * np.sin(angle), rng.uniform(0, 1e-3, samples)], axis=1
        )
        labels = info.labels_from_offsets(offsets)
        crops = draw(labels, r, rng.uniform(-2, 2, 2), rng)
        ident = f"ins{k:03d}"
        writer.add_insertion(
            ident,
            crops=crops,
            offsets=offsets,
            success_tcp=np.zeros(3),
            attempts=1,
            source={"synthetic_seed": seed, "insertion": k},
        )
        ids.append(ident)
    if splits:
        n_val = max(1, insertions // 5)
        n_test = 1 if test and insertions >= 3 else 0
        stored = {"train": ids[n_val + n_test :], "val": ids[:n_val]}
        if n_test:
            stored["test"] = ids[n_val : n_val + n_test]
        writer.set_splits(stored)
    writer.close()
    return root
