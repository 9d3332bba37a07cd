"""The rotation motion primitive: turns within the angular limits, on time, onto the target."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from plant.cell.motion import MotionLimits
from plant.cell.rotation import (
    AngularLimits,
    PoseTracker,
    RotationTracker,
    rotation_between,
    turn_time,
)
from plant.errors import ControllerError
from vsdata.cards import load_card
from vsdata.pose import rotation_from_thetau, thetau_from_rotation

LIMITS = AngularLimits(max_speed=math.radians(30.0), max_acceleration=math.radians(300.0))
DT = 0.004


def _run(tracker: RotationTracker, seconds: float) -> list[np.ndarray]:
    out = [tracker.rotation]
    for _ in range(round(seconds / DT)):
        out.append(tracker.advance(DT))
    return out


def _speeds(rotations: list[np.ndarray]) -> np.ndarray:
    return np.array(
        [
            np.linalg.norm(thetau_from_rotation(b @ a.T)) / DT
            for a, b in itertools.pairwise(rotations)
        ]
    )


def test_card_limits_default_when_absent() -> None:
    limits = AngularLimits.from_card(load_card("LED"))  # LED's [robot] leaves them out
    assert limits.max_speed == pytest.approx(math.radians(30.0))
    assert limits.max_acceleration == pytest.approx(math.radians(300.0))


def test_turn_time_is_the_trapezoid_over_the_angle() -> None:
    # 20 deg at 30 deg/s, 300 deg/s^2: 0.1 s ramps of 1.5 deg each, 17 deg cruise in 0.567 s
    end = rotation_from_thetau(np.radians([0.0, 0.0, 20.0]))
    assert turn_time(np.eye(3), end, LIMITS) == pytest.approx(0.2 + 17.0 / 30.0)


def test_tracker_turns_onto_a_fixed_target_within_the_limits_and_on_time() -> None:
    axis = np.array([1.0, -2.0, 2.0]) / 3.0
    start = rotation_from_thetau(np.radians(5.0) * np.array([0.0, 1.0, 0.0]))
    target = rotation_from_thetau(np.radians(25.0) * axis) @ start
    tracker = RotationTracker(start, LIMITS)
    tracker.aim(target)
    rotations = _run(tracker, turn_time(start, target, LIMITS) + 0.05)
    assert tracker.arrived
    assert np.array_equal(rotations[-1], target)
    speeds = _speeds(rotations)
    assert speeds.max() <= LIMITS.max_speed * (1 + 1e-9)
    landed = next(k for k, s in enumerate(speeds) if s == 0 and k > 0)
    # |Δω| per tick within a dt (the two landing ticks brake within 2 a dt)
    accel = np.abs(np.diff(speeds[: landed + 1])) / DT
    assert accel[:-2].max() <= LIMITS.max_acceleration * (1 + 1e-6)
    assert accel[-2:].max() <= 2 * LIMITS.max_acceleration * (1 + 1e-6)
    # the turn lies on the geodesic: every step about the same world axis
    steps = [thetau_from_rotation(b @ a.T) for a, b in itertools.pairwise(rotations)]
    moving = [s / np.linalg.norm(s) for s in steps if np.linalg.norm(s) > 1e-12]
    assert min(float(m @ axis) for m in moving) > 1 - 1e-9
    assert landed * DT == pytest.approx(turn_time(start, target, LIMITS), abs=2 * DT)


def test_tracker_follows_a_changing_target_without_jumps() -> None:
    tracker = RotationTracker(np.eye(3), LIMITS)
    tracker.aim(rotation_from_thetau(np.radians([0.0, 0.0, 30.0])))
    rotations = _run(tracker, 0.3)
    tracker.aim(rotation_from_thetau(np.radians([10.0, 0.0, -10.0])))
    rotations += _run(tracker, 3.0)[1:]
    assert tracker.arrived
    assert _speeds(rotations).max() <= LIMITS.max_speed * (1 + 1e-9)
    assert np.allclose(rotation_between(rotations[-1], tracker.target), 0.0)


def test_pose_tracker_moves_and_turns_within_both_limits() -> None:
    card = load_card("LED")
    tracker = PoseTracker.from_card(card, np.zeros(3), np.eye(3))
    p1 = np.array([0.004, -0.003, 0.002])
    R1 = rotation_from_thetau(np.radians([0.0, 0.0, 8.0]))
    tracker.aim(p1, R1)
    positions, rotations = [tracker.position], [tracker.rotation]
    while not tracker.arrived:
        p, R = tracker.advance(DT)
        positions.append(p)
        rotations.append(R)
        assert len(positions) < 1000
    v = np.linalg.norm(np.diff(np.array(positions), axis=0), axis=1) / DT
    assert v.max() <= card.robot.max_speed * (1 + 1e-9)
    assert _speeds(rotations).max() <= card.robot.max_angular_speed * (1 + 1e-9)
    assert np.array_equal(tracker.position, p1) and np.array_equal(tracker.rotation, R1)


def test_bad_input_is_refused() -> None:
    with pytest.raises(ControllerError, match="max_speed must be positive"):
        AngularLimits(0.0, 1.0)
    with pytest.raises(ControllerError, match="not a proper rotation"):
        RotationTracker(np.diag([1.0, 1.0, -1.0]), LIMITS)
    tracker = RotationTracker(np.eye(3), LIMITS)
    with pytest.raises(ControllerError, match="target: expected shape"):
        tracker.aim(np.eye(4))
    with pytest.raises(ControllerError, match="tracker step must be >= 0 s"):
        tracker.advance(-1.0)
    with pytest.raises(ControllerError, match="must be positive"):
        PoseTracker(np.zeros(3), np.eye(3), MotionLimits(0.05, 0.5), AngularLimits(1.0, -1.0))
