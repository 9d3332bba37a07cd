"""Issue 12 §6c's runner: the draws, the hand-over, the crops around the believed hole, the
chain on the plant, the report and the command line.

The chain runs here with the simulator's truth as its estimators — PBVS's
(:class:`SimulatorTruthEstimator`) and an in-plane regressor that answers the labels of the
true error (:func:`_truth_servo`): checks of the loop, the hand-over and the stages' wiring,
never a method.  The pose and in-plane nets' runs are the experiment's, in its report."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from plant.cell.controllers._base import Observation
from plant.cell.controllers.servo import ServoGeometry
from plant.cell.motion import MotionLimits
from plant.cell.servo_model import ServoModel
from plant.errors import ControllerError, ExperimentError, SimulationError
from plant.sim.eye_plant import EyePlant
from plant.sim.variation import no_variation
from plant.workflows.believed_roi import BelievedCrops
from plant.workflows.pose_chain import (
    PBVS,
    SERVO,
    SPIRAL,
    ChainCell,
    ChainDraw,
    ChainSettings,
    Models,
    draw_trial,
    main,
    run,
)
from plant.workflows.pose_chain_report import summarise, write_report
from plant.workflows.pose_handover import Descend, handover_from_pbvs
from vsdata.cards import load_card
from vsdata.labels import labels_from_error
from vsdata.pose import homogeneous

L = np.array([0.0, 0.0, -1.0])


def _rz(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_draws_are_paired_exact_in_size_and_bounded_in_rotation() -> None:
    draws = [draw_trial(3e-3, i, seed=2, max_rotation=math.radians(5)) for i in range(30)]
    for d in draws:
        assert np.hypot(*d.offset[:2]) == pytest.approx(3e-3) and d.offset[2] == 0.0
        assert abs(d.rz) <= math.radians(5)
    again = draw_trial(3e-3, 4, seed=2, max_rotation=math.radians(5))
    assert np.array_equal(again.offset, draws[4].offset) and again.rz == draws[4].rz
    assert again.variation_seed == draws[4].variation_seed
    assert draw_trial(5e-3, 4, seed=2).variation_seed != draws[4].variation_seed
    assert len({d.variation_seed for d in draws}) == 30
    with pytest.raises(ExperimentError, match=">= 0 m"):
        draw_trial(-1e-3, 0)


def test_the_handover_is_the_hole_under_r0_moved_with_the_tcp_in_the_plane() -> None:
    nominal = np.zeros(3)
    r0 = homogeneous(np.eye(3), [0.0, 0.0, 0.1])
    believed = np.array([3e-3, -1e-3, 0.0])
    # PBVS ended at r0 relative to a board 0.2 mm off and turned 1 deg, 0.4 mm too high
    board = homogeneous(_rz(1.0), [0.2e-3, 0.0, 0.0])
    end = board @ r0
    end[2, 3] += 0.4e-3
    h = handover_from_pbvs(end, r0, nominal, believed, L, converged=True)
    assert h.trusted
    np.testing.assert_allclose(h.hole, [0.2e-3, 0.0, 0.0], atol=1e-12)  # depth dropped
    np.testing.assert_allclose(h.correction, h.hole - believed, atol=1e-12)
    np.testing.assert_allclose(h.rotation, _rz(1.0), atol=1e-12)
    failed = handover_from_pbvs(end, r0, nominal, believed, L, converged=False)
    assert not failed.trusted and np.array_equal(failed.hole, believed)
    assert failed.as_dict()["correction_mm"] == [0.0, 0.0, 0.0]


def test_descend_moves_rest_to_rest_and_hands_over_its_target() -> None:
    stage = Descend([0.0, 0.0, 1.5e-3], MotionLimits(0.05, 0.5))
    with pytest.raises(ControllerError, match="before reset"):
        stage.step(Observation(0.0, np.zeros(3), 0.0, False))
    stage.reset([0.0, 0.0, 0.1])
    t, cmd = 0.0, stage.step(Observation(0.0, np.zeros(3), 0.0, False))
    heights = []
    while not cmd.done:
        heights.append(cmd.target[2])
        t += 0.005
        cmd = stage.step(Observation(t, cmd.target, 0.0, False))
    assert np.all(np.diff(heights) <= 0) and heights[0] == pytest.approx(0.1)
    assert np.array_equal(cmd.target, [0.0, 0.0, 1.5e-3]) and t == pytest.approx(2.1, abs=0.2)


def test_crops_follow_the_believed_hole_and_grow_the_roi_beyond_it() -> None:
    card = load_card("LED")
    plant = EyePlant(card, no_variation(card))
    try:
        plant.reset(plant.nominal_hole - L * card.robot.approach_height)
        at_nominal = BelievedCrops(plant, plant.nominal_hole)
        assert at_nominal.pad == 0
        assert np.array_equal(at_nominal.crops(), plant.crops())
        off = BelievedCrops(plant, plant.nominal_hole + np.array([5e-3, 0.0, 0.0]))
        assert off.pad > 0 and off.wide_captures == 0
        crops = off.crops()
        assert crops.shape == plant.crops().shape and off.wide_captures == 1
        assert np.abs(crops.astype(int) - plant.crops()).mean() > 5  # another place
        assert off.card is card  # the rest is the plant's
        with pytest.raises(SimulationError, match="finite 3-vector"):
            off.hole = [np.nan, 0.0, 0.0]
    finally:
        plant.close()


def _truth_servo(card_name: str, box: list[EyePlant]) -> ServoModel:
    """An in-plane "regressor" answering the labels of the true in-plane error of the TCP
    in ``box[0]`` (a check of the loop, never a method), with the nominal geometry."""
    card = load_card(card_name)
    plant = EyePlant(card, no_variation(card))
    geos = BelievedCrops(plant, plant.nominal_hole).crop_geometries
    plant.close()
    r = card.cameras.resolution
    U = np.array([g.u for g in geos])
    f = np.array([g.f for g in geos])
    z = np.array([g.z for g in geos])

    def regressor(crops: np.ndarray) -> np.ndarray:
        e = box[0].true_success_tcp - box[0].tcp_position
        return labels_from_error(e - (e @ L) * L, U, f, z, r)

    return ServoModel(regressor, ServoGeometry(U, f, z, r), "truth", card_name)


def test_the_chain_inserts_at_once_from_5_mm_and_3_deg_where_the_spiral_cannot() -> None:
    card = load_card("LED")
    box: list[EyePlant] = []
    settings = ChainSettings(max_time=20.0, inference_time=0.005)
    cell = ChainCell(card, Models(_truth_servo("LED", box), None), settings)
    draw = ChainDraw(5e-3, 0, np.array([3e-3, -4e-3, 0.0]), math.radians(3.0), 2**33 + 7)
    records = {}
    for method in (PBVS, SPIRAL, SERVO):
        box[:] = [cell.plant_for(draw)]
        records[method] = cell.trial(method, draw, box[0])
    chain = records[PBVS]
    assert chain["success"] and chain["at_centre"]
    assert chain["pbvs"]["status"] == "converged" and chain["pbvs"]["handover"]["trusted"]
    # PBVS stops within its thresholds at the camera; the rotation's reaches the TCP
    # through the hand-eye lever (the grasp offset is the in-plane stage's)
    stop = settings.pbvs.servo_settings(cell.sigma)
    lever = float(np.hypot(*cell.hand_eye[:2, 3]))
    bound = stop.stop_translation + lever * stop.stop_rotation
    assert chain["pbvs"]["handover_hole_error_mm"] < bound * 1e3
    assert abs(chain["final_rz_deg"]) < 0.3  # the 3 deg were corrected
    assert chain["time"]["total"] > chain["in_plane_time"] > 0  # PBVS's time counts
    spiral = records[SPIRAL]
    assert not spiral["success"] and spiral["timed_out"]
    assert spiral["final_rz_deg"] == pytest.approx(3.0, abs=0.01)
    # the in-plane stage alone sees the hole 5 mm off the crops' centre: its crops grew
    assert records[SERVO]["crops_grown"] > 0
    s = summarise(list(records.values()))
    assert s[PBVS]["5"]["first_attempt"]["count"] == 1
    assert s[SPIRAL]["5"]["success"]["wilson95"][0] == 0.0


def test_report_files_and_the_command_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "chain"
    argv = ["run", "--truth", "--methods", PBVS, "--levels", "2", "--trials", "1"]
    argv += ["--servo-registry", str(tmp_path / "none"), "--out", str(out)]
    assert main(argv) == 2  # no in-plane model there
    assert "pose_chain:" in capsys.readouterr().err
    assert main(["run", "--levels", "x"]) == 2
    assert "--levels" in capsys.readouterr().err
    assert main(["run", "--methods", PBVS, "--servo-ref", "LED@deployed"]) == 2
    card = load_card("LED")
    records = run(card, Models(None, None), [1e-3], 1, [SPIRAL], ChainSettings(max_time=5.0))
    report = {
        "card": "LED",
        "world": "none",
        "pose_model": None,
        "servo_model": None,
        "trials_per_level": 1,
        "max_rotation_deg": 5.0,
        "summary": summarise(records),
        "trials": records,
    }
    write_report(report, out)
    assert json.loads((out / "results.json").read_text())["summary"][SPIRAL]["1"]["trials"] == 1
    assert "| spiral | 1 |" in (out / "table.md").read_text()
    assert (out / "chain.png").stat().st_size > 1000
    with pytest.raises(ExperimentError, match="needs an in-plane model"):
        run(card, Models(None, None), [1e-3], 1, [SERVO])
