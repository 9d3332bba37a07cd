"""The photometric refinement on the plant's own eye-in-hand captures.

The coarse estimates here are the simulator's truth moved along the directions the pose
net confuses (tilt against translation) and beyond: the refinement must bring them back to
the truth from the capture alone, fall back to the coarse estimate where the alignment
fails, and in the loop bring PBVS within the 6-DOF figures."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest

from plant.cell.controllers.pbvs import CONVERGED, PbvsLimits, PbvsSettings, PoseServo
from plant.cell.pbvs_loop import SimulatorTruthEstimator, camera_truth, run_pbvs
from plant.cell.refine import PhotometricRefiner, RefineSettings
from plant.errors import ControllerError
from plant.sim.eye_in_hand import board_plane
from plant.sim.eye_plant import EyePlant
from vsdata.cards import load_card
from vsdata.pose import inverse, pose_from_vector, pose_vector


@pytest.fixture(scope="module")
def plant() -> EyePlant:
    return EyePlant(load_card("LED"))


@dataclass(frozen=True)
class Reference:
    """``wTc0``, ``I*`` = ``I0`` (the capture at ``r0``) and what the refiner needs of it."""

    wTc0: np.ndarray
    image: np.ndarray
    K: np.ndarray
    plane: tuple[np.ndarray, float]

    def refiner(self, coarse: Callable[[np.ndarray], np.ndarray]) -> PhotometricRefiner:
        return PhotometricRefiner(coarse, self.image, np.eye(4), self.K, self.plane)


@pytest.fixture(scope="module")
def reference(plant: EyePlant) -> Reference:
    plant.reset()
    camera = plant.eye_camera()
    return Reference(camera_truth(plant), plant.render_eye(), camera.K, board_plane(camera))


def _place(plant: EyePlant, wTc0: np.ndarray, c0Tc: np.ndarray) -> np.ndarray:
    tcp = plant.tcp_pose_of_camera(wTc0 @ c0Tc)
    plant.place_pose(tcp[:3, 3], tcp[:3, :3])
    true: np.ndarray = inverse(wTc0) @ camera_truth(plant)
    return true


def _gap(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    g = pose_vector(inverse(a) @ b)
    return float(np.linalg.norm(g[:3])), math.degrees(float(np.linalg.norm(g[3:])))


@pytest.mark.parametrize(
    "error",
    [
        (0.005, 0.0, 0.0, 0.0, 0.0, 0.0),  # lateral, unseen by the net
        (0.01, 0.0, 0.0, 0.0, -0.05, 0.0),  # 10 mm against 2.9 deg of tilt: the view's centre kept
        (0.0, 0.0, 0.008, 0.0, 0.0, 0.03),  # depth and rz
    ],
)
def test_the_refinement_recovers_the_pose_from_the_capture(
    plant: EyePlant, reference: Reference, error: tuple[float, ...]
) -> None:
    true = _place(plant, reference.wTc0, pose_from_vector([0.004, -0.003, 0.005, 0.05, -0.08, 0.1]))
    capture = plant.render_eye()
    coarse = true @ pose_from_vector(error)
    refine = reference.refiner(lambda image: coarse)
    out = refine(capture)
    t, r = _gap(true, out)
    assert t < 0.1e-3 and r < 0.05, (t, r)  # from millimetres and degrees off to micrometres
    assert refine.last is not None and refine.last.accepted
    assert refine.last.correlation is not None and refine.last.correlation > 0.9


def test_a_capture_that_does_not_match_falls_back_to_the_coarse_estimate(
    plant: EyePlant, reference: Reference
) -> None:
    noise = np.random.default_rng(0).integers(0, 256, reference.image.shape, dtype=np.uint8)
    coarse = pose_from_vector([0.002, 0.0, 0.0, 0.0, 0.0, 0.0])
    refine = reference.refiner(lambda image: coarse)
    assert np.array_equal(refine(noise), coarse)
    assert refine.last is not None and not refine.last.accepted
    assert refine.last.reason is not None


def test_a_failed_start_retries_from_the_last_accepted_refinement(
    plant: EyePlant, reference: Reference
) -> None:
    true = _place(plant, reference.wTc0, pose_from_vector([0.003, 0.002, -0.004, 0.0, 0.06, 0.0]))
    capture = plant.render_eye()
    lost = np.full((4, 4), np.nan)  # the net's estimate of a capture it cannot read
    estimates = iter([true @ pose_from_vector([0.006, 0.0, 0.0, 0.0, 0.0, 0.0]), lost, lost])
    refine = reference.refiner(lambda image: next(estimates))
    first = refine(capture)
    assert refine.last is not None and refine.last.accepted and refine.last.start == "net"
    second = refine(capture)
    assert refine.last.accepted and refine.last.start == "last"
    assert max(_gap(true, first)[0], _gap(true, second)[0]) < 0.1e-3
    refine.reset()  # a new run: nothing to fall back on but the net
    assert np.isnan(refine(capture)).all() and not refine.last.accepted


def test_a_capture_of_another_size_is_refused(plant: EyePlant, reference: Reference) -> None:
    refine = reference.refiner(lambda image: np.eye(4))
    with pytest.raises(ControllerError, match="full capture"):
        refine(reference.image[::3, ::3])


@pytest.mark.parametrize(
    ("settings", "match"),
    [
        ({"levels": (1, 2)}, "coarse to fine"),
        ({"levels": ()}, "levels"),
        ({"highpass": 0.0}, "highpass"),
        ({"min_correlation": 1.0}, "min_correlation"),
    ],
)
def test_bad_settings_are_refused(settings: dict[str, object], match: str) -> None:
    with pytest.raises(ControllerError, match=match):
        RefineSettings(**settings)  # type: ignore[arg-type]


def test_pbvs_with_the_refinement_ends_within_the_6dof_figures(
    plant: EyePlant, reference: Reference
) -> None:
    """The truth moved 8 mm along the view's centre (tilt against translation) stands for the
    net; refined, the servo ends within the 6-DOF figures (1 mm, 0.5 deg) and every tick
    says whether its estimate was refined."""
    wTc0 = reference.wTc0
    start = pose_from_vector([0.006, -0.004, 0.004, math.radians(3), math.radians(-4), 0.2])
    tcp = plant.tcp_pose_of_camera(wTc0 @ start)
    plant.reset(tcp[:3, 3], tcp[:3, :3])
    bias = pose_from_vector([0.008, 0.0, 0.0, 0.0, -0.04, 0.0])
    truth = SimulatorTruthEstimator(plant, wTc0)
    refine = reference.refiner(lambda image: truth(image) @ bias)
    servo = PoseServo(
        np.eye(4),
        PbvsLimits.from_card(plant.card),
        PbvsSettings(gain=5.0, period=0.1, max_steps=60),
        hand_eye=inverse(plant.hand_eye),
    )
    out = run_pbvs(plant, servo, refine, wTc0, inference_time=0.05)
    assert out.status == CONVERGED
    assert out.translation_error < 0.5e-3 and math.degrees(out.rotation_error) < 0.25
    assert all(t.refinement is not None and t.refinement.accepted for t in out.ticks)
    assert out.as_dict()["refined"] == out.iterations
