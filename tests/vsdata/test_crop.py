"""Crops: centred on the projected h, u along +x, to scale (f = r z / side), mirror-consistent."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vsdata import crop_geometry, extract_crop, look_at
from vsdata.labels import unit

H = np.array([0.1, 0.02, 0.0])
L = np.array([0.0, 0.0, -1.0])
SIDE, R = 0.008, 64


def _camera(azimuth_deg: float):  # type: ignore[no-untyped-def]
    az, el = math.radians(azimuth_deg), math.radians(35.0)
    pos = H + 0.2 * np.array(
        [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
    )
    return look_at("cam", pos, H, 640, 480, math.radians(5.0))


def _image_with_dot(camera, point: np.ndarray, sigma: float = 2.0) -> np.ndarray:  # type: ignore[no-untyped-def]
    """A dark image with a bright Gaussian dot at the projection of ``point``."""
    px, py = camera.project(point)
    yy, xx = np.mgrid[0 : camera.height, 0 : camera.width].astype(np.float64)
    dot = 250.0 * np.exp(-((xx - px) ** 2 + (yy - py) ** 2) / (2 * sigma**2))
    return np.repeat(dot[:, :, None], 3, axis=2).astype(np.uint8)


def _centroid(crop: np.ndarray) -> np.ndarray:
    w = crop[:, :, 0].astype(np.float64)
    w = np.where(w > 20, w, 0.0)
    yy, xx = np.mgrid[0 : crop.shape[0], 0 : crop.shape[1]]
    return np.array([(w * xx).sum() / w.sum(), (w * yy).sum() / w.sum()])


@pytest.mark.parametrize("azimuth", [-45.0, -135.0, 60.0])
def test_geometry(azimuth: float) -> None:
    cam = _camera(azimuth)
    g = crop_geometry(cam, H, L, SIDE, R)
    np.testing.assert_allclose(g.u, unit(np.cross(L, H - cam.position)))
    assert g.z == pytest.approx(0.2)
    assert g.f == pytest.approx(R * g.z / SIDE)
    assert g.corners_px.shape == (4, 2)
    centre = cam.project(H)
    np.testing.assert_allclose(g.corners_px.mean(axis=0), centre, atol=0.05)
    # tl -> tr runs along the projection of +u
    along_u = cam.project(H + 1e-4 * g.u) - centre
    edge = g.corners_px[1] - g.corners_px[0]
    assert np.dot(unit(along_u), unit(edge)) > 0.999


@pytest.mark.parametrize("azimuth", [-45.0, -135.0])
def test_hole_at_centre_and_u_along_plus_x(azimuth: float) -> None:
    cam = _camera(azimuth)
    g = crop_geometry(cam, H, L, SIDE, R)
    centre = (R - 1) / 2
    np.testing.assert_allclose(
        _centroid(extract_crop(_image_with_dot(cam, H), g, R)), [centre, centre], atol=0.15
    )
    d = 1e-3  # 1 mm along u lands d / side * r = 8 crop pixels to the right
    for sign in (+1, -1):
        crop = extract_crop(_image_with_dot(cam, H + sign * d * g.u), g, R)
        x, y = _centroid(crop)
        assert x == pytest.approx(centre + sign * d / SIDE * R, abs=0.2)
        assert y == pytest.approx(centre, abs=0.2)
    # the crop's vertical axis is "down" = view x u: points below h land below the centre
    down = unit(np.cross(unit(H - cam.position), g.u))
    x, y = _centroid(extract_crop(_image_with_dot(cam, H + d * down), g, R))
    assert y == pytest.approx(centre + d / SIDE * R, abs=0.2) and x == pytest.approx(
        centre, abs=0.2
    )


def test_crop_is_uint8_r_by_r_and_oversample_one() -> None:
    cam = _camera(-45.0)
    g = crop_geometry(cam, H, L, SIDE, R)
    image = _image_with_dot(cam, H)
    for oversample in (1, 2, 3):
        crop = extract_crop(image, g, R, oversample=oversample)
        assert crop.shape == (R, R, 3) and crop.dtype == np.uint8 and crop.flags.c_contiguous
