"""The label geometry against a case computed by hand, with two cameras.

Board flat, ``l = (0, 0, -1)``, hole ``h = 0``.  Camera 1 at ``c1 = (0.1, 0, 0.1)``:
``v1 = h - c1 = (-0.1, 0, -0.1)``,
``l x v1 = (0*(-0.1) - (-1)*0, (-1)*(-0.1) - 0*(-0.1), 0) = (0, 0.1, 0)``, so ``u1 = (0, 1, 0)``.
Camera 2 at ``c2 = (0, 0.1, 0.1)``: ``v2 = (0, -0.1, -0.1)``,
``l x v2 = (0*(-0.1) - (-1)*(-0.1), (-1)*0 - 0*(-0.1), 0) = (-0.1, 0, 0)``, so ``u2 = (-1, 0, 0)``.

TCP offset from the success position ``(-0.3, 0.2, 0.5) mm``: the in-plane error
(the correction) is ``e = (0.3, -0.2, 0) mm``, ``q1 = e.u1 = -0.2 mm``,
``q2 = e.u2 = -0.3 mm``.  With ``f = (800, 1000) px``, ``z = (0.2, 0.25) m``, ``r = 64``:
``y1 = -0.2e-3 * 800 / (64 * 0.2) = -0.0125`` and ``y2 = -0.3e-3 * 1000 / (64 * 0.25) = -0.01875``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from vsdata import (
    DatasetInfo,
    error_directions,
    error_from_labels,
    error_from_offsets,
    labels_from_error,
    look_at,
    project_to_plane,
    scalar_errors_from_labels,
)

L = np.array([0.0, 0.0, -1.0])
H = np.zeros(3)
CAMS = np.array([[0.1, 0.0, 0.1], [0.0, 0.1, 0.1]])
OFFSET = np.array([-0.3e-3, 0.2e-3, 0.5e-3])
F = np.array([800.0, 1000.0])
Z = np.array([0.2, 0.25])
R = 64


def test_error_directions_by_hand() -> None:
    np.testing.assert_allclose(error_directions(L, H, CAMS), [[0, 1, 0], [-1, 0, 0]], atol=1e-15)


def test_error_from_offsets_by_hand() -> None:
    np.testing.assert_allclose(error_from_offsets(OFFSET, L), [0.3e-3, -0.2e-3, 0.0], atol=1e-18)
    np.testing.assert_allclose(project_to_plane(OFFSET, L), [-0.3e-3, 0.2e-3, 0.0], atol=1e-18)


def test_labels_by_hand() -> None:
    U = error_directions(L, H, CAMS)
    e = error_from_offsets(OFFSET, L)
    y = labels_from_error(e, U, F, Z, R)
    np.testing.assert_allclose(y, [-0.0125, -0.01875], rtol=1e-12)
    np.testing.assert_allclose(
        scalar_errors_from_labels(y, F, Z, R), [-0.2e-3, -0.3e-3], rtol=1e-12
    )
    np.testing.assert_allclose(error_from_labels(y, U, F, Z, R), [0.3e-3, -0.2e-3, 0.0], atol=1e-15)


def test_dataset_info_uses_the_same_formula() -> None:
    """With real look-at cameras at c1, c2 the crop's f = r z / side, so y = q / side."""
    cams = tuple(look_at(f"c{j}", c, H, 640, 480, math.radians(10)) for j, c in enumerate(CAMS))
    side = 0.008
    info = DatasetInfo(
        component="T", cameras=cams, l=L, h=H, resolution=R, crop_side=side, source="test"
    )
    np.testing.assert_allclose(info.U, [[0, 1, 0], [-1, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(info.z, [math.sqrt(0.02)] * 2, rtol=1e-12)
    np.testing.assert_allclose(info.f, R * math.sqrt(0.02) / side, rtol=1e-12)
    y = info.labels_from_offsets(OFFSET[None, :])
    assert y.dtype == np.float32
    np.testing.assert_allclose(y[0], [-0.2e-3 / side, -0.3e-3 / side], rtol=1e-6)


def test_batched_and_oblique_cameras_round_trip() -> None:
    rng = np.random.default_rng(0)
    cams = np.array([[0.15, -0.1, 0.12], [-0.1, -0.14, 0.11], [0.02, 0.2, 0.1]])
    U = error_directions(L, H, cams)
    np.testing.assert_allclose(U @ L, 0.0, atol=1e-15)  # every u lies in the plane
    offsets = rng.uniform(-1e-3, 1e-3, (50, 3))
    e = error_from_offsets(offsets, L)
    f, z = np.array([700.0, 900.0, 1100.0]), np.array([0.21, 0.19, 0.23])
    y = labels_from_error(e, U, f, z, 96)
    assert y.shape == (50, 3)
    np.testing.assert_allclose(error_from_labels(y, U, f, z, 96), e, atol=1e-15)


def test_mirroring_a_crop_flips_the_label_sign() -> None:
    """u runs along +x in a crop: mirroring swaps the sign of e.u, so y -> -y (augmentation)."""
    U = error_directions(L, H, CAMS)
    e = error_from_offsets(OFFSET, L)
    np.testing.assert_allclose(labels_from_error(-e, U, F, Z, R), -labels_from_error(e, U, F, Z, R))


def test_camera_along_l_is_refused() -> None:
    with pytest.raises(ValueError, match="looks along the insertion direction"):
        error_directions(L, H, np.array([[0.0, 0.0, 0.3]]))
