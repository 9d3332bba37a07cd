"""The fixed cameras' crops cut around where the cell *believes* the hole is.

The plant's own :meth:`plant.sim.physics.Plant.crops` cuts every crop around the nominal
hole.  In the chain of issue 12 §6c the cell believes the hole is elsewhere (a wrong
programme, a loose fixture), and a real cell places its cameras' region of interest
(ROI) from that belief, so the crops hold the real hole only once a coarse stage has
corrected the estimate.  :class:`BelievedCrops` wraps a plant so that ``crops()`` are cut,
with the nominal calibration, around a hole estimate the cell sets (:attr:`hole`):

* where the crops of the estimate lie inside the plant's rendered ROI, they come from
  :meth:`Plant.render` (every condition of the world, sensor noise included), exactly as
  the plant's own crops;
* otherwise each fixed camera is rendered with its ROI grown by a border of ``pad``
  pixels on every side at the same focal length (``cam_fovy`` widened for that render and
  restored), so the crop is cut from the same pixels a sensor read out around the
  estimate would give.  Those renders carry the capture's lights and occluders but not
  the sensor noise (:meth:`Plant.render_camera`).

Everything else is the wrapped plant's (``__getattr__``), so :func:`run_controller` drives
it as the plant.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant.errors import SimulationError
from plant.sim.physics import Plant
from vsdata.crop import CropGeometry, crop_geometry, extract_crop
from vsdata.types import FloatArray

BORDER_PX = 2
"""Pixels of slack kept round a crop's corners inside the rendered image."""


class BelievedCrops:
    """``plant`` whose fixed cameras' crops are cut around :attr:`hole` (see the module)."""

    def __init__(self, plant: Plant, hole: ArrayLike) -> None:
        self._plant = plant
        self._hole: FloatArray = np.zeros(3)
        self.wide_captures = 0
        """Captures that needed the grown ROI (the estimate's crop beyond the plant's)."""
        self.hole = np.asarray(hole, dtype=np.float64)

    @property
    def hole(self) -> FloatArray:
        """The hole estimate the crops are cut around (world, metres)."""
        return self._hole.copy()

    @hole.setter
    def hole(self, value: ArrayLike) -> None:
        h = np.asarray(value, dtype=np.float64)
        if h.shape != (3,) or not np.isfinite(h).all():
            raise SimulationError(f"hole estimate must be a finite 3-vector, got {value!r}")
        self._hole = h.copy()
        card = self._plant.card
        self._geometries = tuple(
            crop_geometry(cam, h, self._plant.l, card.cameras.crop_side, card.cameras.resolution)
            for cam in self._plant.nominal_cameras
        )
        w, hgt = card.cameras.image_size
        corners = np.concatenate([g.corners_px for g in self._geometries])
        over = max(
            0.0,
            float(-corners.min()) + BORDER_PX,
            float(corners[:, 0].max()) - (w - 1) + BORDER_PX,
            float(corners[:, 1].max()) - (hgt - 1) + BORDER_PX,
        )
        self._pad = 0 if over <= BORDER_PX else math.ceil(over)

    @property
    def pad(self) -> int:
        """Pixels the ROI grows by on every side for the current estimate (0: none)."""
        return self._pad

    @property
    def crop_geometries(self) -> tuple[CropGeometry, ...]:
        """Where each crop lies in the plant's ROI (pixels; outside it where :attr:`pad`)."""
        return self._geometries

    def crops(self) -> NDArray[np.uint8]:
        """Crops ``uint8 [cams, r, r, 3]`` around :attr:`hole`, nominal calibration."""
        cams = self._plant.card.cameras
        if self._pad == 0:
            images = self._plant.render()
            geometries = self._geometries
        else:
            images = self._wide_images()
            shift = np.array([self._pad, self._pad], dtype=np.float64)
            geometries = tuple(
                replace(g, corners_px=g.corners_px + shift) for g in self._geometries
            )
            self.wide_captures += 1
        return np.stack(
            [
                extract_crop(img, geo, cams.resolution, cams.oversample)
                for img, geo in zip(images, geometries, strict=True)
            ]
        )

    def _wide_images(self) -> list[NDArray[np.uint8]]:
        plant = self._plant
        w, h = plant.card.cameras.image_size
        if w != h:
            raise SimulationError(f"a grown ROI needs square images, got {w}x{h}")
        side = w + 2 * self._pad
        out = []
        for j in range(plant.card.cameras.count):
            name = f"cam{j}"
            cid = int(mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_CAMERA, name))
            fovy = float(plant.model.cam_fovy[cid])
            f = 0.5 * h / math.tan(0.5 * math.radians(fovy))
            plant.model.cam_fovy[cid] = math.degrees(2.0 * math.atan(0.5 * side / f))
            try:
                out.append(plant.render_camera(name, side, side).copy())
            finally:
                plant.model.cam_fovy[cid] = fovy
        return out

    def __getattr__(self, name: str) -> Any:
        return getattr(self._plant, name)


__all__ = ["BORDER_PX", "BelievedCrops"]
