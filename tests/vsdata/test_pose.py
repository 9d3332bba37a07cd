"""Pose math against cases worked by hand, round trips and an independent projection.

Hand cases:

* 90° about z: ``R = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]`` (x goes to y), ``θu = (0, 0, π/2)``.
* 180° about x: ``R = diag(1, -1, -1)``, ``θu = (π, 0, 0)`` (or its opposite).
* A camera 0.2 m above the board (``n = (0, 0, 1)``, ``d = 0.2``), ``f = 100 px``, moved by
  ``c0tc = (0.01, 0, 0)`` (1 cm along its x): a board point at pixel ``(u, v)`` of ``I0``
  is at ``u − f tx / d = u − 5`` px in the new view.
* Moved 5 cm towards the board (``c0tc = (0, 0, 0.05)``): the depth falls from 0.2 to
  0.15 m, so offsets from the principal point grow by ``0.2 / 0.15 = 4/3``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from vsdata import look_at
from vsdata.errors import PoseError
from vsdata.pose import (
    check_plane,
    exp_twist,
    homogeneous,
    intrinsics,
    inverse,
    plane_homography,
    pose_from_plane_homography,
    pose_from_vector,
    pose_vector,
    rescale_intrinsics,
    rotation_from_thetau,
    thetau_from_rotation,
)

K = np.array([[100.0, 0.0, 64.0], [0.0, 100.0, 48.0], [0.0, 0.0, 1.0]])
N = np.array([0.0, 0.0, 1.0])
D = 0.2


def _apply(H: np.ndarray, uv: np.ndarray) -> np.ndarray:
    p = H @ np.array([uv[0], uv[1], 1.0])
    return p[:2] / p[2]


def test_quarter_turn_about_z() -> None:
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(thetau_from_rotation(R), [0.0, 0.0, math.pi / 2], atol=1e-12)
    np.testing.assert_allclose(rotation_from_thetau([0.0, 0.0, math.pi / 2]), R, atol=1e-12)


def test_half_turn_about_x() -> None:
    tu = thetau_from_rotation(np.diag([1.0, -1.0, -1.0]))
    assert abs(abs(tu[0]) - math.pi) < 1e-9 and np.allclose(tu[1:], 0.0, atol=1e-9)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 0.3, 2.0, math.pi - 1e-2, math.pi - 1e-6])
def test_thetau_round_trip(angle: float) -> None:
    rng = np.random.default_rng(int(angle * 1e6))
    for _ in range(20):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        tu = axis * angle
        R = rotation_from_thetau(tu)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        back = thetau_from_rotation(R)
        if angle > math.pi - 1e-3:  # u and -u are the same rotation at pi
            np.testing.assert_allclose(rotation_from_thetau(back), R, atol=1e-9)
        else:
            np.testing.assert_allclose(back, tu, atol=1e-9)


def test_pose_vector_round_trip_and_inverse() -> None:
    v = np.array([0.01, -0.02, 0.005, 0.1, -0.2, 0.3])
    T = pose_from_vector(v)
    np.testing.assert_allclose(pose_vector(T), v, atol=1e-12)
    np.testing.assert_allclose(T @ inverse(T), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(inverse(inverse(T)), T, atol=1e-12)


def test_translation_along_x_shifts_the_image_by_f_tx_over_d() -> None:
    H = plane_homography(K, homogeneous(np.eye(3), [0.01, 0.0, 0.0]), N, D)
    np.testing.assert_allclose(_apply(H, np.array([30.0, 40.0])), [25.0, 40.0], atol=1e-9)


def test_approach_magnifies_by_the_depth_ratio() -> None:
    H = plane_homography(K, homogeneous(np.eye(3), [0.0, 0.0, 0.05]), N, D)
    uv = np.array([64.0 + 30.0, 48.0 - 12.0])
    np.testing.assert_allclose(_apply(H, uv), [64.0 + 40.0, 48.0 - 16.0], atol=1e-9)


def test_homography_agrees_with_projecting_plane_points() -> None:
    """Independent check: project board points through two vsdata cameras."""
    cam0 = look_at("c0", [0.03, -0.02, 0.2], [0.0, 0.0, 0.0], 128, 96, math.radians(60))
    w0 = homogeneous(cam0.rotation, cam0.position)  # world T c0
    c0Tc = pose_from_vector([0.012, -0.007, 0.01, 0.08, -0.12, 0.3])
    wTc = w0 @ c0Tc
    cam = type(cam0)("c", 128, 96, cam0.fx, cam0.fy, cam0.cx, cam0.cy, wTc[:3, :3], wTc[:3, 3])
    n0 = cam0.rotation.T @ np.array([0.0, 0.0, -1.0])  # board normal (down) in c0
    d0 = float(n0 @ cam0.to_camera(np.zeros(3)))
    H = plane_homography(cam0.K, c0Tc, n0, d0)
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-0.05, 0.05, (50, 2)), np.zeros(50)])
    for p in pts:
        np.testing.assert_allclose(_apply(H, cam0.project(p)), cam.project(p), atol=1e-7)


@pytest.mark.parametrize("scale", [1.0, 37.5, -0.02])
def test_the_plane_homography_decomposes_back_to_its_pose(scale: float) -> None:
    """With the plane known, H (at any scale) gives back c0Tc: tilted planes, big turns."""
    rng = np.random.default_rng(3)
    n0 = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0])
    for _ in range(20):
        v = np.concatenate([rng.normal(0, 0.02, 3), rng.normal(0, 0.3, 3)])
        c0Tc = pose_from_vector(v)
        H = plane_homography(K, c0Tc, n0, 0.2) * scale
        np.testing.assert_allclose(pose_from_plane_homography(H, K, n0, 0.2), c0Tc, atol=1e-9)


def test_a_degenerate_homography_is_refused() -> None:
    with pytest.raises(PoseError, match="degenerate"):
        pose_from_plane_homography(np.zeros((3, 3)), K, N, D)
    with pytest.raises(PoseError, match="NaN"):
        pose_from_plane_homography(np.full((3, 3), np.nan), K, N, D)


def test_rescaled_intrinsics_keep_pixel_centres() -> None:
    K1 = intrinsics(400, 400, math.radians(60))
    K2 = rescale_intrinsics(K1, 0.25)
    np.testing.assert_allclose(K2, intrinsics(100, 100, math.radians(60)), atol=1e-12)


def test_exp_twist_pure_rotation_and_translation() -> None:
    T = exp_twist([0.1, 0.0, 0.0], [0.0, 0.0, 0.0], 2.0)
    np.testing.assert_allclose(T[:3, 3], [0.2, 0.0, 0.0], atol=1e-12)
    T = exp_twist([0.0, 0.0, 0.0], [0.0, 0.0, 0.5], 1.0)
    np.testing.assert_allclose(thetau_from_rotation(T[:3, :3]), [0.0, 0.0, 0.5], atol=1e-12)
    # a quarter circle of radius 1: moving along x while turning about z by pi/2
    T = exp_twist([math.pi / 2, 0.0, 0.0], [0.0, 0.0, math.pi / 2], 1.0)
    np.testing.assert_allclose(T[:3, 3], [1.0, 1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize(
    ("n", "d", "match"),
    [
        ([0.0, 0.0, 1.0], -0.2, "in front"),
        ([0.0, 0.0, -1.0], 0.2, "in front"),
        ([1.0, 0.0, 0.0], 0.2, "in front"),
        ([0.0, 0.0, 0.0], 0.2, "zero"),
        ([0.0, float("nan"), 1.0], 0.2, "NaN"),
    ],
)
def test_bad_planes(n: list[float], d: float, match: str) -> None:
    with pytest.raises(PoseError, match=match):
        check_plane(n, d)


def test_camera_beyond_the_plane_is_refused() -> None:
    with pytest.raises(PoseError, match="in front"):
        plane_homography(K, homogeneous(np.eye(3), [0.0, 0.0, 0.25]), N, D)


def test_bad_poses() -> None:
    with pytest.raises(PoseError, match="NaN"):
        pose_from_vector([0.0, float("nan"), 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(PoseError, match="rotation"):
        homogeneous(np.diag([1.0, 1.0, -1.0]), [0.0, 0.0, 0.0])
    with pytest.raises(PoseError, match="shape"):
        pose_vector(np.eye(3))
