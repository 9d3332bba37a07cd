"""The optional ``[eye_in_hand]`` section and ``[robot]`` angular limits of a card."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from vsdata.cards import load_card, resolve_card_path
from vsdata.errors import CardError

LED = resolve_card_path("LED").read_text(encoding="utf-8")


def _card(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "X.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_led_has_an_eye_in_hand_camera_and_the_others_load_without() -> None:
    eye = load_card("LED").eye_in_hand
    assert eye is not None
    assert eye.fovy == pytest.approx(math.radians(60)) and eye.height == pytest.approx(0.2)
    assert eye.offset == pytest.approx((0.0, 0.08, 0.1)) and eye.resolution == 128
    assert (eye.keypoints, eye.learning_rate, eye.warmup_epochs) == (32, pytest.approx(3e-3), 1)
    assert load_card("PH").eye_in_hand is None
    assert load_card("PH").robot.max_angular_speed == pytest.approx(math.radians(30))


def test_robot_angular_limits(tmp_path: Path) -> None:
    text = LED.replace(
        'contact_force = "2 N"', 'contact_force = "2 N"\nmax_angular_speed = "45 deg/s"'
    )
    assert load_card(_card(tmp_path, text)).robot.max_angular_speed == pytest.approx(math.pi / 4)
    bad = LED.replace(
        'contact_force = "2 N"', 'contact_force = "2 N"\nmax_angular_speed = "45 mm/s"'
    )
    with pytest.raises(CardError, match=r"robot\.max_angular_speed"):
        load_card(_card(tmp_path, bad))


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ('fovy = "60 deg"\nimage', 'fovy = "150 deg"\nimage', "eye_in_hand.fovy"),
        ("image_size = [384, 384]", "image_size = [384, 256]", "eye_in_hand.image_size"),
        ("resolution = 128\nheight", "resolution = 512\nheight", "eye_in_hand.resolution"),
        ('height = "200 mm"', 'height = "100.5 mm"', "eye_in_hand.height"),
        (
            'offset = ["0 mm", "80 mm", "100 mm"]',
            'offset = ["0 mm", "80 mm"]',
            "eye_in_hand.offset",
        ),
        ('yaw = "0 deg"\n', "", "eye_in_hand.yaw"),
        ('yaw = "0 deg"\n', 'yaw = "0 deg"\nzoom = 2\n', "eye_in_hand.zoom"),
        ("keypoints = 32", "keypoints = -1", "eye_in_hand.keypoints"),
        ("keypoints = 32", "keypoints = 3.5", "eye_in_hand.keypoints"),
        ("learning_rate = 3e-3", "learning_rate = 2.0", "eye_in_hand.learning_rate"),
        ("warmup_epochs = 1", "warmup_epochs = -1", "eye_in_hand.warmup_epochs"),
    ],
)
def test_bad_eye_in_hand(tmp_path: Path, old: str, new: str, field: str) -> None:
    section = LED[LED.index("[eye_in_hand]") :]
    assert old in section
    text = LED[: LED.index("[eye_in_hand]")] + section.replace(old, new, 1)
    with pytest.raises(CardError, match=field.replace(".", r"\.")):
        load_card(_card(tmp_path, text))
