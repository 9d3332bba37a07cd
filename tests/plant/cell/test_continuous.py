"""Continuous servoing: the online setpoint tracker, the continuous servo on synthetic labels
(latency compensation, convergence, the time budget), captures while moving on the plant
(motion blur, mid-exposure time) and the experiment's ``continuous`` stage."""

from __future__ import annotations

import numpy as np
import pytest

from plant import Plant
from plant.cell.controllers import Command, Observation
from plant.cell.controllers.continuous import ContinuousServo
from plant.cell.loop import run_controller
from plant.cell.motion import MotionLimits, Move, Tracker
from plant.errors import ControllerError, ExperimentError
from plant.sim.variation import no_variation
from plant.workflows.experiment._arms import POSITIONING_STAGES, Arm
from vsdata.cards import load_card
from vsdata.labels import error_directions, labels_from_error

L = np.array([0.0, 0.0, -1.0])
HOLE = np.array([0.3e-3, -0.2e-3, 0.0])  # contact plane point; the true target in the plane
CAMS = np.array([[0.15, -0.15, 0.12], [-0.15, -0.15, 0.12]])
R = 64
SIDE = 8e-3
LIMITS = MotionLimits(0.05, 0.5)


def _geometry() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    U = error_directions(L, HOLE, CAMS)
    z = np.linalg.norm(CAMS - HOLE, axis=1)
    return U, f_of(z), z


def f_of(z: np.ndarray) -> np.ndarray:
    return R * z / SIDE


# --- the tracker -----------------------------------------------------------------------


@pytest.mark.parametrize("distance", [1e-3, 0.1e-3, 5e-3])
def test_tracker_stops_on_its_target_within_the_limits(distance: float) -> None:
    tracker = Tracker(np.zeros(3), LIMITS)
    goal = np.array([distance, 0.0, 0.0])
    tracker.aim(goal)
    xs, t, dt = [0.0], 0.0, 0.005
    while not tracker.arrived:
        xs.append(float(tracker.advance(dt)[0]))
        t += dt
        assert t < 1.0
    assert max(xs) <= distance + 1e-15  # no overshoot
    v = np.diff(xs) / dt
    assert v.max() <= LIMITS.max_speed + 1e-12
    # about the time-optimal rest-to-rest move (sampled at the tick)
    assert t <= Move(np.zeros(3), goal, LIMITS).duration + 2 * dt


def test_tracker_follows_a_target_changed_while_moving() -> None:
    tracker = Tracker(np.zeros(3), LIMITS)
    tracker.aim([1e-3, 0.0, 0.0])
    for _ in range(10):
        tracker.advance(0.005)
    assert tracker.velocity[0] > 0
    tracker.aim([0.0, 1e-3, 0.0])
    points = [tracker.position.copy()]
    for _ in range(200):
        points.append(tracker.advance(0.005))
    assert tracker.arrived
    np.testing.assert_array_equal(tracker.position, [0.0, 1e-3, 0.0])
    accel = np.linalg.norm(np.diff(points, n=2, axis=0), axis=1) / 0.005**2
    moving = accel[np.flatnonzero(accel)[:-2]]
    assert moving.max() <= LIMITS.max_acceleration * 1.001  # the arrival's two ticks aside
    assert accel.max() <= 2 * LIMITS.max_acceleration  # which brake within 2 a
    with pytest.raises(ControllerError):
        tracker.advance(-1.0)


# --- the controller on synthetic labels ---------------------------------------------------


def _servo(regressor: object, **kw: object) -> ContinuousServo:
    U, f, z = _geometry()
    return ContinuousServo(
        regressor,  # type: ignore[arg-type]
        U,
        f,
        z,
        R,
        L,
        HOLE,
        LIMITS,
        inference_time=0.004,
        **kw,  # type: ignore[arg-type]
    )


def _drive(
    exposure: float, tell_time: bool, noise: float = 0.0, **kw: object
) -> tuple[Command, list[float]]:
    """An ideal robot (the TCP at its setpoint) ticking at 5 ms; a moving capture returns
    its crops ``exposure`` later, labelled with the error at mid-exposure."""
    U, f, z = _geometry()
    rng = np.random.default_rng(0)
    seen: list[np.ndarray] = []

    def regressor(crops: np.ndarray) -> np.ndarray:
        e = HOLE - seen[-1]
        e = e - (e @ L) * L
        return labels_from_error(e, U, f, z, R) + noise * rng.standard_normal(2)

    servo = _servo(regressor, **kw)
    start = np.array([-0.6e-3, 0.5e-3, 1.0e-3])
    servo.reset(start)
    t, dt, tcp = 0.0, 0.005, start.copy()
    log: list[tuple[float, np.ndarray]] = []
    exposing: float | None = None
    crops, t_mid = None, None
    while t < 2.0:
        log.append((t, tcp.copy()))
        command = servo.step(
            Observation(
                t=t,
                tcp=tcp,
                force=0.0,
                inserted=False,
                crops=crops,
                capture_time=t_mid if tell_time else None,
            )
        )
        crops, t_mid = None, None
        if command.done:
            return command, [x for x, _ in log]
        if command.capture:
            assert command.moving and exposing is None
            exposing = t
        tcp = command.target.copy()
        t += dt
        if exposing is not None and t >= exposing + exposure - 1e-12:
            mid = exposing + exposure / 2
            times = [x for x, _ in log] + [t]
            points = [p for _, p in log] + [tcp]
            seen.append(np.array([np.interp(mid, times, [p[k] for p in points]) for k in range(3)]))
            crops, t_mid, exposing = np.zeros((2, R, R, 3), np.uint8), mid, None
    raise AssertionError("the servo did not finish")


