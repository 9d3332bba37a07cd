"""The visual servo controller on synthetic labels (no images needed to test the control law)."""

from __future__ import annotations

import numpy as np
import pytest

from plant.cell.controllers import Command, Observation
from plant.cell.controllers.servo import VisualServo
from plant.cell.motion import MotionLimits
from plant.errors import ControllerError
from vsdata.labels import error_directions, labels_from_error

L = np.array([0.0, 0.0, -1.0])
HOLE = np.array([0.01, -0.02, 0.0])  # contact plane point and true in-plane target
CAMS = np.array([[0.15, -0.15, 0.12], [-0.15, -0.15, 0.12], [0.0, 0.2, 0.12]])
R = 64
SIDE = 8e-3


def _geometry(n_cams: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    U = error_directions(L, HOLE, CAMS[:n_cams])
    z = np.linalg.norm(CAMS[:n_cams] - HOLE, axis=1)
    f = R * z / SIDE
    return U, f, z


def _run(servo: VisualServo, start: np.ndarray, tcp_box: list[np.ndarray]) -> tuple[Command, int]:
    """Drive the controller with an ideal robot (setpoint reached at once) at 1 kHz."""
    servo.reset(start)
    t, crops, captures = 0.0, None, 0
    tcp_box[0] = start.copy()
    for _ in range(100_000):
        command = servo.step(
            Observation(t=t, tcp=tcp_box[0], force=0.0, inserted=False, crops=crops)
        )
        if command.done:
            return command, captures
        tcp_box[0] = command.target
        crops = np.zeros((servo.U.shape[0], R, R, 3), np.uint8) if command.capture else None
        captures += int(command.capture)
        t += 1e-3 + command.compute_time
    raise AssertionError("servo did not finish")


def _make(
    n_cams: int, tcp_box: list[np.ndarray], noise: float = 0.0, seed: int = 0, **kw: object
) -> VisualServo:
    U, f, z = _geometry(n_cams)
    rng = np.random.default_rng(seed)

    def regressor(crops: np.ndarray) -> np.ndarray:
        e = HOLE - tcp_box[0]
        e = e - (e @ L) * L
        y = labels_from_error(e, U, f, z, R)
        return y * (1 + noise * rng.standard_normal(y.shape))

    return VisualServo(
        regressor,
        U,
        f,
        z,
        R,
        L,
        HOLE,
        MotionLimits(0.05, 0.5),
        inference_time=0.01,
        **kw,  # type: ignore[arg-type]
    )


@pytest.mark.parametrize("n_cams", [2, 3])
def test_exact_labels_converge_in_one_iteration(n_cams: int) -> None:
    box = [np.zeros(3)]
    servo = _make(n_cams, box, n_iters=3)
    start = HOLE + np.array([0.6e-3, -0.4e-3, 0.0]) - L * 1.5e-3
    command, captures = _run(servo, start, box)
    result = servo.result
    assert result is not None and result.iterations == 3 and captures == 3
    assert np.linalg.norm(result.corrections[0] - np.array([-0.6e-3, 0.4e-3, 0.0])) < 1e-12
    assert np.linalg.norm(result.corrections[1]) < 1e-12  # nothing left after the first move
    final = result.servoed_position
    assert np.linalg.norm((final - HOLE)[:2]) < 1e-12
    assert final[2] == pytest.approx(HOLE[2] + 0.5e-3)  # held at the servo height above the plane
    assert command.info["servoed_position"] == pytest.approx(final.tolist())


def test_stop_threshold_ends_early() -> None:
    box = [np.zeros(3)]
    servo = _make(2, box, n_iters=5, stop_threshold=1e-6)
    _run(servo, HOLE + np.array([0.3e-3, 0.3e-3, 0.0]), box)
    assert servo.result is not None and servo.result.iterations == 2


def test_noisy_labels_residual_shrinks_each_iteration() -> None:
    residuals = np.zeros((40, 3))
    for seed in range(40):
        box = [np.zeros(3)]
        servo = _make(2, box, noise=0.2, seed=seed, n_iters=3)
        rng = np.random.default_rng(100 + seed)
        angle = rng.uniform(0, 2 * np.pi)
        start = HOLE + 1e-3 * np.array([np.cos(angle), np.sin(angle), 0.0])
        _run(servo, start, box)
        assert servo.result is not None
        position = start.copy()
        for i, e in enumerate(servo.result.corrections):
            position = position + e
            residuals[seed, i] = np.linalg.norm((HOLE - position)[:2])
    mean = residuals.mean(axis=0)
    assert mean[0] < 0.3e-3  # from 1 mm: relative noise 20 % leaves ~0.2 mm
    assert mean[1] < mean[0] * 0.5 and mean[2] < mean[1] * 0.6


def test_bad_configuration_is_refused() -> None:
    U, f, z = _geometry(2)
    limits = MotionLimits(0.05, 0.5)
    with pytest.raises(ControllerError, match="parallel"):
        VisualServo(lambda c: np.zeros(2), np.stack([U[0], U[0]]), f, z, R, L, HOLE, limits)
    with pytest.raises(ControllerError, match="cams >= 2"):
        VisualServo(lambda c: np.zeros(1), U[:1], f[:1], z[:1], R, L, HOLE, limits)
    with pytest.raises(ControllerError, match="n_iters"):
        VisualServo(lambda c: np.zeros(2), U, f, z, R, L, HOLE, limits, n_iters=0)
    servo = VisualServo(lambda c: np.array([np.nan, 0.0]), U, f, z, R, L, HOLE, limits)
    box = [np.zeros(3)]
    with pytest.raises(ControllerError, match="finite y per camera"):
        _run(servo, HOLE.copy(), box)
