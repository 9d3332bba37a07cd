"""The motion primitive and the simulated clock: limits respected, durations exact."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant.cell.clock import CATEGORIES, SimClock, TimeBreakdown
from plant.cell.motion import Brake, Hold, MotionLimits, MotionProfile, Move, move_time
from plant.errors import ControllerError

LIMITS = MotionLimits(max_speed=0.05, max_acceleration=0.5)


def test_trapezoid_duration_matches_closed_form() -> None:
    # 10 mm at 50 mm/s, 500 mm/s^2: 0.1 s ramps covering 2.5 mm each, 5 mm cruise at 0.1 s.
    profile = MotionProfile(0.010, LIMITS)
    assert profile.peak_speed == pytest.approx(0.05)
    assert profile.duration == pytest.approx(0.3)
    assert profile.distance_at(profile.duration) == pytest.approx(0.010)
    assert profile.distance_at(0.15) == pytest.approx(0.005)


def test_short_move_is_triangular() -> None:
    profile = MotionProfile(0.0015, LIMITS)
    assert profile.peak_speed == pytest.approx(math.sqrt(0.0015 * 0.5))
    assert profile.duration == pytest.approx(2 * math.sqrt(0.0015 / 0.5))
    assert profile.peak_speed < LIMITS.max_speed


@pytest.mark.parametrize("distance", [0.0, 1e-6, 0.0015, 0.0025, 0.02])
def test_move_respects_limits_and_ends_at_rest(distance: float) -> None:
    start = np.array([0.01, -0.02, 0.03])
    direction = np.array([1.0, 2.0, -2.0]) / 3.0
    move = Move(start, start + distance * direction, LIMITS)
    dt = 1e-4
    taus = np.arange(0.0, move.duration + 5 * dt, dt)
    pos = np.array([move.position(t) for t in taus])
    vel = np.diff(pos, axis=0) / dt
    acc = np.diff(vel, axis=0) / dt
    assert np.linalg.norm(vel, axis=1).max() <= LIMITS.max_speed * (1 + 1e-9)
    assert np.linalg.norm(acc, axis=1).max() <= LIMITS.max_acceleration * 1.01 + 1e-9
    np.testing.assert_allclose(pos[0], start, atol=1e-15)
    np.testing.assert_allclose(pos[-1], move.end, atol=1e-12)
    assert np.linalg.norm(move.velocity(move.duration)) == 0.0
    # The vectorised profile agrees with the scalar one.
    np.testing.assert_allclose(
        move.profile.sample(taus), [move.profile.distance_at(t) for t in taus], atol=1e-15
    )


def test_brake_stops_within_v_squared_over_2a() -> None:
    v = np.array([0.0, 0.0, -0.01])
    brake = Brake(np.zeros(3), v, LIMITS)
    assert brake.duration == pytest.approx(0.02)
    np.testing.assert_allclose(brake.end, [0, 0, -(0.01**2) / (2 * 0.5)], atol=1e-15)
    np.testing.assert_allclose(brake.velocity(brake.duration), 0.0, atol=1e-15)
    np.testing.assert_allclose(brake.velocity(0.0), v)


def test_hold_and_move_time() -> None:
    hold = Hold(np.ones(3), 0.08)
    assert hold.duration == 0.08
    np.testing.assert_array_equal(hold.position(0.05), np.ones(3))
    assert move_time([0, 0, 0], [0.010, 0, 0], LIMITS) == pytest.approx(0.3)


def test_bad_limits_and_inputs_are_refused() -> None:
    with pytest.raises(ControllerError, match="max_speed"):
        MotionLimits(0.0, 1.0)
    with pytest.raises(ControllerError, match="finite 3-vector"):
        Move(np.zeros(3), np.array([np.nan, 0, 0]), LIMITS)
    with pytest.raises(ControllerError, match="hold time"):
        Hold(np.zeros(3), -1.0)


def test_clock_charges_categories() -> None:
    clock = SimClock()
    clock.charge("motion", 0.5)
    clock.charge("search", 1.25)
    clock.charge("capture", 0.16)
    clock.charge("inference", 0.01)
    br = clock.breakdown()
    assert br == TimeBreakdown(motion=0.5, capture=0.16, inference=0.01, search=1.25)
    assert br.total == pytest.approx(clock.total) == pytest.approx(1.92)
    assert set(br.as_dict()) == {*CATEGORIES, "total"}
    assert (br + br).search == pytest.approx(2.5)
    with pytest.raises(ControllerError, match="unknown time category"):
        clock.charge("coffee", 1.0)
    with pytest.raises(ControllerError, match="cannot charge"):
        clock.charge("motion", -1.0)
