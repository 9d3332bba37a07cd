"""The visual servo controller on synthetic labels (no images needed to test the control law),
the chain that hands over to the spiral, and the one loader of a servo's model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from plant.cell.controllers import Command, Observation, SpiralSearch
from plant.cell.controllers.chain import Chain
from plant.cell.controllers.servo import Regressor, ServoGeometry, ServoThenSpiral, VisualServo
from plant.cell.motion import MotionLimits
from plant.cell.servo_model import ServoModel, geometry_from_record, load_servo
from plant.errors import ControllerError, ServoModelError
from vsdata.cards import load_card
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


def _oracle(box: list[np.ndarray], U: np.ndarray, f: np.ndarray, z: np.ndarray) -> Regressor:
    def regressor(crops: np.ndarray) -> np.ndarray:
        e = HOLE - box[0]
        return labels_from_error(e - (e @ L) * L, U, f, z, R)

    return regressor


def test_from_regressor_builds_the_servo_of_a_geometry() -> None:
    U, f, z = _geometry(3)
    geometry = ServoGeometry(U, f, z, R)
    assert geometry.n_cameras == 3
    box = [np.zeros(3)]
    card = load_card("LED")
    servo = VisualServo.from_regressor(
        _oracle(box, U, f, z),
        geometry,
        card,
        l=L,
        contact_plane=HOLE,
        n_iters=2,
        servo_height=0.3e-3,
        inference_time=0.01,
    )
    np.testing.assert_array_equal(servo.U, U)
    assert (servo.r, servo.n_iters, servo.servo_height) == (R, 2, 0.3e-3)
    assert servo.motion == MotionLimits.from_card(card)
    _run(servo, HOLE + np.array([0.5e-3, 0.2e-3, 0.0]) - L * 1.5e-3, box)
    assert servo.result is not None and servo.result.iterations == 2
    final = servo.result.servoed_position
    assert np.linalg.norm((final - HOLE)[:2]) < 1e-12 and final[2] == pytest.approx(0.3e-3)
    limits = MotionLimits(0.02, 0.2)
    slow = VisualServo.from_regressor(
        _oracle(box, U, f, z),
        geometry,
        limits,
        l=L,
        contact_plane=HOLE,
    )
    assert slow.motion == limits and slow.n_iters == 3


def _drive_chain(chain: Chain, start: np.ndarray) -> Command:
    """An ideal robot; the pins go in on the first guarded descent of the search."""
    chain.reset(start)
    t, tcp, crops = 0.0, start.copy(), None
    for _ in range(200_000):
        search = chain.search
        inserted = isinstance(search, SpiralSearch) and search.phase == "guarded"
        command = chain.step(Observation(t=t, tcp=tcp, force=0.0, inserted=inserted, crops=crops))
        if command.done:
            return command
        tcp = command.target
        crops = np.zeros((2, R, R, 3), np.uint8) if command.capture else None
        t += 1e-3 + command.compute_time
    raise AssertionError("the chain did not finish")


def test_servo_then_spiral_hands_over_where_the_servo_ended() -> None:
    U, f, z = _geometry(2)
    box = [np.zeros(3)]
    servo = VisualServo(_oracle(box, U, f, z), U, f, z, R, L, HOLE, MotionLimits(0.05, 0.5))
    made: list[np.ndarray] = []

    def make_spiral(centre: np.ndarray) -> SpiralSearch:
        made.append(centre)
        return SpiralSearch(centre, L, 0.1e-3, 1e-3, MotionLimits(0.05, 0.5), 1.5e-3)

    chain = ServoThenSpiral(servo, make_spiral)
    start = HOLE + np.array([0.6e-3, -0.3e-3, 0.0]) - L * 1.5e-3
    chain.reset(start)
    t = 0.0
    box[0] = start.copy()
    for _ in range(200_000):  # the oracle reads the TCP the servo last moved to
        spiral = chain.spiral
        inserted = spiral is not None and spiral.phase == "guarded"
        command = chain.step(
            Observation(
                t=t,
                tcp=box[0],
                force=0.0,
                inserted=inserted,
                crops=np.zeros((2, R, R, 3), np.uint8),
            )
        )
        if command.done:
            break
        box[0] = command.target
        t += 1e-3 + command.compute_time
    assert command.done and command.info["success"] and command.info["attempts"] == 1
    servoed = np.asarray(command.info["servo"]["servoed_position"])
    np.testing.assert_allclose(command.info["handover"], servoed)
    assert len(made) == 1  # centred on the contact plane below the servoed position
    np.testing.assert_allclose(made[0], servoed - ((servoed - HOLE) @ L) * L, atol=1e-15)
    np.testing.assert_allclose(made[0], HOLE, atol=1e-12)


def test_a_chain_without_stages_searches_below_its_start() -> None:
    made: list[np.ndarray] = []

    def make_spiral(centre: np.ndarray) -> SpiralSearch:
        made.append(centre)
        return SpiralSearch(centre, L, 0.1e-3, 1e-3, MotionLimits(0.05, 0.5), 1.5e-3)

    chain = Chain([], make_spiral, L, HOLE)
    offset = np.array([0.2e-3, 0.1e-3, 0.0])
    command = _drive_chain(chain, HOLE + offset - L * 1.5e-3)
    np.testing.assert_allclose(made[0], HOLE + offset, atol=1e-15)
    assert command.info["success"] and "handover" not in command.info
    with pytest.raises(ControllerError, match="before reset"):
        Chain([], make_spiral, L, HOLE).step(Observation(0.0, HOLE, 0.0, False))
    servo = _make(2, [np.zeros(3)])
    with pytest.raises(ControllerError, match="unique"):
        Chain([("a", servo), ("a", servo)], make_spiral, L, HOLE)
    with pytest.raises(ControllerError, match="not a stage name"):
        Chain([("handover", servo)], make_spiral, L, HOLE)


@pytest.fixture(scope="module")
def synth_registry(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A registry with LED/1, a compact model of a drawn 32 px dataset (one epoch)."""
    from models import Registry, train
    from tests.models.synth import write_dataset

    root = tmp_path_factory.mktemp("servo-model")
    data = write_dataset(root / "LED", insertions=4, samples=10)
    registry = Registry(root / "registry")
    registry.publish(train(data, card="LED", max_epochs=1, leaky_contrast=False, progress=False))
    return root


