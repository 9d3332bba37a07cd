"""``vsplant cameras``: the fovy and image_size lines it prints make a card that loads and works."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from plant import Plant, no_variation
from plant.cli import main
from vsdata import CardError, load_card
from vsdata._camera_fit import hole_shift_px
from vsdata.cards import BUILTIN_CARDS

os.environ.setdefault("MUJOCO_GL", "egl")

REPO = Path(__file__).resolve().parents[3]


def _vsplant(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(["cameras", *args])
    out, err = capsys.readouterr()
    return code, out, err


def _paste(text: str, lines: list[str]) -> str:
    """``text`` with its ``fovy`` and ``image_size`` lines replaced by ``lines``."""
    for line in lines:
        key = line.split(" = ")[0]
        text, n = re.subn(rf"(?m)^{key} = .*$", line, text, count=1)
        assert n == 1, key
    return text


def _printed_lines(out: str) -> list[str]:
    lines = [line for line in out.splitlines() if line and not line.startswith("#")]
    assert [line.split(" = ")[0] for line in lines] == ["fovy", "image_size"], out
    tomllib.loads(out)  # the whole output pastes into a card: comments and TOML lines
    return lines


@pytest.mark.parametrize("name", BUILTIN_CARDS)
def test_printed_lines_make_a_card_that_loads(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str
) -> None:
    code, out, err = _vsplant(capsys, "--card", name)
    assert code == 0, err
    lines = _printed_lines(out)
    path = tmp_path / f"{name}.toml"
    path.write_text(_paste((REPO / "cards" / f"{name}.toml").read_text(), lines))
    fitted = load_card(path)
    card = load_card(name)
    # the fitted crop spans at least one rendered pixel per sample of the oversampled warp
    focal = 0.5 * fitted.cameras.image_size[1] / math.tan(0.5 * fitted.cameras.fovy)
    crop_px = fitted.cameras.crop_side * focal / fitted.cameras.distance
    assert crop_px >= card.cameras.resolution * card.cameras.oversample
    assert "pass" in err and "refused" not in err  # the shipped cameras pass as they are

    code, out, _ = _vsplant(capsys, "--card", name, "--json")
    assert code == 0
    summary = json.loads(out)
    assert summary["toml"] == lines and summary["present"]["ok"] is True
    assert summary["fit"]["required_px"] <= summary["fit"]["image_size"][0]


@pytest.mark.parametrize("name", BUILTIN_CARDS)
def test_keeping_the_density_needs_no_larger_image_than_the_shipped_one(
    capsys: pytest.CaptureFixture[str], name: str
) -> None:
    code, out, err = _vsplant(capsys, "--card", name, "--keep-density", "--json")
    assert code == 0, err
    summary = json.loads(out)
    assert summary["fit"]["image_size"][0] <= summary["present"]["image_size"][0]
    assert summary["fit"]["crop_px"] >= summary["present"]["crop_px"] * (1 - 1e-9)


def test_a_refused_card_gets_lines_that_mend_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    led = (REPO / "cards" / "LED.toml").read_text()
    bad = tmp_path / "BAD.toml"
    bad.write_text(
        re.sub(r"(?m)^camera_rotation_error = .*$", 'camera_rotation_error = "1 deg"', led)
    )
    with pytest.raises(CardError) as exc:
        load_card(bad)
    assert exc.value.field == "cameras.image_size"
    code, out, err = _vsplant(capsys, "--card", str(bad))
    assert code == 0, err
    assert "are refused" in err and "cameras.image_size" in err
    mended = tmp_path / "MENDED.toml"
    mended.write_text(_paste(bad.read_text(), _printed_lines(out)))
    assert load_card(mended).cameras.image_size[0] > 160  # a larger image for the larger shift


def test_what_the_fit_cannot_mend_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    led = (REPO / "cards" / "LED.toml").read_text()
    bad = tmp_path / "PINS.toml"
    # the [cameras] resolution (the first; [eye_in_hand] has one of its own)
    bad.write_text(re.sub(r"(?m)^resolution = .*$", "resolution = 10", led, count=1))
    code, out, err = _vsplant(capsys, "--card", str(bad))
    assert code == 2 and out == ""
    assert err.startswith(f"vsplant cameras: error: {bad}: cameras.resolution: ")
    assert err.count("\n") == 1 and "Traceback" not in err
    code, out, err = _vsplant(capsys, "--card", "LED", "--crop-pixels", "0")
    assert code == 2 and out == "" and err.count("\n") == 1 and "--crop-pixels" in err


def test_the_shift_bound_is_the_plants_worst_calibration_error() -> None:
    # The plant applies the card's calibration error as a rotation vector in each MuJoCo
    # camera frame and a move in the world (plant.sim.variation); at the card's largest
    # errors, orthogonal to the view and adding up, the hole lands where the fit's bound says.
    card = load_card("LED")
    nominal = Plant(card, no_variation(card)).nominal_cameras
    rho, delta = card.variation.camera_rotation_error, card.variation.camera_position_error
    bound = hole_shift_px(nominal[0].fy, card.cameras.distance, delta, rho)
    n = card.cameras.count
    shifts = []
    for a in (-1.0, 1.0):
        for b in (-1.0, 1.0):
            # rotation about the camera's x axis; move along its image y axis (world)
            moves = tuple(tuple(b * delta * cam.rotation[:, 1]) for cam in nominal)
            variation = dataclasses.replace(
                no_variation(card),
                camera_rotation_errors=((a * rho, 0.0, 0.0),) * n,
                camera_position_errors=moves,
            )
            plant = Plant(card, variation)
            for true, nom in zip(plant.true_cameras, nominal, strict=True):
                pixel = true.project(plant.nominal_hole)
                shifts.append(float(np.hypot(pixel[0] - nom.cx, pixel[1] - nom.cy)))
    assert max(shifts) <= bound * (1 + 1e-9)
    assert max(shifts) == pytest.approx(bound, rel=1e-3)
