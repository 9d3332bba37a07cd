"""The turning eye-in-hand plant: the TCP holds and reaches commanded orientations within the
card's limits, and the default plant is left as it was."""

from __future__ import annotations

import itertools
import math

import mujoco
import numpy as np
import pytest

from plant.cell.rotation import AngularLimits, PoseTracker, turn_time
from plant.errors import ModelBuildError, SimulationError
from plant.sim.conditions import parse_world
from plant.sim.eye_in_hand import reference_tcp
from plant.sim.eye_plant import EyePlant, euler_xyz, rotation_xyz
from plant.sim.mjcf import build_mjcf
from plant.sim.physics import Plant, approach_position
from vsdata.cards import load_card
from vsdata.pose import rotation_from_thetau, thetau_from_rotation

CONTROL = 0.004


@pytest.fixture(scope="module")
def plant() -> EyePlant:
    return EyePlant(load_card("LED"))


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(thetau_from_rotation(b @ a.T)))


def test_default_plant_has_no_rotational_dofs() -> None:
    card = load_card("LED")
    default = Plant(card)
    assert (default.model.nq, default.model.nv, default.model.nu) == (3, 3, 3)
    assert default.mjcf == build_mjcf(card)
    assert "tcp_jr" not in default.mjcf and 'type="hinge"' not in default.mjcf
    joints = [default.model.joint(j).name for j in range(default.model.njnt)]
    assert joints == ["tcp_jx", "tcp_jy", "tcp_jz"]


def test_turning_plant_grows_three_hinges_after_the_slides(plant: EyePlant) -> None:
    m = plant.model
    assert (m.nq, m.nv, m.nu) == (6, 6, 6)
    names = [m.joint(j).name for j in range(m.njnt)]
    assert names == ["tcp_jx", "tcp_jy", "tcp_jz", "tcp_jrx", "tcp_jry", "tcp_jrz"]
    assert [m.actuator(a).name for a in range(m.nu)][3:] == ["tcp_rx", "tcp_ry", "tcp_rz"]
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "eye") >= 0


def test_euler_angles_round_trip_and_match_the_hinges(plant: EyePlant) -> None:
    q = np.array([0.1, -0.2, 0.3])
    R = rotation_xyz(q)
    assert np.allclose(euler_xyz(R), q)
    plant.place_pose(reference_tcp(plant.card), R)
    assert np.allclose(plant.tcp_rotation, R, atol=1e-12)  # MuJoCo composes Rx Ry Rz
    assert np.allclose(plant.target_rotation, R)


def test_rotation_turns_about_the_tcp_point_and_holds(plant: EyePlant) -> None:
    p = reference_tcp(plant.card)
    R = rotation_from_thetau(np.radians([2.0, -1.0, 10.0]))
    plant.place_pose(p, R)
    plant.step(500)
    assert np.allclose(plant.tcp_position, p, atol=1e-12)
    assert _angle(plant.tcp_rotation, R) < 1e-9
    assert np.allclose(plant.camera_pose(), plant.tcp_pose @ plant.hand_eye)
    cam = plant.eye_camera()
    assert np.allclose(plant.camera_pose()[:3, :3], cam.rotation, atol=1e-9)
    assert np.allclose(plant.camera_pose()[:3, 3], cam.position, atol=1e-9)


def test_commanded_orientation_is_reached_within_the_angular_limits(plant: EyePlant) -> None:
    card = plant.card
    plant.reset()
    p0, R0 = plant.tcp_position, plant.tcp_rotation
    p1 = p0 + np.array([0.002, -0.001, 0.003])
    R1 = rotation_from_thetau(np.radians([3.0, 0.0, -15.0]))
    tracker = PoseTracker.from_card(card, p0, R0)
    tracker.aim(p1, R1)
    rotations = [plant.tcp_rotation]
    while not tracker.arrived:
        plant.set_pose_target(*tracker.advance(CONTROL))
        plant.step(round(CONTROL / plant.timestep))
        rotations.append(plant.tcp_rotation)
        assert plant.time < 5.0
    elapsed = plant.time
    assert elapsed == pytest.approx(turn_time(R0, R1, AngularLimits.from_card(card)), abs=0.02)
    plant.step(50)  # the actuators settle (time constant 2 ms)
    speeds = [_angle(a, b) / CONTROL for a, b in itertools.pairwise(rotations)]
    assert max(speeds) <= card.robot.max_angular_speed * 1.01
    assert _angle(plant.tcp_rotation, R1) < math.radians(1e-4)
    assert np.allclose(plant.tcp_position, p1, atol=1e-7)


