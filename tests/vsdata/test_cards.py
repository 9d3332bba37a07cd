"""Component cards: the five of the paper load; every problem names the file and the field."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from vsdata import Card, CardError, load_card
from vsdata.cards import BUILTIN_CARDS, CARDS_ENV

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


def test_units_become_si() -> None:
    card = load_card("LED")
    assert card.pins.diameter == pytest.approx(0.5e-3)
    assert card.robot.max_speed == pytest.approx(0.05)
    assert card.cameras.fovy == pytest.approx(3.1262 * 3.141592653589793 / 180)


def _card(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "X.toml"
    path.write_text(text)
    return path


def _sub(pattern: str, replacement: str) -> str:
    out, n = re.subn(pattern, replacement, LED, count=1, flags=re.MULTILINE)
    assert n == 1, pattern
    return out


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
