"""The isometric (hex) grid of the spiral search, visited along a spiral outwards.

The grid is the triangular lattice of side ``a``.  Its largest empty circle is
the circumcircle of one equilateral triangle, of radius ``a / sqrt(3)``; making
its diameter equal to the search tolerance ``eps`` gives ``a = eps sqrt(3) / 2``,
so every point of the plane lies within ``eps / 2`` of a node (Fig. 5 of the
paper).  The nodes are visited along the Archimedean spiral ``r = a (k + theta /
2 pi)`` of pitch ``a``: each node is assigned to the turn ``k`` it lies closest
to and the nodes are sorted by ``k + theta / 2 pi``, so consecutive attempts are
about one grid step apart and the distance from the centre never falls back by
more than ``a``.  The grid is cut at ``radius + eps / 2``: exactly the nodes
needed so that every point of the disc of the search radius lies within
``eps / 2`` of a visited node.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from plant.errors import ControllerError
from vsdata.types import FloatArray

_MAX_NODES = 2_000_000


def hex_spacing(tolerance: float) -> float:
    """Lattice side ``a`` giving a largest empty circle of diameter ``tolerance``.

    ``a = tolerance sqrt(3) / 2``.
    """
    _check_positive("tolerance", tolerance)
    return tolerance * math.sqrt(3.0) / 2.0


def coverage_radius(tolerance: float, radius: float) -> float:
    """Distance from the centre up to which nodes are kept so the disc of ``radius`` is covered."""
    return radius + 0.5 * tolerance


def hex_spiral_nodes(tolerance: float, radius: float) -> FloatArray:
    """In-plane attempt positions ``[K, 2]`` (metres, centre first), in visiting order.

    Every point within ``radius`` of the centre lies within ``tolerance / 2`` of
    one of the nodes.  A node ``n`` is preceded only by nodes closer to the
    centre than ``|n| + a``, so the node covering a point at distance ``rho``
    comes after at most :func:`attempts_bound` attempts, and the attempts to
    reach an error ``|e|`` grow like ``(|e| / tolerance)^2``.
    """
    if not math.isfinite(radius) or radius < 0:
        raise ControllerError(f"search radius must be finite and non-negative, got {radius!r}")
    a = hex_spacing(tolerance)
    xy = _lattice_disc(a, coverage_radius(tolerance, radius))
    rho = np.hypot(xy[:, 0], xy[:, 1])
    turn_fraction = np.mod(np.arctan2(xy[:, 1], xy[:, 0]), 2 * math.pi) / (2 * math.pi)
    turn = np.floor(rho / a - turn_fraction + 0.5)
    key = np.where(rho == 0, -1.0, turn + turn_fraction)
    order = np.lexsort((rho, key))
    out: FloatArray = np.ascontiguousarray(xy[order])
    return out


def attempts_bound(tolerance: float, error: float) -> int:
    """Most attempts before reaching a node within ``tolerance / 2`` of a point ``error`` away.

    The covering node lies within ``|error| + tolerance / 2`` of the centre and
    every node visited before it within that plus one grid step ``a``: the
    bound counts the lattice nodes in that disc.
    """
    a = hex_spacing(tolerance)
    return len(_lattice_disc(a, abs(error) + 0.5 * tolerance + a))


def _lattice_disc(a: float, radius: float) -> FloatArray:
    """Nodes ``i (a, 0) + j (a/2, a sqrt(3)/2)`` within ``radius`` (a hair more, for rounding)."""
    keep = radius * (1.0 + 1e-12)
    if (keep / a) ** 2 * 3.7 > _MAX_NODES:
        raise ControllerError(
            f"a search radius of {radius:.3g} m at grid step {a:.3g} m needs too many nodes"
        )
    jmax = math.ceil(keep / (a * math.sqrt(3.0) / 2.0))
    imax = math.ceil(keep / a) + jmax
    i, j = np.meshgrid(np.arange(-imax, imax + 1), np.arange(-jmax, jmax + 1), indexing="ij")
    x = a * (i + 0.5 * j).ravel()
    y = a * (math.sqrt(3.0) / 2.0) * j.ravel()
    inside = np.hypot(x, y) <= keep
    return np.stack([x[inside], y[inside]], axis=1)


def plane_basis(l: ArrayLike) -> FloatArray:  # noqa: E741 - the paper's name
    """Two orthonormal in-plane axes ``[2, 3]`` for insertion direction ``l``.

    The first axis is world x projected on the plane (world y where ``l`` is
    along x); the second completes a right-handed frame with the normal ``-l``,
    so a board lying flat (``l = (0, 0, -1)``) gets world x and y.
    """
    lv = np.asarray(l, dtype=np.float64)
    norm = float(np.linalg.norm(lv))
    if lv.shape != (3,) or not math.isfinite(norm) or norm < 1e-12:
        raise ControllerError(f"insertion direction must be a non-zero 3-vector, got {l!r}")
    lv = lv / norm
    seed = np.array([1.0, 0.0, 0.0]) if abs(lv[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = seed - (seed @ lv) * lv
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(-lv, e1)
    return np.stack([e1, e2])


def _check_positive(name: str, value: float) -> None:
    if not math.isfinite(value) or value <= 0:
        raise ControllerError(f"{name} must be positive and finite, got {value!r}")
