"""The label geometry of in-plane visual servoing, as pure numpy functions.

Notation of the paper (Haugaard et al., Sec. III-B): insertion direction ``l``,
camera centre ``c_j``, approximate hole position ``h``, view vector
``v_j = h - c_j``, error direction ``u_j = (l x v_j)/|l x v_j|``, in-plane error
``e`` (target minus current TCP, ``e . l = 0``), scalar error ``q_j = e . u_j``
and label ``y_j = q_j f_j / (r z_j)``.  The collector, the trainer and the servo
all use these functions, so the sign and scale conventions live in one place.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from vsdata.types import FloatArray


def unit(vector: ArrayLike) -> FloatArray:
    """``vector`` scaled to unit length; a zero vector raises ``ValueError``."""
    v = np.asarray(vector, dtype=np.float64)
    norm = float(np.linalg.norm(v))
    if not np.isfinite(norm) or norm < 1e-12:
        raise ValueError(f"cannot normalise {v!r}")
    out: FloatArray = v / norm
    return out


def error_directions(l: ArrayLike, h: ArrayLike, camera_positions: ArrayLike) -> FloatArray:  # noqa: E741
    """The error directions ``U [n_cams, 3]``, row j is ``u_j``."""
    lv = unit(l)
    views = np.asarray(h, dtype=np.float64)[None, :] - np.atleast_2d(camera_positions)
    crosses = np.cross(lv[None, :], views)
    norms = np.linalg.norm(crosses, axis=1, keepdims=True)
    if np.any(norms < 1e-12):
        raise ValueError("a camera looks along the insertion direction: its u is undefined")
    out: FloatArray = crosses / norms
    return out


def project_to_plane(vectors: ArrayLike, l: ArrayLike) -> FloatArray:  # noqa: E741
    """Remove the component along ``l`` from vectors ``[..., 3]``."""
    lv = unit(l)
    v = np.asarray(vectors, dtype=np.float64)
    out: FloatArray = v - (v @ lv)[..., None] * lv
    return out


def in_plane_distance(vector: ArrayLike, l: ArrayLike) -> float:  # noqa: E741
    """Length of ``vector`` projected on the plane orthogonal to ``l`` (e.g. a residual error)."""
    return float(np.linalg.norm(project_to_plane(vector, l)))


def error_from_offsets(offsets: ArrayLike, l: ArrayLike) -> FloatArray:  # noqa: E741
    """In-plane errors ``e`` of TCP positions offset by ``offsets`` from the success position.

    ``offset = p - p*``, and ``e`` is the correction to apply, ``p* - p``,
    projected on the plane.
    """
    return -project_to_plane(offsets, l)


def labels_from_error(e: ArrayLike, U: ArrayLike, f: ArrayLike, z: ArrayLike, r: int) -> FloatArray:
    """Labels ``y [..., n_cams] = (e . u_j) f_j / (r z_j)`` for errors ``e [..., 3]``."""
    q = np.asarray(e, dtype=np.float64) @ np.asarray(U, dtype=np.float64).T
    out: FloatArray = q * np.asarray(f, dtype=np.float64) / (r * np.asarray(z, dtype=np.float64))
    return out


def scalar_errors_from_labels(y: ArrayLike, f: ArrayLike, z: ArrayLike, r: int) -> FloatArray:
    """Scalar errors ``q_j = y_j r z_j / f_j`` (metres)."""
    out: FloatArray = (
        np.asarray(y, dtype=np.float64) * r * np.asarray(z, dtype=np.float64)
    ) / np.asarray(f, dtype=np.float64)
    return out


def error_from_labels(y: ArrayLike, U: ArrayLike, f: ArrayLike, z: ArrayLike, r: int) -> FloatArray:
    """The in-plane error ``e [..., 3]`` solving ``U e = q`` by least squares (minimum norm).

    With every ``u_j`` orthogonal to ``l`` the minimum-norm solution lies in the
    plane, so ``e . l = 0`` holds without a constraint.
    """
    q = scalar_errors_from_labels(y, f, z, r)
    pinv = np.linalg.pinv(np.asarray(U, dtype=np.float64))
    out: FloatArray = q @ pinv.T
    return out
