"""Cameras of the plant: MuJoCo renders agree with the OpenCV calibrations and the crop geometry."""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from plant import Plant, no_variation
from plant.sim.render import camera_from_mujoco
from vsdata.cards import BUILTIN_CARDS, load_card

os.environ.setdefault("MUJOCO_GL", "egl")

BOARD_ONLY = (0, 1)
PART_ONLY = (2,)


def copper_mask(image: np.ndarray) -> np.ndarray:
    """Pixels of the copper pads (bright, red well above blue); mask, silk and traces are not."""
    rgb = image.astype(np.int32)
    return (rgb[..., 0] > 150) & (rgb[..., 0] - rgb[..., 2] > 70) & (rgb[..., 1] > 100)


def centroid(weights: np.ndarray) -> np.ndarray:
    """Centroid (x, y) in pixels of a mask or of grey levels."""
    w = weights.astype(np.float64)
    total = w.sum()
    assert total > 0, "nothing to take the centroid of"
    ys, xs = np.indices(w.shape)
    return np.array([(xs * w).sum() / total, (ys * w).sum() / total])


def pad_centres(image: np.ndarray) -> np.ndarray:
    """Centres ``[n, 2]`` of the pads: each pad's outer outline, filled (the hole and the
    barrel seen through it are not symmetric; the outline on the board surface is)."""
    mask = copper_mask(image).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    out = []
    for contour in contours:
        filled = np.zeros_like(mask)
        cv2.drawContours(filled, [contour], -1, 1, thickness=-1)
        out.append(centroid(filled))
    return np.array(out)


def footprint_pad_centre(image: np.ndarray, outline_px: np.ndarray) -> np.ndarray:
    """Centre of the copper inside a pad's projected outline (a polygon in pixels), holes filled."""
    window = np.zeros(image.shape[:2], np.uint8)
    cv2.fillPoly(window, [np.round(outline_px * 16).astype(np.int32)], 1, shift=4)
    mask = (copper_mask(image) & window.astype(bool)).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    filled = np.zeros_like(mask)
    cv2.drawContours(filled, contours, -1, 1, thickness=-1)
    return centroid(filled)


def pads_centre(image: np.ndarray) -> np.ndarray:
    """Centre of the whole pad pattern: the centroid of every pad's filled outline."""
    mask = copper_mask(image).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    filled = np.zeros_like(mask)
    cv2.drawContours(filled, contours, -1, 1, thickness=-1)
    return centroid(filled)


def hole_positions(plant: Plant) -> np.ndarray:
    """True world positions of the hole centres on the board top."""
    xy = plant.card.pins.positions()
    return np.column_stack([xy, np.zeros(len(xy))]) + plant.true_hole


