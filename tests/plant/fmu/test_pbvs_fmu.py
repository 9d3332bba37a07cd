"""PBVS through the FMU (issue 12 §5): :func:`plant.cell.pbvs_loop.run_pbvs` drives the
turning eye-in-hand FMU (``--eye-in-hand``, worlds ``none`` and ``occluders``) through
:class:`FmuPlant` as it drives the Python :class:`EyePlant`, and the two runs agree.

The start: both plants begin at rest at the start pose, the Python one by
``EyePlant.reset(p, rotation)``, the FMU by its start parameters ``start.*`` and
``start.rx/ry/rz``; the servo runs from there.  Two estimators: the simulator's truth
(:class:`SimulatorTruthEstimator`, of each plant's own ``eye_camera``), and a real pose net
(2 epochs on 200 rendered views at 64 px, 4-DOF, as the experiment's test trains one) on each
plant's own eye-in-hand view.  Both runs agree bit for bit, the eye view's covered fraction
at every capture included: the FMU's physics, eye image and ``camera.eye.covered`` are the
Python plant's, and :class:`FmuPlant` computes the TCP pose and the camera's truth with
MuJoCo's kinematics of the exported model from the FMU's outputs."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from plant.cell.controllers.pbvs import PbvsLimits, PbvsSettings, PoseServo
from plant.cell.pbvs_loop import (
    NetEstimator,
    PbvsOutcome,
    SimulatorTruthEstimator,
    camera_truth,
    run_pbvs,
)
from plant.errors import FmuError
from plant.fmu import export_fmu
from plant.fmu.cosim import FmuPlant
from plant.sim.eye_plant import EyePlant
from plant.sim.variation import sample_variation
from tests.plant.pose_models import small_pose_model
from vsdata.cards import Card, load_card
from vsdata.pose import inverse, pose_from_vector

pytestmark = pytest.mark.slow

SEED = 3
SETTINGS = PbvsSettings(gain=5.0, period=0.1, max_steps=40)  # λT = 0.5
NET_SETTINGS = PbvsSettings(
    gain=5.0, period=0.1, max_steps=25, stop_translation=2e-5, stop_rotation=math.radians(0.01)
)
"""A 2-epoch net has learnt little (its estimates move by a fraction of the error): a tight
stop keeps it servoing for many iterations, which is what the comparison needs."""


def _python_plant(card: Card, start: np.ndarray | None = None, world: str = "none") -> EyePlant:
    """The Python plant of the FMU's seed, at rest at the pose ``start`` (default ``r0``)."""
    plant = EyePlant(card, sample_variation(card, SEED, world))
    if start is not None:
        plant.reset(start[:3, 3], start[:3, :3])
    return plant


def _fmu_plant(fmu: Path, start: np.ndarray) -> FmuPlant:
    """The FMU of the seed at rest at the pose ``start`` (its start parameters)."""
    return FmuPlant(fmu, seed=SEED, start=start[:3, 3], start_rotation=start[:3, :3])


