"""Component cards: the five of the paper load; every problem names the file and the field."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from vsdata import Camera, Card, CardError, crop_geometry, fit_card_cameras, load_card, look_at
from vsdata._camera_fit import (
    MAX_ERROR_CONDITION,
    ROI_STEP,
    camera_positions,
    card_error_condition,
    hole_shift_px,
)
from vsdata.cards import BUILTIN_CARDS, CARDS_ENV
from vsdata.labels import error_from_labels

REPO = Path(__file__).resolve().parents[2]
LED = (REPO / "cards" / "LED.toml").read_text()


@pytest.mark.parametrize("name", BUILTIN_CARDS)
def test_builtin_cards_load(name: str) -> None:
    card = load_card(name)
    assert isinstance(card, Card) and card.name == name
    assert 0.1e-3 <= card.clearance <= 0.6e-3  # sub-millimetre, real-world-like
    assert card.cameras.count >= 2 and card.cameras.crop_side < 0.05
    assert card.pins.positions().shape == (card.pins.count, 2)
    assert len(card.fingerprint()) == 64


def test_cards_differ() -> None:
    cards = [load_card(n) for n in BUILTIN_CARDS]
    assert len({(c.pins.count, c.body.shape, c.body.size) for c in cards}) == len(cards)


def _card(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "X.toml"
    path.write_text(text)
    return path


def _sub(pattern: str, replacement: str, text: str = LED) -> str:
    out, n = re.subn(pattern, replacement, text, count=1, flags=re.MULTILINE)
    assert n == 1, pattern
    return out


def _subs(replacements: dict[str, str], text: str = LED) -> str:
    for pattern, replacement in replacements.items():
        text = _sub(pattern, replacement, text)
    return text


def test_units_become_si(tmp_path: Path) -> None:
    # The same quantities written in other units load to the same SI values as LED's.
    other = _subs(
        {
            r'^diameter = "0.5 mm"$': 'diameter = "0.05 cm"',
            r'^diameter = "0.8 mm".*$': 'diameter = "800 um"',
            r"^max_speed = .*$": 'max_speed = "0.05 m/s"',
            r"^exposure_time = .*$": 'exposure_time = "0.015 s"',
            r"^fovy = .*$": f'fovy = "{math.radians(3.1262)!r} rad"',
        }
    )
    card, led = load_card(_card(tmp_path, other)), load_card("LED")
    assert card.pins.diameter == pytest.approx(led.pins.diameter, rel=1e-12)
    assert card.robot.max_speed == pytest.approx(led.robot.max_speed, rel=1e-12)
    assert card.robot.exposure_time == pytest.approx(led.robot.exposure_time, rel=1e-12)
    assert card.cameras.fovy == pytest.approx(led.cameras.fovy, rel=1e-12)
    # SI: 800 um - 0.05 cm is 0.3 mm, in metres
    assert card.clearance == pytest.approx(800e-6 - 0.05e-2, rel=1e-12)
    assert card.gate_threshold == pytest.approx(card.deploy.gate_fraction * (800e-6 - 0.0005))


CASES = {
    "missing field": (_sub(r"^pitch = .*\n", ""), "pins.pitch", "missing"),
    "wrong unit": (
        _sub(r"^pitch = .*$", 'pitch = "2.54 deg"'),
        "pins.pitch",
        "is an angle, expected a length",
    ),
    "unknown unit": (_sub(r"^pitch = .*$", 'pitch = "2.54 in"'), "pins.pitch", "unknown unit 'in'"),
    "bare number": (_sub(r"^pitch = .*$", "pitch = 2.54"), "pins.pitch", "written with its unit"),
    "wrong type": (_sub(r"^count = 2$", 'count = "two"'), "pins.count", "expected an integer"),
    "bool as int": (_sub(r"^count = 2$", "count = true"), "pins.count", "expected an integer"),
    "negative": (
        _sub(r"^distance = .*$", 'distance = "-200 mm"'),
        "cameras.distance",
        "must be positive",
    ),
    "negative clearance": (
        _sub(r'^diameter = "0.8 mm".*$', 'diameter = "0.4 mm"'),
        "hole.diameter",
        "clearance is -0.100 mm",
    ),
    "unknown key": (_sub(r"^\[pins\]$", "[pins]\ncolor = 1"), "pins.color", "unknown key"),
    "unknown section": (LED + "\n[extras]\nx = 1\n", "extras", "unknown section"),
    "bad choice": (_sub(r'^layout = "row"$', 'layout = "ring"'), "pins.layout", "must be one of"),
    "bad colour": (_sub(r"^colour = \[0.78.*$", "colour = [2, 0, 0]"), "pins.colour", "in 0..1"),
    "coarse centring": (
        _sub(r"^centring_resolution = .*$", 'centring_resolution = "0.2 mm"'),
        "collection.centring_resolution",
        "below half the clearance",
    ),
    "first training beyond the collection": (
        _sub(r"^first_training = 20$", "first_training = 21"),
        "collection.first_training",
        "must not exceed collection.insertions",
    ),
    "first training below a split": (
        _sub(r"^first_training = 20$", "first_training = 2"),
        "collection.first_training",
        "must be at least 3",
    ),
    # The cameras must be able to work (vsdata._camera_fit).
    "crop outgrows the image": (
        _sub(r"^fovy = .*$", 'fovy = "2.8 deg"'),  # a longer focal length: a larger crop
        "cameras.image_size",
        "does not hold the crop",
    ),
    "calibration error moves the hole out": (
        _sub(r"^camera_rotation_error = .*$", 'camera_rotation_error = "0.5 deg"'),
        "cameras.image_size",
        "the calibration error can move the hole",
    ),
    "camera farther off than its distance": (
        _sub(r"^camera_position_error = .*$", 'camera_position_error = "250 mm"'),
        "variation.camera_position_error",
        "not below cameras.distance",
    ),
    "equal azimuths": (
        _sub(r"^azimuths = .*$", 'azimuths = ["-45 deg", "-45 deg"]'),
        "cameras.azimuths",
        "condition number of U in the plane is inf",
    ),
    "opposite azimuths": (
        _sub(r"^azimuths = .*$", 'azimuths = ["-45 deg", "135 deg"]'),
        "cameras.azimuths",
        "(nearly) parallel",
    ),
    "nearly parallel azimuths": (
        _sub(r"^azimuths = .*$", 'azimuths = ["-45 deg", "-60 deg"]'),
        "cameras.azimuths",
        "condition number of U in the plane is 7.6",  # cot(15 deg / 2)
    ),
    "pins below a pixel: resolution": (
        _sub(r"^resolution = .*$", "resolution = 12"),  # 0.5 mm of 8 mm over 12 px: 0.75 px
        "cameras.resolution",
        "spans 0.75 px",
    ),
    "pins below a pixel: crop side": (
        _sub(r"^crop_side = .*$", 'crop_side = "40 mm"'),  # 0.5 mm of 40 mm over 64 px: 0.8 px
        "cameras.resolution",
        "spans 0.80 px of a 64 px crop over cameras.crop_side 40 mm",
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_card_errors_name_file_and_field(tmp_path: Path, case: str) -> None:
    text, field, problem = CASES[case]
    path = _card(tmp_path, text)
    with pytest.raises(CardError) as exc:
        load_card(path)
    message = str(exc.value)
    assert exc.value.field == field and exc.value.source == str(path)
    assert message.startswith(f"{path}: {field}: "), message
    assert problem in message, message
    assert "\n" not in message


def test_not_toml_and_unknown_names(tmp_path: Path) -> None:
    with pytest.raises(CardError, match="not valid TOML"):
        load_card(_card(tmp_path, "[pins\n"))
    with pytest.raises(CardError, match=r"unknown card \(known: .*LED"):
        load_card("NOPE")
    with pytest.raises(CardError, match="no such card file"):
        load_card(tmp_path / "missing.toml")


def test_cards_env_directory_is_searched_first(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "NEW.toml").write_text(LED.replace('name = "LED"', 'name = "NEW"'))
    monkeypatch.setenv(CARDS_ENV, str(tmp_path))
    assert load_card("NEW").name == "NEW"


# --- the cameras' checks, against the camera model -------------------------------------------


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: the rotation by ``angle`` about the unit ``axis``."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    out: np.ndarray = np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)
    return out


def _nominal_camera(card: Card) -> Camera:
    cams = card.cameras
    position = camera_positions(cams.azimuths, cams.elevation, cams.distance)[0]
    width, height = cams.image_size
    return look_at("cam0", position, np.zeros(3), width, height, cams.fovy)


def _perturbed(camera: Camera, rotation: np.ndarray, move: np.ndarray) -> Camera:
    """``camera`` turned by ``rotation`` (in its own frame) and moved by ``move`` (world)."""
    return Camera(
        camera.name,
        camera.width,
        camera.height,
        camera.fx,
        camera.fy,
        camera.cx,
        camera.cy,
        camera.rotation @ rotation,
        camera.position + move,
    )


def _worst_cameras(card: Card) -> list[Camera]:
    """The nominal camera turned and moved by the card's largest errors, both orthogonal to
    the view ray and in the four sign combinations: where the hole moves farthest."""
    nominal = _nominal_camera(card)
    rho, delta = card.variation.camera_rotation_error, card.variation.camera_position_error
    right, down = nominal.rotation[:, 0], nominal.rotation[:, 1]
    return [
        _perturbed(nominal, _rotation(np.array([1.0, 0.0, 0.0]), a * rho), b * delta * down)
        for a in (-1, 1)
        for b in (-1, 1)
    ] + [
        _perturbed(nominal, _rotation(np.array([0.0, 1.0, 0.0]), a * rho), b * delta * right)
        for a in (-1, 1)
        for b in (-1, 1)
    ]


def _hole_shift(camera: Camera, nominal: Camera) -> float:
    pixel = camera.project(np.zeros(3))
    return float(np.hypot(pixel[0] - nominal.cx, pixel[1] - nominal.cy))


@pytest.mark.parametrize("name", BUILTIN_CARDS)
def test_hole_shift_bound_is_the_camera_models_worst_case(name: str) -> None:
    card = load_card(name)
    nominal, var = _nominal_camera(card), card.variation
    bound = hole_shift_px(
        nominal.fy, card.cameras.distance, var.camera_position_error, var.camera_rotation_error
    )
    worst = max(_hole_shift(c, nominal) for c in _worst_cameras(card))
    assert worst == pytest.approx(bound, rel=1e-3)  # reached
    rng = np.random.default_rng(0)
    for _ in range(500):  # and never exceeded by errors drawn in the card's balls
        axis = rng.normal(size=3)
        move = rng.normal(size=3)
        camera = _perturbed(
            nominal,
            _rotation(axis / np.linalg.norm(axis), var.camera_rotation_error * rng.uniform()),
            move / np.linalg.norm(move) * var.camera_position_error * rng.uniform(),
        )
        assert _hole_shift(camera, nominal) <= bound * (1 + 1e-9)


def _with_cameras(fovy_deg: float, side: int, text: str = LED) -> str:
    return _subs(
        {
            r"^fovy = .*$": f'fovy = "{fovy_deg:.12f} deg"',
            r"^image_size = .*$": f"image_size = [{side}, {side}]",
        },
        text,
    )


def test_smallest_image_the_loader_takes_holds_the_worst_shifted_crop(tmp_path: Path) -> None:
    # Keep LED's focal length and shrink the image: the loader takes the image exactly down to
    # the side that holds the crop moved by the camera model's worst shift, plus half a pixel
    # on each side for the bilinear warp.
    led = load_card("LED")
    nominal = _nominal_camera(led)
    focal = nominal.fy
    corners = crop_geometry(nominal, np.zeros(3), [0, 0, -1], led.cameras.crop_side, 64).corners_px
    crop_px = float(np.ptp(corners[:, 0]))
    shift = max(_hole_shift(c, nominal) for c in _worst_cameras(led))
    expected = math.ceil(crop_px + 2 * shift + 1)

    def loads(side: int) -> bool:
        fovy = math.degrees(2 * math.atan(0.5 * side / focal))
        path = tmp_path / f"S{side}.toml"
        path.write_text(_with_cameras(fovy, side))
        try:
            load_card(path)
        except CardError as exc:
            assert exc.field == "cameras.image_size" and exc.source == str(path), exc
            return False
        return True

    sides = range(expected - 6, expected + 6)
    accepted = [side for side in sides if loads(side)]
    assert accepted == list(range(expected, expected + 6))
    assert expected < led.cameras.image_size[0]  # the shipped card has room to spare


def test_error_condition_limit_is_twice_the_perpendicular_error(tmp_path: Path) -> None:
    # The docstring of MAX_ERROR_CONDITION: at the limit the servo's least-squares in-plane
    # error, for the same error on every camera's q, is twice that of perpendicular cameras.
    def rms_error(azimuths_deg: tuple[float, float]) -> float:
        positions = camera_positions(tuple(np.radians(azimuths_deg)), math.radians(35), 0.2)
        l = np.array([0.0, 0.0, -1.0])  # noqa: E741
        views = -positions
        U = np.cross(l, views)
        U /= np.linalg.norm(U, axis=1, keepdims=True)
        noise = np.random.default_rng(1).normal(size=(20000, 2))  # q errors, f = r z: y = q
        e = error_from_labels(noise, U, np.ones(2), np.ones(2), 1)
        return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))

    perpendicular = rms_error((-45.0, -135.0))
    at_limit = rms_error((-45.0, -75.0))  # 30 deg apart
    assert card_error_condition(tuple(np.radians([-45.0, -75.0])), 0.6, 0.2) == pytest.approx(
        MAX_ERROR_CONDITION
    )
    assert at_limit / perpendicular == pytest.approx(2.0, rel=0.02)
    # and the loader draws the line there, on either side of 90 deg
    for apart, ok in ((29.0, False), (31.0, True), (149.0, True), (151.0, False), (90.0, True)):
        path = _card(
            tmp_path, _sub(r"^azimuths = .*$", f'azimuths = ["10 deg", "{10 + apart} deg"]')
        )
        if ok:
            load_card(path)
        else:
            with pytest.raises(CardError) as exc:
                load_card(path)
            assert exc.value.field == "cameras.azimuths"


def test_three_cameras_two_of_them_parallel_still_work(tmp_path: Path) -> None:
    path = _card(tmp_path, _sub(r"^azimuths = .*$", 'azimuths = ["-45 deg", "135 deg", "45 deg"]'))
    assert load_card(path).cameras.count == 3


def test_pins_of_one_pixel_are_the_limit(tmp_path: Path) -> None:
    # LED: a 0.5 mm pin over an 8 mm crop spans r / 16 pixels.
    load_card(_card(tmp_path, _sub(r"^resolution = .*$", "resolution = 16")))
    with pytest.raises(CardError) as exc:
        load_card(_card(tmp_path, _sub(r"^resolution = .*$", "resolution = 15")))
    assert exc.value.field == "cameras.resolution"
    assert "raise the resolution to at least 16 or narrow the crop side to at most 7.5 mm" in str(
        exc.value
    )


@pytest.mark.parametrize("name", BUILTIN_CARDS)
def test_fitted_cameras_hold_the_crop_under_the_worst_error(tmp_path: Path, name: str) -> None:
    card = load_card(name)
    fit = fit_card_cameras(card)
    text = (REPO / "cards" / f"{name}.toml").read_text()
    fitted_text = text
    for line in fit.toml_lines():
        key = line.split(" = ")[0]
        fitted_text = _sub(rf"^{key} = .*$", line, fitted_text)
    fitted = load_card(_card(tmp_path, fitted_text))
    for check in (card, fitted):  # the shipped cameras and the fitted ones
        width, height = check.cameras.image_size
        for camera in _worst_cameras(check):
            corners = crop_geometry(
                camera, np.zeros(3), [0, 0, -1], check.cameras.crop_side, 64
            ).corners_px
            # the crop placed around the hole as the miscalibrated camera sees it lies within
            # the image's outermost pixel centres: the warp repeats no border pixel
            assert corners.min() >= 0 and corners[:, 0].max() <= width - 1, (check.name, corners)
            assert corners[:, 1].max() <= height - 1
    # the fitted crop spans at least one image pixel per sample of the oversampled warp
    nominal = _nominal_camera(fitted)
    corners = crop_geometry(nominal, np.zeros(3), [0, 0, -1], card.cameras.crop_side, 64).corners_px
    assert np.ptp(corners[:, 0]) >= card.cameras.resolution * card.cameras.oversample
    # and one ROI step less at that focal length no longer holds it
    side = fit.image_size[0] - ROI_STEP
    smaller = _with_cameras(math.degrees(2 * math.atan(0.5 * side / nominal.fy)), side, fitted_text)
    with pytest.raises(CardError, match="does not hold the crop"):
        load_card(_card(tmp_path, smaller))


def test_fit_keeps_a_cards_density_when_asked() -> None:
    # At the shipped cards' own pixel density the fit needs no larger image than theirs.
    for name in BUILTIN_CARDS:
        card = load_card(name)
        nominal = _nominal_camera(card)
        crop_px = nominal.fy * card.cameras.crop_side / card.cameras.distance
        fit = fit_card_cameras(card, crop_pixels=crop_px)
        assert fit.image_size[0] <= card.cameras.image_size[0], name
        assert fit.crop_px >= crop_px * (1 - 1e-9)


def test_camera_checks_can_be_skipped_for_the_fit(tmp_path: Path) -> None:
    path = _card(tmp_path, _sub(r"^fovy = .*$", 'fovy = "2.0 deg"'))
    with pytest.raises(CardError):
        load_card(path)
    card = load_card(path, check_cameras=False)
    fitted_text = path.read_text()
    for line in fit_card_cameras(card).toml_lines():
        fitted_text = _sub(rf"^{line.split(' = ')[0]} = .*$", line, fitted_text)
    assert load_card(_card(tmp_path, fitted_text)).name == "LED"


def test_a_card_from_before_the_test_split_loads_with_the_default_share(tmp_path: Path) -> None:
    """Cards written before ``test_fraction`` existed (and those inside FMUs exported then)."""
    text = (REPO / "cards" / "LED.toml").read_text()
    old = re.sub(r"(?m)^test_fraction = .*\n", "", text)
    assert old != text
    (tmp_path / "OLD.toml").write_text(old.replace('name = "LED"', 'name = "OLD"'))
    card = load_card(tmp_path / "OLD.toml")
    assert card.training.test_fraction == 0.1
    assert load_card("LED").training.test_fraction != 0.1  # the field, where given, wins