@pytest.mark.parametrize("name", BUILTIN_CARDS)
def test_nominal_cameras_follow_the_card(name: str) -> None:
    card = load_card(name)
    plant = Plant(card, no_variation(card))
    cams = card.cameras
    w, h = cams.image_size
    for cam, az in zip(plant.nominal_cameras, cams.azimuths, strict=True):
        el, d = cams.elevation, cams.distance
        expect = d * np.array(
            [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
        )
        assert cam.position == pytest.approx(expect, abs=1e-9)
        assert cam.fy == pytest.approx(0.5 * h / math.tan(0.5 * cams.fovy))
        assert (cam.cx, cam.cy) == ((w - 1) / 2, (h - 1) / 2)
        assert cam.project(plant.nominal_hole) == pytest.approx([cam.cx, cam.cy], abs=1e-6)
        assert abs(cam.rotation[2, 0]) < 1e-9  # zero roll: the image x axis is horizontal
    # Without calibration error the true cameras are the nominal ones.
    for a, b in zip(plant.true_cameras, plant.nominal_cameras, strict=True):
        assert a.position == pytest.approx(b.position, abs=1e-12)
        assert np.allclose(a.rotation, b.rotation, atol=1e-12)


@pytest.mark.parametrize("name", BUILTIN_CARDS)
def test_rendered_pads_sit_where_the_calibration_projects_the_holes(name: str) -> None:
    card = load_card(name)
    plant = Plant(card, no_variation(card))
    images = plant.render(groups=BOARD_ONLY)
    for image, cam in zip(images, plant.nominal_cameras, strict=True):
        found = pad_centres(image)
        expect = cam.project(hole_positions(plant))
        assert len(found) == len(expect)
        for p in expect:  # every hole has a pad centred within 0.25 px of its projection
            assert np.min(np.linalg.norm(found - p, axis=1)) < 0.25


def crop_homography(geo: object, r: int) -> np.ndarray:
    """Full image pixels -> crop pixels, the mapping :func:`vsdata.crop.extract_crop` samples."""
    dst = np.array([[-0.5, -0.5], [r - 0.5, -0.5], [r - 0.5, r - 0.5], [-0.5, r - 0.5]])
    src = np.asarray(geo.corners_px, dtype=np.float32)  # type: ignore[attr-defined]
    return cv2.getPerspectiveTransform(src, dst.astype(np.float32))


def apply_h(hom: np.ndarray, points: np.ndarray) -> np.ndarray:
    p = np.column_stack([points, np.ones(len(points))]) @ hom.T
    return p[:, :2] / p[:, 2:]


@pytest.mark.parametrize("name", BUILTIN_CARDS)
def test_projected_nominal_hole_is_at_the_crop_centre(name: str) -> None:
    card = load_card(name)
    plant = Plant(card, no_variation(card))
    crops = plant.crops(groups=BOARD_ONLY)
    r = card.cameras.resolution
    centre = np.array([(r - 1) / 2, (r - 1) / 2])
    assert crops.shape == (card.cameras.count, r, r, 3) and crops.dtype == np.uint8
    holes = hole_positions(plant)
    for crop, geo, cam in zip(crops, plant.crop_geometries, plant.nominal_cameras, strict=True):
        hom = crop_homography(geo, r)
        h_px = cam.project(plant.nominal_hole)[None, :]
        assert apply_h(hom, h_px)[0] == pytest.approx(centre, abs=1e-4)
        # Every pad sits in the crop where its hole maps to, to the resolution of a thresholded
        # blob of a few crop pixels (the full-image test above holds them to 0.25 px).
        expect = apply_h(hom, cam.project(holes))
        # Each pad's own footprint on the board, widened into half the gap to its neighbours.
        xy = card.pins.positions()
        gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy))
        reach = 0.5 * card.hole.pad_diameter + 0.25 * (gaps.min() - card.hole.pad_diameter)
        ring = np.linspace(0.0, 2 * np.pi, 48, endpoint=False)
        circle = reach * np.column_stack([np.cos(ring), np.sin(ring), np.zeros_like(ring)])
        found = np.array(
            [footprint_pad_centre(crop, apply_h(hom, cam.project(hole + circle))) for hole in holes]
        )
        assert np.linalg.norm(found - expect, axis=1).max() < 0.6
        assert np.linalg.norm(found - expect, axis=1).mean() < 0.35
        if np.ptp(holes[:, 0]) < 7e-3:  # small patterns: their mean is h (no perspective bias)
            assert found.mean(axis=0) == pytest.approx(centre, abs=0.2)


@pytest.mark.parametrize("name", ["LED", "C1", "C2"])  # bodies that leave the pins in view
def test_moving_the_tcp_along_u_moves_the_part_right_in_that_crop(name: str) -> None:
    card = load_card(name)
    plant = Plant(card, no_variation(card))
    r, side = card.cameras.resolution, card.cameras.crop_side
    start = plant.nominal_hole + np.array([0.0, 0.0, 1.0e-3])
    step = 1.0e-3
    for j, geo in enumerate(plant.crop_geometries):
        plant.reset(start)
        before = centroid(plant.crops(groups=PART_ONLY)[j].max(axis=-1))
        plant.reset(start + step * geo.u)
        after = centroid(plant.crops(groups=PART_ONLY)[j].max(axis=-1))
        shift = after - before
        # The part moves right by |step| r / side crop pixels (to the pixel grid of the
        # render: no anti-aliasing), and not up or down.
        assert shift[0] == pytest.approx(step * r / side, abs=0.4)
        assert abs(shift[1]) < 0.4


@pytest.mark.parametrize("name", ["LED", "C2"])
def test_pin_tips_render_where_the_tcp_puts_them(name: str) -> None:
    """TCP at h + 1 mm: each pin's silhouette ends at its projected tip, centred on it."""
    card = load_card(name)
    plant = Plant(card, no_variation(card))
    tcp = plant.nominal_hole + np.array([0.0, 0.0, 1.0e-3])
    plant.reset(tcp)
    tips = np.column_stack([card.pins.positions(), np.zeros(card.pins.count)]) + tcp
    radius = card.pins.diameter / 2
    for image, cam in zip(plant.render(groups=PART_ONLY), plant.nominal_cameras, strict=True):
        mask = image.max(axis=-1) > 10
        for tip in tips:
            u, v = cam.project(tip)
            # The lowest point in the image of a vertical cylinder's bottom rim: the rim
            # point along the horizontal part of the camera's down axis.
            down = cam.rotation[:, 1] * np.array([1.0, 1.0, 0.0])
            low = cam.project(tip + radius * down / np.linalg.norm(down))[1]
            col = round(float(u))
            band = mask[:, col - 1 : col + 2]
            bottom = np.nonzero(band.any(axis=1))[0].max()
            assert bottom == pytest.approx(low, abs=1.0)
            rows = mask[int(v) - 12 : int(v) - 2]
            cols = np.nonzero(rows.any(axis=0))[0]
            near = cols[np.abs(cols - u) < 8]
            assert 0.5 * (near.min() + near.max()) == pytest.approx(u, abs=0.6)