def _reference(card: Card, error: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """``wTc0`` (the eye-in-hand camera at ``r0``, the plant at rest unturned) and the TCP
    pose that puts the camera at ``c0Tc = error`` (x, y, z, θu)."""
    plant = _python_plant(card)
    try:
        wTc0 = camera_truth(plant)
        return wTc0, plant.tcp_pose_of_camera(wTc0 @ pose_from_vector(error))
    finally:
        plant.close()


def _servo(
    plant: EyePlant | FmuPlant, desired: np.ndarray, settings: PbvsSettings = SETTINGS
) -> PoseServo:
    limits = PbvsLimits.from_card(plant.card)
    return PoseServo(desired, limits, settings, hand_eye=inverse(plant.hand_eye))


def _run(
    plant: EyePlant | FmuPlant, wTc0: np.ndarray, desired: np.ndarray, net: Any
) -> tuple[PbvsOutcome, np.ndarray, float]:
    """PBVS from where ``plant`` rests: its outcome, final TCP pose and wall time."""
    estimate = SimulatorTruthEstimator(plant, wTc0) if net is None else net
    servo = _servo(plant, desired, SETTINGS if net is None else NET_SETTINGS)
    began = time.perf_counter()
    out = run_pbvs(plant, servo, estimate, wTc0, inference_time=0.005)
    return out, plant.tcp_pose, time.perf_counter() - began


def _truth_runs(
    card: Card, fmu: Path, start: np.ndarray, wTc0: np.ndarray, world: str = "none"
) -> tuple[tuple[PbvsOutcome, np.ndarray], tuple[PbvsOutcome, np.ndarray]]:
    """PBVS with the simulator's truth from ``start`` in the Python plant of ``world`` and
    through ``fmu``: each run's outcome and final TCP pose."""
    plant = _python_plant(card, start, world)
    try:
        ref, tcp_ref, _ = _run(plant, wTc0, np.eye(4), None)
    finally:
        plant.close()
    with _fmu_plant(fmu, start) as plant_fmu:
        got, tcp_got, _ = _run(plant_fmu, wTc0, np.eye(4), None)
    return (ref, tcp_ref), (got, tcp_got)


def _compare(a: PbvsOutcome, b: PbvsOutcome, atol: float) -> float:
    """Check two runs agree; the largest difference of their estimates."""
    assert (a.status, a.reason, a.iterations) == (b.status, b.reason, b.iterations)
    assert [k.step.status for k in a.ticks] == [k.step.status for k in b.ticks]
    assert [k.t for k in a.ticks] == [k.t for k in b.ticks]
    assert [k.covered for k in a.ticks] == [k.covered for k in b.ticks]  # the eye view's
    est = max(
        float(np.abs(x.estimate - y.estimate).max()) for x, y in zip(a.ticks, b.ticks, strict=True)
    )
    assert est <= atol
    for x, y in zip(a.ticks, b.ticks, strict=True):
        np.testing.assert_allclose(x.step.v, y.step.v, rtol=0, atol=atol)
        np.testing.assert_allclose(x.step.w, y.step.w, rtol=0, atol=atol)
        np.testing.assert_allclose(x.true_c0Tc, y.true_c0Tc, rtol=0, atol=atol)
    np.testing.assert_allclose(a.true_c0Tc, b.true_c0Tc, rtol=0, atol=atol)
    assert a.time == b.time
    return est


@pytest.fixture(scope="module")
def eye(card: Card, fmu_dir: Path) -> Path:
    return export_fmu(
        card, 3, fmu_dir / "LED3-eye-pbvs.fmu", n_seeds=8, world="none", eye_in_hand=True
    )


@pytest.fixture(scope="module")
def eye_occluders(card: Card, fmu_dir: Path) -> Path:
    return export_fmu(
        card, 3, fmu_dir / "LED3-eye-pbvs-occ.fmu", n_seeds=8, world="occluders", eye_in_hand=True
    )


def test_fmu_plant_has_the_python_plants_kinematics(card: Card, eye: Path) -> None:
    """Pose, hand-eye, camera truth and view of the FMU's TCP at rest turned (its start
    parameters, ``EyePlant.reset``), bit for bit; the rotation targets follow the start."""
    start = pose_from_vector((0.002, -0.001, 0.1, 0.05, -0.03, 0.2))
    plant = _python_plant(card, start)
    try:
        with _fmu_plant(eye, start) as fmu:
            np.testing.assert_array_equal(fmu.tcp_angles, plant.data.qpos[3:6])
            np.testing.assert_array_equal(fmu.start_angles, fmu.tcp_angles)
            np.testing.assert_array_equal(fmu.rotation_target, fmu.tcp_angles)
            np.testing.assert_array_equal(fmu.hand_eye, plant.hand_eye)
            np.testing.assert_array_equal(fmu.tcp_pose, plant.tcp_pose)
            np.testing.assert_array_equal(fmu.camera_pose(), plant.camera_pose())
            np.testing.assert_array_equal(camera_truth(fmu), camera_truth(plant))
            goal = camera_truth(plant) @ pose_from_vector((0.001, 0, 0, 0, 0, 0.1))
            np.testing.assert_array_equal(
                fmu.tcp_pose_of_camera(goal), plant.tcp_pose_of_camera(goal)
            )
            np.testing.assert_array_equal(fmu.eye_view(), plant.eye_view())
            assert fmu.eye_occlusion == 0.0
    finally:
        plant.close()


@pytest.mark.parametrize(
    "error",
    [
        (0.004, -0.003, 0.004, 0.0, 0.0, math.radians(8.0)),
        (0.003, 0.002, -0.002, math.radians(2.0), math.radians(-3.0), math.radians(5.0)),
    ],
    ids=["4dof", "6dof"],
)
def test_pbvs_with_the_truth_runs_alike_in_python_and_through_the_fmu(
    card: Card, eye: Path, error: tuple[float, ...]
) -> None:
    """Through :class:`FmuPlant` and through :func:`run_pbvs_cosim` (its own reference
    instance, then one at rest at the start pose): the Python plant's run bit for bit."""
    from plant.fmu.cosim import run_pbvs_cosim

    wTc0, start = _reference(card, error)
    (ref, tcp_ref), (got, tcp_got) = _truth_runs(card, eye, start, wTc0)
    assert ref.converged and ref.iterations > 3
    assert _compare(ref, got, atol=0.0) == 0.0
    np.testing.assert_array_equal(tcp_got, tcp_ref)
    via = run_pbvs_cosim(eye, None, error, seed=SEED, settings=SETTINGS, inference_time=0.005)
    assert _compare(ref, via.outcome, atol=0.0) == 0.0


def test_pbvs_sees_the_eye_views_occluder_alike_in_python_and_through_the_fmu(
    card: Card, eye_occluders: Path
) -> None:
    """In a world with occluders: the eye view's covered fraction at every capture
    (``camera.eye.covered``, some captures occluded) and the run, bit for bit."""
    wTc0, start = _reference(card, (0.004, -0.003, 0.004, 0.0, 0.0, math.radians(8.0)))
    (ref, _), (got, _) = _truth_runs(card, eye_occluders, start, wTc0, "occluders")
    assert ref.iterations > 3 and any(k.covered > 0 for k in ref.ticks)
    assert _compare(ref, got, atol=0.0) == 0.0


@pytest.fixture(scope="module")
def pose_net(tmp_path_factory: pytest.TempPathFactory) -> tuple[Card, Any, Path]:
    """A 64 px LED card, a 2-epoch 4-DOF pose net trained on 200 of its views, and the
    card's turning FMU."""
    from models.pose import pose_regressor_from_training

    root = tmp_path_factory.mktemp("pbvs-fmu-net")
    card_path, result = small_pose_model(root)
    card = load_card(card_path)
    fmu = export_fmu(card, 3, root / "LED64-eye.fmu", n_seeds=8, world="none", eye_in_hand=True)
    return card, pose_regressor_from_training(result), fmu


def test_pbvs_with_a_pose_net_runs_alike_in_python_and_through_the_fmu(
    pose_net: tuple[Card, Any, Path],
) -> None:
    card, regressor, fmu_path = pose_net
    net = NetEstimator(regressor, dof=4)
    wTc0, start = _reference(card, (0.003, -0.002, 0.002, 0.0, 0.0, math.radians(6.0)))
    plant = _python_plant(card)
    try:
        desired = net(plant.eye_view())  # net(I*) at r0
        plant.reset(start[:3, 3], start[:3, :3])
        ref, tcp_ref, wall_ref = _run(plant, wTc0, desired, net)
    finally:
        plant.close()
    with FmuPlant(fmu_path, seed=SEED) as fmu:
        np.testing.assert_array_equal(net(fmu.eye_view()), desired)  # the FMU rests at r0
    with _fmu_plant(fmu_path, start) as fmu:
        got, tcp_got, wall_got = _run(fmu, wTc0, desired, net)
    assert ref.iterations > 3
    # the net's estimates follow the view and the servo turned and moved the camera
    assert np.ptp([k.estimate[:3, 3] for k in ref.ticks], axis=0).max() > 1e-6
    moved = inverse(ref.ticks[0].true_c0Tc) @ ref.true_c0Tc
    assert np.linalg.norm(moved[:3, 3]) > 1e-4
    est = _compare(ref, got, atol=1e-12)
    np.testing.assert_allclose(tcp_got, tcp_ref, rtol=0, atol=1e-12)
    print(
        f"pose net: {ref.status} after {ref.iterations} iterations ({ref.reason});"
        f" max |estimate python - fmu| {est:.3g}; wall per iteration python"
        f" {wall_ref / ref.iterations * 1e3:.1f} ms, fmu {wall_got / got.iterations * 1e3:.1f} ms"
    )


def _refiner(
    plant: EyePlant | FmuPlant, coarse: Any, desired: np.ndarray | None = None
) -> tuple[Any, np.ndarray]:
    """The refiner of ``coarse`` with ``I*`` the plant's capture at rest at ``r0``, and
    the desired pose (default ``coarse(I*)``)."""
    from plant.cell.refine import PhotometricRefiner
    from plant.sim.eye_in_hand import board_plane

    reference = plant.render_eye()  # I*
    desired = coarse(reference) if desired is None else desired
    camera = plant.eye_camera()
    refine = PhotometricRefiner(coarse, reference, desired, camera.K, board_plane(camera))
    return refine, desired


def test_refined_pbvs_runs_alike_in_python_and_through_the_fmu(
    pose_net: tuple[Card, Any, Path],
) -> None:
    """The refinement aligns the FMU's eye image as it does the Python plant's (the same
    bytes): refined estimates, refinements, steps and the end agree exactly, with a coarse
    estimate the refinement takes (the truth 4 mm off along the view's centre) and with the
    pose net through :func:`run_pbvs_cosim` (``refine=True``)."""
    from plant.fmu.cosim import run_pbvs_cosim

    card, regressor, fmu_path = pose_net
    vector = (0.003, -0.002, 0.002, 0.0, 0.0, math.radians(6.0))
    wTc0, start = _reference(card, vector)
    bias = pose_from_vector([0.004, 0.0, 0.0, 0.0, -0.02, 0.0])
    plant = _python_plant(card)
    try:
        truth = SimulatorTruthEstimator(plant, wTc0)
        refine, desired = _refiner(plant, lambda image: truth(image) @ bias)
        plant.reset(start[:3, 3], start[:3, :3])
        ref = _run(plant, wTc0, desired, refine)[0]
    finally:
        plant.close()
    with FmuPlant(fmu_path, seed=SEED) as at_r0, _fmu_plant(fmu_path, start) as fmu:
        fmu_truth = SimulatorTruthEstimator(fmu, wTc0)  # of the run; I* of the FMU at r0
        refine, _ = _refiner(at_r0, lambda image: fmu_truth(image) @ bias, desired)
        got = _run(fmu, wTc0, desired, refine)[0]
    assert all(k.refinement is not None and k.refinement.accepted for k in ref.ticks)
    assert ref.status == "converged" and ref.translation_error < 0.5e-3
    assert _compare(ref, got, atol=0.0) == 0.0
    assert [k.refinement for k in ref.ticks] == [k.refinement for k in got.ticks]
    plant = _python_plant(card)
    try:
        refine, desired = _refiner(plant, NetEstimator(regressor, dof=4))
        plant.reset(start[:3, 3], start[:3, :3])
        net_run = _run(plant, wTc0, desired, refine)[0]
    finally:
        plant.close()
    cosim = run_pbvs_cosim(
        fmu_path, regressor, vector, seed=SEED, settings=NET_SETTINGS, refine=True
    )
    assert _compare(net_run, cosim.outcome, atol=0.0) == 0.0
    assert [k.refinement for k in net_run.ticks] == [k.refinement for k in cosim.outcome.ticks]
    with pytest.raises(FmuError, match="pose model"):
        run_pbvs_cosim(fmu_path, None, vector, seed=SEED, refine=True)


def test_cosim_cli_runs_pbvs_through_the_fmu(
    eye: Path, fmu3: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``vsplant cosim --controller pbvs`` (the truth here: no --pose-model) converges, as
    :func:`run_pbvs_cosim` does; a default FMU (no hinges, no eye) is one line, exit 2."""
    import json

    from plant.cli import main as vsplant
    from plant.fmu.cosim import run_pbvs_cosim

    out = tmp_path / "pbvs.json"
    argv = ["cosim", "--fmu", str(eye), "--controller", "pbvs", "--seed", str(SEED),
            "--start", "3", "-2", "2", "0", "0", "5", "--out", str(out), "--json"]  # fmt: skip
    assert vsplant(argv) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["status"] == "converged" and printed["estimator"] == "simulator truth"
    written = json.loads(out.read_text())
    assert len(written["ticks"]) == printed["iterations"] > 3
    start = (0.003, -0.002, 0.002, 0.0, 0.0, math.radians(5.0))
    again = run_pbvs_cosim(eye, None, start, seed=SEED)
    assert again.outcome.as_dict() == written["outcome"]
    assert vsplant(["cosim", "--fmu", str(fmu3), "--controller", "pbvs"]) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and "--eye-in-hand" in lines[0]
