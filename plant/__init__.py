"""plant: the MuJoCo plant of pegvs — physics, controllers, FMU export, bags and experiments."""

import os

# Offscreen rendering without a display: EGL unless the user chose (set before mujoco loads).
os.environ.setdefault("MUJOCO_GL", "egl")

from plant.sim.mjcf import build_mjcf, sensor_layout
from plant.sim.physics import INSERTED_FRACTION, Plant, Readings
from plant.sim.variation import Variation, apply_variation, no_variation, sample_variation

__all__ = [
    "INSERTED_FRACTION",
    "Plant",
    "Readings",
    "Variation",
    "apply_variation",
    "build_mjcf",
    "no_variation",
    "sample_variation",
    "sensor_layout",
]