def test_true_cameras_carry_the_calibration_error() -> None:
    card = load_card("LED")
    plant = Plant(card, seed=3)
    images = plant.render(groups=BOARD_ONLY)
    hole = plant.true_hole
    for image, true, nominal in zip(images, plant.true_cameras, plant.nominal_cameras, strict=True):
        seen = pads_centre(image)
        offset = np.linalg.norm(true.project(hole) - nominal.project(hole))
        assert offset > 1.0  # this seed's error moves the hole by more than a pixel...
        assert seen == pytest.approx(true.project(hole), abs=0.25)  # ...and the render follows it
    # The crops stay on the nominal calibration: the hole is off their centre.
    crops = plant.crops(groups=BOARD_ONLY)
    r = card.cameras.resolution
    assert any(np.linalg.norm(pads_centre(c) - (r - 1) / 2) > 0.5 for c in crops)


def test_dataset_info_carries_the_nominal_calibration_and_crop_geometry() -> None:
    card = load_card("DSUB")
    plant = Plant(card, seed=5)
    info = plant.dataset_info(extra={"seed": 5})
    assert info.component == "DSUB" and info.source == "sim"
    assert info.card_fingerprint == card.fingerprint()
    assert info.n_cameras == card.cameras.count
    assert info.l == pytest.approx([0.0, 0.0, -1.0]) and info.h == pytest.approx(np.zeros(3))
    assert info.extra["seed"] == 5
    r, side = card.cameras.resolution, card.cameras.crop_side
    for j, (cam, geo) in enumerate(zip(info.cameras, plant.crop_geometries, strict=True)):
        assert cam.position == pytest.approx(plant.nominal_cameras[j].position)
        assert info.U[j] == pytest.approx(geo.u)
        assert info.f[j] == pytest.approx(r * info.z[j] / side)


def test_camera_conversion_reads_the_model_pose() -> None:
    card = load_card("PH")
    plant = Plant(card, seed=1)
    w, h = card.cameras.image_size
    true = plant.true_cameras[0]  # runs the kinematics
    cam = camera_from_mujoco(plant.model, plant.data, "cam0", w, h)
    assert cam.position == pytest.approx(true.position)
    assert np.linalg.norm(cam.position - plant.nominal_cameras[0].position) > 1e-6
    # Looking along +z of the OpenCV frame is looking along -z of the MuJoCo camera.
    mj_forward_axis = -plant.data.cam_xmat[0].reshape(3, 3)[:, 2]
    assert cam.rotation[:, 2] == pytest.approx(mj_forward_axis, abs=1e-9)


def test_renders_are_deterministic_and_lighting_scales_brightness() -> None:
    card = load_card("C1")
    base = no_variation(card)
    dim = Plant(card, dataclasses.replace(base, light_gain=0.7))
    bright = Plant(card, dataclasses.replace(base, light_gain=1.3))
    a, b = dim.render(), dim.render()
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    twin = Plant(card, dataclasses.replace(base, light_gain=0.7))  # a second plant, same draw
    assert np.array_equal(twin.crops(), dim.crops())
    assert bright.render()[0].mean() > 1.1 * a[0].mean()


def test_show_writes_a_picture(tmp_path: Path) -> None:
    out = tmp_path / "scene.png"
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    cmd = [sys.executable, "-m", "plant.cli", "show", "--card", "LED", "--out", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    picture = cv2.imread(str(out))
    assert picture is not None and picture.shape[1] >= 512 and picture.shape[0] > 480 + 256
    bad = subprocess.run(
        [*cmd[:-1], str(tmp_path / "scene.jpg")], capture_output=True, text=True, env=env
    )
    assert bad.returncode == 2
    assert "Traceback" not in bad.stderr and bad.stderr.startswith("vsplant show: error:")
    assert not (tmp_path / "scene.jpg").exists()
    unknown = subprocess.run(
        [*cmd[:5], "NOPE", "--out", str(out)], capture_output=True, text=True, env=env
    )
    assert unknown.returncode == 2 and "unknown card" in unknown.stderr
