"""The optional ``[conditions]`` section of a card (the plant's disturbances)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from vsdata.cards import BUILTIN_CARDS, ConditionRanges, load_card
from vsdata.errors import CardError


def _card(tmp_path: Path, conditions: str, base: str = "LED") -> Path:
    text = load_card(base).path.read_text()
    text = text[: text.index("[conditions]")] + conditions
    path = tmp_path / f"X{abs(hash(conditions)) % 10**6}.toml"
    path.write_text(text)
    return path


def test_the_shipped_cards_have_realistic_ranges() -> None:
    for name in BUILTIN_CARDS:
        c = load_card(name).conditions
        assert 0 < c.yaw <= math.radians(1.5) and c.tilt == pytest.approx(math.radians(0.5))
        assert c.height == pytest.approx(0.3e-3) and 0 < c.occluders <= 0.15
        assert c.lights > 0 and c.shadows > 0 and c.clutter > 0
        assert c.noise.read > 0 and 0 < c.noise.defocus <= 1


def test_absent_means_every_range_zero(tmp_path: Path) -> None:
    card = load_card(_card(tmp_path, ""))
    assert card.conditions == ConditionRanges() and not card.conditions.any


def test_keys_are_optional(tmp_path: Path) -> None:
    card = load_card(_card(tmp_path, '[conditions]\nyaw = "1 deg"\n[conditions.noise]\nread = 2\n'))
    assert card.conditions.yaw == pytest.approx(math.radians(1.0))
    assert card.conditions.height == 0.0 and card.conditions.noise.read == 2.0
    assert card.conditions.noise.shot == 0.0


@pytest.mark.parametrize(
    ("section", "field", "problem"),
    [
        ("[conditions]\nglare = 1\n", "conditions.glare", "unknown key"),
        ('[conditions]\nyaw = "1 mm"\n', "conditions.yaw", ""),
        ('[conditions]\nheight = "-0.1 mm"\n', "conditions.height", "non-negative"),
        ("[conditions]\noccluders = 0.9\n", "conditions.occluders", "[0.0, 0.5]"),
        ("[conditions]\nclutter = 2.5\n", "conditions.clutter", "integer"),
        ("[conditions]\nclutter = 40\n", "conditions.clutter", "at most 12"),
        ('[conditions]\nyaw = "20 deg"\n', "conditions.yaw", "at most 10 deg"),
        ("[conditions.noise]\nblur = 1\n", "conditions.noise.blur", "unknown key"),
        ("[conditions.noise]\ndefocus = 2\n", "conditions.noise.defocus", "[0.0, 1.0]"),
        ('[conditions]\nheight = "0.9 mm"\n', "conditions.height", "approach height"),
    ],
)
def test_bad_conditions_name_the_field(
    tmp_path: Path, section: str, field: str, problem: str
) -> None:
    with pytest.raises(CardError) as err:
        load_card(_card(tmp_path, section))
    assert err.value.field == field and problem in err.value.problem


def test_a_yaw_that_turns_the_pins_out_of_their_holes_is_refused(tmp_path: Path) -> None:
    # PH: four pins over 6 mm, clearance 0.36 mm: 2 deg moves the outer ones by 0.105 mm
    with pytest.raises(CardError, match="the part could not insert") as err:
        load_card(_card(tmp_path, '[conditions]\nyaw = "2 deg"\n', base="PH"))
    assert err.value.field == "conditions.yaw"
    load_card(_card(tmp_path, '[conditions]\nyaw = "1.5 deg"\n', base="PH"))
