"""Holding the TCP at a target until it has settled (sampling, retracting between probes)."""

from __future__ import annotations

import numpy as np

from plant.errors import PlantError
from plant.sim.physics import Plant
from vsdata.types import FloatArray

SETTLE_TOLERANCE = 1e-6
"""A sample's TCP counts as settled within this in-plane distance of its target (m)...

(only in the plane: along ``l`` a pin resting on the board stays a micron above a
target at the surface, and the labels depend on the in-plane offset alone)."""
SETTLE_SPEED = 1e-4
"""... moving slower than this (m/s)."""
SETTLE_CHUNK = 5
"""Physics steps between settle checks (a placed TCP is held at least this long)."""
SETTLE_MAX_STEPS = 400
"""A sample that has not settled after this many steps is an error (pins caught)."""


def settle_at(plant: Plant, target: FloatArray, place: bool = False) -> FloatArray:
    """Drive the TCP to ``target`` (or, with ``place``, put it there at rest) and hold until
    settled; returns the measured TCP."""
    plant.set_target(target)
    if place:
        plant.place(target)
    lv = plant.l
    steps = 0
    while True:
        plant.step(SETTLE_CHUNK)
        steps += SETTLE_CHUNK
        tcp = plant.tcp_position
        miss = tcp - target
        inplane = float(np.linalg.norm(miss - (miss @ lv) * lv))
        speed = float(np.linalg.norm(plant.data.qvel[:3]))
        if inplane < SETTLE_TOLERANCE and speed < SETTLE_SPEED:
            return tcp
        if steps >= SETTLE_MAX_STEPS:
            raise PlantError(
                f"the TCP did not settle at {np.round(target * 1e3, 4).tolist()} mm within"
                f" {steps} steps (it is {np.linalg.norm(tcp - target) * 1e6:.1f} um away)"
            )
