"""A spiral search that trusts the servo only so far: the servoed centre first, then the nominal.

A servo that was right puts the part within the insertable region, so the spiral
inserts at its first node; when its search has to leave a small disc around the
servoed position the servo's correction is suspect (a knocked camera, lighting
the model never saw), and searching on from there costs the square of how far
off it is.  :class:`FallbackSpiral` visits the hex-spiral nodes within
``trust_radius`` of the servoed centre, then those of the card's full spiral
around the *nominal* hole estimate — the search the cell runs without the servo
— skipping the nodes inside the disc it already covered.  So an undetected
drift costs at most the trust disc's attempts on top of a spiral-only insertion.

A pure controller: the same :class:`~plant.cell.controllers.spiral.SpiralSearch`
state machine, with another visiting order.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from plant.cell.controllers.grid import hex_spiral_nodes, plane_basis
from plant.cell.controllers.spiral import SearchResult, SpiralSearch
from plant.cell.motion import MotionLimits
from plant.errors import ControllerError
from vsdata.cards import Card
from vsdata.types import FloatArray


class FallbackSpiral(SpiralSearch):
    """Nodes within ``trust_radius`` of ``centre``, then the spiral around ``hole_estimate``.

    ``hole_estimate`` (the cell's nominal estimate) and the other arguments are
    those of :class:`SpiralSearch`; ``centre`` is the servoed position on the
    contact plane.  The second stage is the search of :class:`SpiralSearch`
    around ``hole_estimate`` to ``search_radius``, less its nodes within
    ``trust_radius`` of ``centre`` (the first stage tried them).
    ``trusted_nodes`` counts the first stage's nodes (:meth:`fell_back`).

    The first stage's nodes lie within ``trust_radius`` of ``centre``, so a
    success there is never further from the servoed position; they cover the
    disc of ``trust_radius - tolerance / 2`` to the search tolerance.
    """

    def __init__(
        self,
        hole_estimate: ArrayLike,
        l: ArrayLike,  # noqa: E741 - the paper's name
        tolerance: float,
        search_radius: float,
        motion: MotionLimits,
        approach_height: float,
        *,
        centre: ArrayLike,
        trust_radius: float,
        **options: Any,
    ) -> None:
        super().__init__(
            hole_estimate, l, tolerance, search_radius, motion, approach_height, **options
        )
        c = np.array(centre, dtype=np.float64)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise ControllerError(f"servoed centre must be a finite 3-vector, got {centre!r}")
        if not (np.isfinite(trust_radius) and trust_radius >= 0):
            raise ControllerError(f"trust_radius must be >= 0, got {trust_radius!r}")
        inside = trust_radius * (1.0 + 1e-9)
        basis = plane_basis(self.l)
        disc = hex_spiral_nodes(self.tolerance, trust_radius)
        disc = disc[np.hypot(disc[:, 0], disc[:, 1]) <= inside]
        trusted = c + disc @ basis
        away = (self.nodes - c) @ basis.T
        rest = self.nodes[np.hypot(away[:, 0], away[:, 1]) > inside]
        self.centre: FloatArray = c
        self.trust_radius = float(trust_radius)
        self.trusted_nodes = len(trusted)
        """Nodes of the first stage (around ``centre``)."""
        self.nodes = np.concatenate([trusted, rest])
        self.nodes_plane = (self.nodes - self.hole_estimate) @ basis.T

    @classmethod
    def for_card(
        cls,
        card: Card,
        centre: ArrayLike,
        hole_estimate: ArrayLike,
        trust_radius: float,
        l: ArrayLike = (0.0, 0.0, -1.0),  # noqa: E741
        **overrides: Any,
    ) -> FallbackSpiral:
        """The card's search (:meth:`SpiralSearch.from_card`) with the trusted disc first."""
        search = cls.from_card(
            card, hole_estimate, l, centre=centre, trust_radius=trust_radius, **overrides
        )
        assert isinstance(search, FallbackSpiral)
        return search

    def fell_back(self, result: SearchResult | None = None) -> bool:
        """Whether the search left the trusted disc (``result``: this search's by default)."""
        r = self.result if result is None else result
        if r is None:
            return False
        if r.node_index is None:  # failed or jammed: the attempts tell how far it got
            return r.attempts > self.trusted_nodes
        return r.node_index >= self.trusted_nodes
