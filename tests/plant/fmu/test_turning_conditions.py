"""The turning eye-in-hand export in worlds with conditions: the eye view's lamps, the
dimming and its occluder drawn per capture in the C core as ``EyePlant`` draws them, so that
``camera.eye.image`` equals ``EyePlant.render_eye()`` and ``camera.eye.covered`` equals
``EyePlant.eye_occlusion`` bit for bit at every capture; the fixed cameras' crops and
covered fractions (which neither see nor count the eye occluder) as the Python plant's; the
default export without any of it."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from plant.errors import FmuBuildError
from plant.fmu import export as fmu_export
from plant.fmu import export_fmu
from plant.fmu._turning import compile_files, model_differences, turning_mjcf
from plant.fmu.cosim import FmuPlant
from plant.sim import conditions as cond
from plant.sim.eye_in_hand import card_seed
from plant.sim.eye_plant import (
    EYE_DIMMED,
    EYE_LAMPS,
    EYE_OCCLUDER,
    STREAM_EYE_LAMPS,
    EyePlant,
    rotation_xyz,
    turning_spec,
)
from plant.sim.variation import sample_variation
from vsdata.cards import Card

pytestmark = pytest.mark.slow

SEED = 1  # the eye occluder is in view at captures 0, 3 and 4 of seed 1
WORLDS = ("lights", "occluders", "default", "all")
# (position target, hinge angles in degrees, MuJoCo steps, read the crops before the eye)
MOVES = [
    ((0.002, -0.001, 0.095), (5.0, -3.0, 10.0), 40, False),
    ((0.002, -0.001, 0.095), (5.0, -3.0, 10.0), 160, True),
    ((-0.003, 0.004, 0.11), (-8.0, 6.0, -20.0), 250, False),
    ((0.001, 0.002, 0.1), (2.0, 1.0, 25.0), 120, True),
    ((0.0, 0.0, 0.1), (0.0, 0.0, 0.0), 200, False),
]


@pytest.fixture(scope="module")
def eye_fmus(card: Card, fmu_dir: Path) -> dict[str, Path]:
    return {
        w: export_fmu(card, 3, fmu_dir / f"LED3-eye-{w}.fmu", n_seeds=4, world=w, eye_in_hand=True)
        for w in WORLDS
    }


@pytest.mark.parametrize("world", WORLDS)
def test_the_text_compiles_to_eye_plants_model_with_the_conditions(card: Card, world: str) -> None:
    feats = cond.parse_world(world).features(card)
    xml, png = turning_mjcf(card, feats)
    got = compile_files(xml, png)
    assert model_differences(got, turning_spec(card, card_seed(card), feats).compile()) == []
    assert ("eye_lamp0" in xml) == ("lights" in feats)
    assert (f"{EYE_OCCLUDER}3" in xml) == ("occluders" in feats)
    # the plate in 4 mm squares where the world has lights
    plain = compile_files(*turning_mjcf(card))
    assert (got.nmeshvert > plain.nmeshvert) == ("lights" in feats)


def test_the_configuration_carries_the_eye_views_constants(
    card: Card, eye_fmus: dict[str, Path], fmu3_default: Path
) -> None:
    with zipfile.ZipFile(eye_fmus["default"]) as zf:
        cfg = zf.read("resources/pegvs.cfg").decode().splitlines()
    lamps = next(line.split() for line in cfg if line.startswith("eye_lamps "))
    assert lamps[1:4] == ["eye_lamp", str(EYE_LAMPS), str(STREAM_EYE_LAMPS)]
    assert f"eye_dimmed {' '.join(EYE_DIMMED)}" in cfg
    assert f"eye_occluders {EYE_OCCLUDER} {card.cameras.count}" in cfg
    plant = EyePlant(card, sample_variation(card, 0, "default"))
    frame = next(line.split() for line in cfg if line.startswith("eye_frame "))
    f = plant._eye_frame
    want = [*f.c, *f.h, *f.u, *f.v, *f.w, f.side, *plant._eye_quat.tolist()]
    assert [float(v) for v in frame[1:]] == want  # exact: every number as its repr
    with zipfile.ZipFile(eye_fmus["lights"]) as zf:
        lit = zf.read("resources/pegvs.cfg").decode()
    assert "eye_lamps " in lit and "eye_occluders" not in lit
    with zipfile.ZipFile(fmu3_default) as zf:  # the default export: nothing of the eye
        assert "eye" not in zf.read("resources/pegvs.cfg").decode()


@pytest.mark.parametrize("world", WORLDS)
def test_the_eye_image_is_eye_plants_under_the_conditions(
    card: Card, eye_fmus: dict[str, Path], world: str
) -> None:
    """Every capture: the eye image and the eye view's covered fraction bit for bit (read
    first at some captures: that read makes the state the capture too), the same capture
    index, the fixed cameras' covered fractions (the eye occluder counted) and their crops
    within what two GL contexts differ by."""
    variation = sample_variation(card, SEED, world)
    plant = EyePlant(card, variation)
    clean = EyePlant(card, sample_variation(card, SEED, "none"))
    occluders = "occluders" in plant.features
    diffs, eye_covered = [], []
    try:
        with FmuPlant(eye_fmus[world], seed=SEED) as fmu:
            for k, move in enumerate([None, *MOVES]):  # r0, then the moves
                crops_first = False
                if move is not None:
                    target, degrees, n, crops_first = move
                    for p in (plant, fmu):
                        p.set_pose_target(np.array(target), rotation_xyz(np.radians(degrees)))
                        p.step(n)
                if crops_first:
                    ref_crops, got_crops = plant.crops(), fmu.crops()
                elif k % 2 == 0:
                    eye_covered.append((fmu.eye_occlusion, plant.eye_occlusion))
                got, want = fmu.render_eye(), plant.render_eye()
                if not crops_first:
                    ref_crops, got_crops = plant.crops(), fmu.crops()
                assert plant.capture.index == k  # one capture per state, the eye's and crops'
                diffs.append(int(np.abs(got.astype(int) - want.astype(int)).max()))
                crop_diff = np.abs(got_crops.astype(int) - ref_crops.astype(int))
                assert crop_diff.max() <= 2 and (crop_diff > 0).mean() < 0.01
                # the segmentation renders of the two GL contexts may differ in a pixel at a
                # box's edge (about 1e-4 of a crop); an eye occluder in view measures them all
                covered, want_covered = fmu.occlusion, plant.occlusion
                np.testing.assert_allclose(covered, want_covered, rtol=0, atol=1e-3)
                assert ((covered > 0) == (want_covered > 0)).all()
                np.testing.assert_array_equal(fmu.render_eye(via="array"), got)  # a re-read
                eye_covered.append((fmu.eye_occlusion, plant.eye_occlusion))
                assert plant.capture.index == k
                if k == 0 and "lights" in plant.features:  # the lamps and the dimming show
                    assert not np.array_equal(want, clean.render_eye())
    finally:
        plant.close()
        clean.close()
    assert diffs == [0] * len(diffs), f"max abs eye image differences {diffs}"
    assert [got for got, _ in eye_covered] == [want for _, want in eye_covered], eye_covered
    assert any(want > 0.0 for _, want in eye_covered) == occluders, eye_covered


def test_a_restored_state_is_its_capture_again(card: Card, eye_fmus: dict[str, Path]) -> None:
    plant = EyePlant(card, sample_variation(card, SEED, "default"))
    try:
        with FmuPlant(eye_fmus["default"], seed=SEED) as fmu:
            for target, degrees, n, _ in MOVES[:2]:
                for p in (plant, fmu):
                    p.set_pose_target(np.array(target), rotation_xyz(np.radians(degrees)))
                    p.step(n)
                    p.render_eye()
            state = fmu.get_state()
            image = fmu.render_eye()
            fmu.step(30)
            assert not np.array_equal(fmu.render_eye(), image)  # a new capture
            fmu.set_state(state)
            np.testing.assert_array_equal(fmu.render_eye(), image)
            np.testing.assert_array_equal(image, plant.render_eye())
    finally:
        plant.close()


def test_a_world_beyond_the_supported_features_is_refused(
    card: Card, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(fmu_export, "EYE_FEATURES", frozenset({"lights", "occluders"}))
    out = tmp_path / "eye.fmu"
    with pytest.raises(FmuBuildError, match="clutter, shadows of the turning plant"):
        export_fmu(card, 3, out, n_seeds=2, world="default", eye_in_hand=True)
    assert not out.exists()
