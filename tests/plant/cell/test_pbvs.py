"""PBVS (Eq. 8, ViSP's convention) on exact pose feedback from a kinematic integration.

The camera starts at ``c0Tc`` and the target is ``c0Tc*``; each tick the servo gets the
true ``c0Tc`` (as the estimate and as the robot's kinematics) and the camera moves by
the se(3) exponential of the screw over the period.  With limits that never bind, both
errors fall as ``exp(−λ t)`` and the camera's centre moves on a straight line in ``c*``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant.cell.controllers.pbvs import (
    ABORTED,
    CONVERGED,
    PbvsLimits,
    PbvsSettings,
    PoseServo,
    pbvs_twist,
)
from plant.errors import ControllerError
from vsdata.cards import load_card
from vsdata.pose import exp_twist, homogeneous, inverse, pose_from_vector, pose_vector

WIDE = PbvsLimits(10.0, 1e3, 10.0, 1e3)
START = pose_from_vector([0.008, -0.006, 0.004, math.radians(6), math.radians(-4), 0.2])
GOAL = pose_from_vector([-0.002, 0.001, 0.0, 0.0, math.radians(2), -0.05])


def _run(servo: PoseServo, start: np.ndarray, steps: int, estimate=None):  # type: ignore[no-untyped-def]
    pose = start.copy()
    trace = [pose]
    results = []
    for k in range(steps):
        est = pose if estimate is None else estimate(k, pose)
        out = servo.step(est, pose)
        results.append(out)
        if out.done:
            break
        pose = pose @ exp_twist(out.v, out.w, servo.settings.period)
        trace.append(pose)
    return trace, results


def test_twist_hand_case() -> None:
    # c*Tc: 90 deg about z and 1 cm along x of c*; v = -λ Rᵀ t = -λ (0, -0.01, 0)
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    v, w = pbvs_twist(homogeneous(R, [0.01, 0.0, 0.0]), 2.0)
    np.testing.assert_allclose(v, [0.0, 0.02, 0.0], atol=1e-12)
    np.testing.assert_allclose(w, [0.0, 0.0, -math.pi], atol=1e-12)


def test_exponential_convergence_on_a_straight_line() -> None:
    gain, period = 1.5, 0.01
    servo = PoseServo(GOAL, WIDE, PbvsSettings(gain=gain, period=period, max_steps=2000))
    trace, results = _run(servo, START, 2000)
    assert results[-1].status == CONVERGED
    e0 = pose_vector(inverse(GOAL) @ START)
    for k in (50, 100, 200, 300):
        e = pose_vector(inverse(GOAL) @ trace[k])
        # each tick scales θu by exactly 1 - λ dt (same axis), c*tc by it up to the screw's
        # curvature; and that is exp(-λ t) to within the Euler step
        step = (1.0 - gain * period) ** k
        np.testing.assert_allclose(e[3:], e0[3:] * step, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(e[:3], e0[:3] * step, rtol=5e-3, atol=1e-9)
        np.testing.assert_allclose(e, e0 * math.exp(-gain * period * k), rtol=0.05)
        # the translation stays parallel to its start in c* (a straight line)
        cos = e[:3] @ e0[:3] / (np.linalg.norm(e[:3]) * np.linalg.norm(e0[:3]))
        assert cos > 1 - 1e-5
    final = pose_vector(inverse(GOAL) @ trace[-1])
    assert np.linalg.norm(final[:3]) < servo.settings.stop_translation
    assert np.linalg.norm(final[3:]) < servo.settings.stop_rotation


def test_card_limits_clamp_every_step() -> None:
    card = load_card("LED")
    limits = PbvsLimits.from_card(card)
    assert limits.max_angular_speed == pytest.approx(math.radians(30))
    lever = np.array([0.0, -0.08, 0.1])  # the TCP in the camera frame
    settings = PbvsSettings(gain=4.0, period=0.02, max_steps=3000)
    far = pose_from_vector([0.03, 0.02, 0.01, 0.2, -0.1, 0.5])
    servo = PoseServo(np.eye(4), limits, settings, hand_eye=homogeneous(np.eye(3), lever))
    _, results = _run(servo, far, 3000)
    assert results[-1].status == CONVERGED
    assert any(r.clamped for r in results)
    prev_v, prev_w = np.zeros(3), np.zeros(3)
    for r in results[:-1]:
        assert np.linalg.norm(r.v + np.cross(r.w, lever)) <= limits.max_speed * (1 + 1e-9)
        assert np.linalg.norm(r.w) <= limits.max_angular_speed * (1 + 1e-9)
        dv = (r.v - prev_v) + np.cross(r.w - prev_w, lever)
        assert np.linalg.norm(dv) <= limits.max_acceleration * settings.period * (1 + 1e-9)
        dw = np.linalg.norm(r.w - prev_w)
        assert dw <= limits.max_angular_acceleration * settings.period * (1 + 1e-9)
        prev_v, prev_w = r.v, r.w


def test_workspace_bound_aborts_before_leaving() -> None:
    settings = PbvsSettings(workspace_radius=0.012, period=0.05)
    # the goal lies outside the workspace: the servo heads there and stops at the border
    goal = pose_from_vector([0.02, 0.0, 0.0, 0.0, 0.0, 0.0])
    servo = PoseServo(goal, WIDE, settings)
    trace, results = _run(servo, np.eye(4), 200)
    assert results[-1].status == ABORTED and "workspace" in (results[-1].reason or "")
    assert all(np.linalg.norm(T[:3, 3]) <= 0.012 for T in trace)


def test_estimate_out_of_the_training_distribution_aborts() -> None:
    sigma = (0.01, 0.01, 0.01, math.radians(10), math.radians(10), math.radians(20))
    servo = PoseServo(np.eye(4), WIDE, PbvsSettings(sigma=sigma, ood_sigmas=4.0))
    bad = pose_from_vector([0.0, 0.045, 0.0, 0.0, 0.0, 0.0])
    for _ in range(servo.settings.outlier_retries):  # rejected while the robot holds
        held = servo.step(bad, np.eye(4))
        assert held.status == "running" and "ty at +4.5 sigma" in (held.reason or "")
    out = servo.step(bad, np.eye(4))
    assert out.status == ABORTED and "ty at +4.5 sigma" in (out.reason or "")
    assert not np.any(out.v) and not np.any(out.w)
    with pytest.raises(ControllerError, match="stopped"):
        servo.step(np.eye(4), np.eye(4))
    with pytest.raises(ControllerError, match="desired pose"):
        PoseServo(bad, WIDE, PbvsSettings(sigma=sigma, ood_sigmas=4.0))


def test_an_estimate_that_jumps_away_from_the_robot_aborts() -> None:
    servo = PoseServo(np.eye(4), WIDE, PbvsSettings(period=0.05))
    blob = pose_from_vector([0.03, 0.0, 0.0, 0.0, 0.0, 0.0])

    def estimate(k: int, pose: np.ndarray) -> np.ndarray:
        return pose if k < 5 else pose @ blob  # a light blob: 30 mm off from tick 5

    _, results = _run(servo, START, 100, estimate)
    assert results[-1].status == ABORTED and "jumped" in (results[-1].reason or "")
    # ticks 5 and 6 are rejected (the robot holds), tick 7 aborts: the blob stays
    retries = servo.settings.outlier_retries
    assert retries == 2 and len(results) == 6 + retries
    for held in results[5:-1]:
        assert held.status == "running" and (held.reason or "").startswith("rejected: ")
        assert not np.any(held.v) and not np.any(held.w)


def test_an_outlier_that_passes_is_ridden_out_and_one_that_stays_is_not() -> None:
    blob = pose_from_vector([0.03, 0.0, 0.0, 0.0, 0.0, math.radians(20)])

    def passing(k: int, pose: np.ndarray) -> np.ndarray:
        return pose @ blob if k in (4, 5, 9) else pose  # an occluder in three captures

    servo = PoseServo(GOAL, WIDE, PbvsSettings(period=0.05, gain=2.0, max_steps=400))
    trace, results = _run(servo, START, 400, passing)
    assert results[-1].status == CONVERGED
    assert [k for k, r in enumerate(results) if r.reason] == [4, 5, 9]
    assert np.array_equal(trace[4], trace[5]) and np.array_equal(trace[5], trace[6])  # held
    strict = PoseServo(GOAL, WIDE, PbvsSettings(period=0.05, gain=2.0, outlier_retries=0))
    _, results = _run(strict, START, 400, passing)
    assert results[-1].status == ABORTED and len(results) == 5  # today's rule: at once
    with pytest.raises(ControllerError, match="outlier_retries"):
        PbvsSettings(outlier_retries=-1)


def test_a_slowly_drifting_estimate_diverges() -> None:
    settings = PbvsSettings(period=0.05, divergence_steps=5)
    servo = PoseServo(np.eye(4), WIDE, settings)

    def estimate(k: int, pose: np.ndarray) -> np.ndarray:
        # the estimate drifts away 2 mm per tick, less than the jump bound
        return pose @ pose_from_vector([0.002 * k, 0.0, 0.0, 0.0, 0.0, 0.0])

    _, results = _run(servo, START, 400, estimate)
    assert results[-1].status == ABORTED and "diverges" in (results[-1].reason or "")


def test_nan_estimate_aborts_and_bad_settings_refused() -> None:
    servo = PoseServo(np.eye(4), WIDE)
    nan = np.eye(4)
    nan[0, 3] = math.nan
    out = servo.step(nan, np.eye(4))
    assert out.status == ABORTED and "NaN" in (out.reason or "")
    with pytest.raises(ControllerError):
        PbvsSettings(gain=0.0)
    with pytest.raises(ControllerError):
        PbvsLimits(0.05, 0.5, -1.0, 1.0)


def test_fusing_captures_through_the_kinematics_steers_past_noisy_estimates() -> None:
    offset = pose_from_vector([0.003, -0.002, 0.001, 0.0, 0.0, 0.02])  # the board's shift
    outcomes = {}
    for fuse in (1, 8):
        noise = np.random.default_rng(2).normal(0.0, 1.0, (400, 6)) * np.r_[[6e-4] * 3, [1e-3] * 3]

        def noisy(k: int, pose: np.ndarray, noise: np.ndarray = noise) -> np.ndarray:
            return offset @ pose @ pose_from_vector(noise[k])  # ~1 mm of noise per capture

        servo = PoseServo(np.eye(4), WIDE, PbvsSettings(period=0.05, gain=2.0, fuse=fuse))
        trace, results = _run(servo, START, 400, noisy)
        true_error = float(np.linalg.norm((offset @ trace[-1])[:3, 3]))
        outcomes[fuse] = (results[-1].status, results[-1].reason or "", true_error)
    # one capture at a time, the noise near the goal looks like a diverging error
    assert outcomes[1][0] == ABORTED and "diverges" in outcomes[1][1]
    assert outcomes[8][0] == CONVERGED and outcomes[8][2] < 0.5e-3
    with pytest.raises(ControllerError, match="fuse"):
        PbvsSettings(fuse=0)
