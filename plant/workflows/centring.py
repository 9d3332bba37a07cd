"""Centring a success position in the region where the pins go in, by probing.

The spiral inserts at the first grid node inside the insertable region — the set of TCP
positions from which the pins enter the holes, about the clearance across — so its
success position lies anywhere up to about clearance/2 from the centre, on the side the
search came from.  As a label that error is the same for all ~100 crops of an insertion;
a regressor averages it over insertions only as 1/sqrt(insertions), and with 10
insertions what is left (~0.04 mm) is as large as the residual the servo must reach.

After a success the cell can measure the region instead: insertion attempts along a
line through an inside point, bisected to the card's ``centring_resolution``, find the
region's two boundaries on that line; their midpoint is the chord's.  For a region with
mirror symmetry about the line's normal through its centre (round pins in round or
octagonal holes; bent pins break it only to second order) the midpoints of chords along
``u`` lie on one line through the centre, so chords along ``u``, then ``v`` through the
first midpoint, then ``u`` again put the label within about the resolution of the centre.
Each probe is one guarded descent like a spiral attempt (from the collection's hop
height), ~0.27 s of simulated time; with the defaults 36 probes (~10 s) per insertion,
paid only while collecting.  Uses only what a real cell measures: the TCP and the
insertion detector.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from plant.cell.controllers import SpiralSearch
from plant.cell.controllers.grid import plane_basis
from plant.cell.loop import DEFAULT_CONTROL_PERIOD, run_controller
from plant.errors import PlantError
from plant.sim.physics import Plant
from plant.workflows.settle import settle_at
from vsdata.cards import Card
from vsdata.types import FloatArray

CHORD_AXES = (0, 1, 0)
"""The in-plane axes (of :func:`plant.cell.controllers.grid.plane_basis`) of the chords."""


@dataclass(frozen=True)
class Centring:
    """Where probing put the label position, and what it cost."""

    position: FloatArray  # [3] on the contact plane, world
    start: FloatArray  # [3] the success position it started from
    probes: int
    sim_seconds: float
    chords: tuple[tuple[float, float], ...]  # (minus, plus) boundary distances per chord (m)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (metres, seconds)."""
        return {
            "position": self.position.tolist(),
            "shift": (self.position - self.start).tolist(),
            "probes": self.probes,
            "sim_seconds": self.sim_seconds,
            "chords": [list(c) for c in self.chords],
        }


def probe_steps(card: Card) -> int:
    """Bisection steps per boundary: the clearance halved down to ``centring_resolution``."""
    resolution = card.collection.centring_resolution
    return max(1, math.ceil(math.log2(card.clearance / resolution)))


def centre_success(
    plant: Plant,
    card: Card,
    success: FloatArray,
    *,
    hop_height: float,
    guard_height: float,
    height_range: float | None = None,
) -> Centring:
    """Probe around ``success`` (a position that inserted) and return the region's centre.

    The plant may hold the pins inserted at ``success``; it is left retracted by
    ``hop_height`` above the last probe.  A boundary not found within the clearance, or
    a probe that jams, is a :class:`PlantError`.  ``height_range``: the board's height
    range the probes stand off by (:meth:`SpiralSearch.from_card`; default the plant's
    world's).
    """
    if height_range is None:
        height_range = getattr(plant, "board_height_range", None)
    l_vec = plant.l
    basis = plane_basis(l_vec)
    span = card.clearance
    steps = probe_steps(card)
    probes = 0
    sim_seconds = 0.0

    def inserts(p: FloatArray) -> bool:
        nonlocal probes, sim_seconds
        if plant.inserted:  # straight out of the holes before moving sideways
            _retract(plant, hop_height)
        search = SpiralSearch.from_card(
            card,
            p,
            l_vec,
            search_radius=0.0,
            approach_height=hop_height,
            hop_height=hop_height,
            guard_height=guard_height,
            height_range=height_range,
            # a probe inserts by the plant's detector: the retraction above keys on it
            declare_depth=None,
        )
        outcome = run_controller(plant, search, control_period=DEFAULT_CONTROL_PERIOD, record=False)
        if outcome.info.get("jammed"):
            raise PlantError(f"a centring probe at {np.round(p * 1e3, 4).tolist()} mm jammed")
        probes += 1
        sim_seconds += outcome.time.total
        return outcome.success

    centre = np.asarray(success, dtype=np.float64).copy()
    chords = []
    for axis in CHORD_AXES:
        d = basis[axis]
        ends = []
        for sign in (-1.0, 1.0):
            inside, outside = 0.0, span
            for _ in range(steps):
                mid = 0.5 * (inside + outside)
                if inserts(centre + sign * mid * d):
                    inside = mid
                else:
                    outside = mid
            if outside == span:
                raise PlantError(
                    f"every probe up to {span * 1e3:.3f} mm (the clearance) from an inserting"
                    " position inserted: the insertable region is wider than the card says"
                )
            ends.append(0.5 * (inside + outside))
        chords.append((ends[0], ends[1]))
        centre = centre + 0.5 * (ends[1] - ends[0]) * d
    if plant.inserted:
        _retract(plant, hop_height)
    return Centring(
        position=centre,
        start=np.asarray(success, dtype=np.float64).copy(),
        probes=probes,
        sim_seconds=sim_seconds,
        chords=tuple(chords),
    )


def _retract(plant: Plant, height: float) -> None:
    """Pull the pins straight out along ``-l`` and hold until settled."""
    settle_at(plant, plant.tcp_position - height * plant.l)