@pytest.mark.slow
def test_load_servo_gives_the_regressor_and_its_training_geometry(synth_registry: Path) -> None:
    from vsdata import Dataset

    root = synth_registry
    model = load_servo("LED/1", root / "registry")
    assert isinstance(model, ServoModel) and (model.ref, model.component) == ("LED/1", "LED")
    info = Dataset.open(root / "LED").info
    np.testing.assert_allclose(model.geometry.U, info.U, atol=1e-12)
    np.testing.assert_allclose(model.geometry.f, info.f, rtol=1e-12)
    np.testing.assert_allclose(model.geometry.z, info.z, rtol=1e-12)
    assert model.geometry.r == info.resolution == 32
    y = np.asarray(model.regressor(np.zeros((2, 32, 32, 3), np.uint8)))
    assert y.shape == (2,) and np.all(np.isfinite(y))
    # LED's cell renders 2 cameras at 64 px: a 32 px model does not fit it; nor C1's
    with pytest.raises(ServoModelError, match="2 cameras at 32 px; card LED has 2 at 64 px"):
        model.require_card(load_card("LED"))
    with pytest.raises(ServoModelError, match="LED/1 is a model of LED, not of C1"):
        model.require_card(load_card("C1"))


@pytest.mark.slow
def test_every_loading_failure_is_one_servo_model_error(
    synth_registry: Path, tmp_path: Path
) -> None:
    from models.errors import ModelsError

    registry = synth_registry / "registry"
    cases: list[tuple[str, Path, str]] = [
        ("LED@deployed", registry, "LED@deployed"),  # no such alias
        ("C2/1", registry, "C2/1"),  # no such component
        ("LED/1", tmp_path / "none", "no registry"),
    ]
    for ref, root, message in cases:
        with pytest.raises(ServoModelError, match=message) as caught:
            load_servo(ref, root)
        assert isinstance(caught.value.__cause__, ModelsError)
        assert "\n" not in str(caught.value)


def test_a_geometry_record_is_checked() -> None:
    U, f, z = _geometry(2)
    good = {"U": U.tolist(), "f": f.tolist(), "z": z.tolist()}
    g = geometry_from_record(good, R, "LED/1")
    np.testing.assert_array_equal(g.U, U)
    assert g.r == R
    bad = [
        ({"U": U.tolist(), "f": f.tolist()}, "lacks 'z'"),
        ({**good, "U": U[:1].tolist()}, "cams >= 2"),
        ({**good, "f": [1.0, 2.0, 3.0]}, "f and z"),
        ({**good, "z": [1.0, -1.0]}, "non-positive"),
        ({**good, "f": ["a", "b"]}, "not numeric"),
    ]
    for record, message in bad:
        with pytest.raises(ServoModelError, match=message):
            geometry_from_record(record, R, "LED/1")
    with pytest.raises(ServoModelError, match="resolution"):
        geometry_from_record(good, 0, "LED/1")