def test_estimates_apply_to_the_pose_at_mid_exposure() -> None:
    done, _ = _drive(0.02, tell_time=True)
    end = np.asarray(done.info["servoed_position"])
    assert np.linalg.norm((end - HOLE)[:2]) < 1e-6
    assert end[2] == pytest.approx(0.5e-3)  # the default end height: the servo height
    assert done.info["converged"]
    # the same run with the capture's time unknown: the error is applied to the pose when
    # the crops came, after the robot had moved on
    late, _ = _drive(0.02, tell_time=False)
    assert np.linalg.norm((np.asarray(late.info["servoed_position"]) - HOLE)[:2]) > 10e-6


def test_noisy_estimates_are_averaged_and_the_budget_ends_the_run() -> None:
    done, ticks = _drive(0.015, tell_time=True, noise=2e-3, max_captures=50, stop_threshold=0.0)
    assert len(done.info["corrections"]) >= 3
    assert done.info["averaged"] >= 2
    assert not done.info["converged"]
    assert ticks[-1] <= 0.4 + 0.2  # the default budget, then it comes to rest on the target


def test_bad_settings_are_refused() -> None:
    for kw in (
        {"end_height": 0.0},
        {"end_height": 2e-3},
        {"max_captures": 0},
        {"time_budget": -1.0},
        {"close_radius": float("nan")},
    ):
        with pytest.raises(ControllerError):
            _servo(lambda c: np.zeros(2), **kw)
    servo = _servo(lambda c: np.zeros(2))
    with pytest.raises(ControllerError, match="before reset"):
        servo.step(Observation(t=0.0, tcp=np.zeros(3), force=0.0, inserted=False))


# --- captures while moving on the plant ---------------------------------------------------


def test_an_exposure_is_the_mean_of_its_subframes() -> None:
    card = load_card("LED")
    plant = Plant(card, no_variation(card))
    plant.begin_exposure()
    plant.add_subframe()
    a = plant.render()  # the clean world: the same images, no new draws
    plant.place(plant.tcp_position + np.array([0.4e-3, 0.0, 0.0]))
    plant.add_subframe()
    b = plant.render()
    blurred = plant.end_exposure()
    pairs = zip(a, b, strict=True)
    mean = [((x.astype(np.uint32) + y + 1) // 2).astype(np.uint8) for x, y in pairs]
    np.testing.assert_array_equal(blurred, plant.crops_from(mean))
    assert not np.array_equal(blurred, plant.crops())
    with pytest.raises(Exception, match="without"):
        plant.end_exposure()


class _Sweep:
    """Moves in the plane at constant speed, asking for one capture while moving."""

    def __init__(self) -> None:
        self.got: list[tuple[float, float, np.ndarray]] = []

    def reset(self, start: object) -> None:
        self.start = np.asarray(start, dtype=np.float64)
        self.asked: float | None = None

    def step(self, obs: Observation) -> Command:
        if obs.crops is not None:
            assert obs.capture_time is not None
            self.got.append((obs.t, obs.capture_time, obs.crops))
            return Command(obs.tcp, done=True, info={"success": False})
        target = self.start + np.array([0.02 * obs.t, 0.0, 0.0])  # 20 mm/s
        if self.asked is None and obs.t >= 0.02:
            self.asked = obs.t
            return Command(target, capture=True, moving=True)
        return Command(target)


def test_a_capture_while_moving_is_blurred_and_carries_its_mid_exposure_time() -> None:
    card = load_card("LED")
    crops = {}
    for k in (1, 4):
        plant = Plant(card, no_variation(card))
        plant.card = _with_subframes(card, k)
        plant.reset()
        sweep = _Sweep()
        outcome = run_controller(plant, sweep, exposure_time=0.016, control_period=0.004)
        (t_obs, t_mid, c), *_ = sweep.got
        assert sweep.asked is not None
        assert t_mid == pytest.approx(sweep.asked + 0.008)
        assert t_obs >= sweep.asked + 0.016 - 1e-9
        assert outcome.time.capture == 0.0  # nothing held the robot
        crops[k] = c
    assert not np.array_equal(crops[1], crops[4])


def _with_subframes(card: object, k: int) -> object:
    import dataclasses

    return dataclasses.replace(card, cameras=dataclasses.replace(card.cameras, subframes=k))  # type: ignore[type-var,attr-defined]


# --- the experiment's stage ---------------------------------------------------------------


def test_the_continuous_stage_is_registered_beside_the_servo() -> None:
    stage = POSITIONING_STAGES["continuous"]
    assert stage.load is POSITIONING_STAGES["servo"].load
    arm = Arm.parse("continuous: continuous(CARD@deployed) > spiral")
    assert arm.chain == ("continuous", "spiral")
    with pytest.raises(ExperimentError, match="needs a model"):
        Arm.parse("c: continuous > spiral")


def test_the_timing_sentence_states_the_servos_own_settings() -> None:
    servo = _servo(lambda c: np.zeros(2), max_captures=5, stop_threshold=0.03e-3, end_height=4e-4)
    template, fields = POSITIONING_STAGES["continuous"].timing(servo)
    text = template.format(**fields)
    for part in ("0.4 mm above", "5 estimates", "0.03 mm", "4 ms per forward pass", "0.4 s"):
        assert part in text, (part, text)