def test_set_target_keeps_the_rotation_target(plant: EyePlant) -> None:
    R = rotation_xyz([0.0, 0.0, 0.05])
    plant.place_pose(reference_tcp(plant.card), R)
    plant.set_target(reference_tcp(plant.card) + 1e-4)
    assert np.allclose(plant.target_rotation, R)


def test_eye_view_is_the_dataset_resolution(plant: EyePlant) -> None:
    plant.reset()
    view = plant.eye_view()
    r = plant.card.eye_in_hand.resolution  # type: ignore[union-attr]
    assert view.shape == (r, r, 3) and view.dtype == np.uint8 and view.std() > 5


def test_bad_input_is_refused(plant: EyePlant) -> None:
    with pytest.raises(SimulationError, match=r"TCP rotation target: .*proper rotation"):
        plant.set_pose_target(reference_tcp(plant.card), np.diag([1.0, -1.0, 1.0]))
    with pytest.raises(SimulationError, match="singularity"):
        plant.set_pose_target(reference_tcp(plant.card), rotation_xyz([0.0, math.pi / 2, 0.0]))
    with pytest.raises(ModelBuildError, match="no \\[eye_in_hand\\] section"):
        EyePlant(load_card("PH"))


def _views(plant: EyePlant, n: int) -> tuple[list[np.ndarray], list[float]]:
    """``n`` captures of the eye-in-hand camera at slightly different poses."""
    images, covered = [], []
    for k in range(n):
        plant.place_pose(plant.start_position + np.array([2e-4 * k, 0.0, 0.0]), np.eye(3))
        images.append(plant.render_eye())
        covered.append(plant.eye_occlusion)
    return images, covered


def test_eye_view_changes_per_capture_under_lights_and_occluders() -> None:
    card = load_card("LED")
    clean = EyePlant(card, seed=5, world=parse_world("none"))
    plain, _ = _views(clean, 1)
    lit = EyePlant(card, seed=5, world=parse_world("lights"))
    lit_images, lit_covered = _views(lit, 8)
    # the lamps and the dimming change the view from capture to capture, and only some
    assert len({int(img.mean()) for img in lit_images}) > 1
    assert min(img.mean() for img in lit_images) < plain[0].mean() - 5
    assert lit_covered == [0.0] * 8
    occluded = EyePlant(card, seed=5, world=parse_world("occluders"))
    images, covered = _views(occluded, 16)
    share = card.conditions.occluders  # the card's maximum fraction of the view
    assert 0 < sum(c > 0 for c in covered) < 16
    assert max(covered) <= share + 0.05
    assert all(
        not np.array_equal(img, plain[0]) for img, c in zip(images, covered, strict=True) if c > 0
    )
    # the same seed draws the same captures
    again, again_covered = _views(EyePlant(card, seed=5, world=parse_world("occluders")), 16)
    assert again_covered == covered
    assert all(np.array_equal(a, b) for a, b in zip(images, again, strict=True))


def test_the_fixed_cameras_neither_see_nor_count_the_eye_views_occluder() -> None:
    """At the in-plane stage (the TCP at the approach height over the hole) the eye view's
    occluder, hung in the frame of ``r0``, lies across the fixed cameras' lines of sight: it
    is rendered by the eye camera alone, so their covered fractions keep within the card's
    share (they reached 1.0 when every camera rendered it)."""
    card = load_card("LED")
    plant = EyePlant(card, seed=3, world=parse_world("all"))
    approach = approach_position(card)
    fixed = []
    for k in range(40):
        plant.place_pose(approach + np.array([1e-4 * k, 0.0, 0.0]), np.eye(3))
        fixed.append(float(plant.occlusion.max()))
    assert sum(c > 0 for c in fixed) > 5  # the fixed cameras' own occluders came and went
    assert max(fixed) <= card.conditions.occluders + 0.05, max(fixed)
