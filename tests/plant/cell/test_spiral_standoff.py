"""The spiral's stand-off grows with the board's height range: the part never reaches a
board that sits higher than nominal at the fast descent's speed."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from plant import Plant
from plant.cell.controllers import SpiralSearch
from plant.cell.controllers.spiral import DESCENT_SPEED, GUARD_HEIGHT
from plant.cell.loop import run_controller
from plant.sim import conditions as cond
from plant.sim.variation import no_variation
from vsdata.cards import load_card


def _first_contact_speed(height_range: float | None, dz: float) -> tuple[float, float]:
    """Speed along l when the part first touches a board raised by ``dz``, and the peak force."""
    card = load_card("LED")
    v = dataclasses.replace(no_variation(card), board_height=dz, world=cond.parse_world("height"))
    plant = Plant(card, v)
    # off the hole by 0.5 mm: every attempt lands on the surface
    centre = plant.nominal_hole + np.array([0.5e-3, 0.0, 0.0])
    search = SpiralSearch.from_card(
        card, centre, plant.l, search_radius=0.1e-3, height_range=height_range
    )
    start = centre - card.robot.approach_height * plant.l
    outcome = run_controller(plant, search, start=start, record=True, max_time=5.0)
    tr = outcome.trajectory
    assert tr is not None
    touching = np.flatnonzero(tr.force > 0.05)
    assert touching.size, "the part never touched the board"
    i = int(touching[0])
    speed = float((tr.tcp[i - 1, 2] - tr.tcp[i, 2]) / (tr.t[i] - tr.t[i - 1]))
    plant.close()
    return speed, float(tr.force.max())


def test_from_card_raises_the_guard_by_the_height_range() -> None:
    card = load_card("LED")
    h = card.conditions.height
    s = SpiralSearch.from_card(card, np.zeros(3))  # default: the card's whole range
    guard = GUARD_HEIGHT if card.robot.guard_height is None else card.robot.guard_height
    assert s.guard_height == pytest.approx(guard + h)
    assert s.hop_height == pytest.approx(card.robot.approach_height + h)
    assert s.descent_depth == pytest.approx(card.hole.board_thickness + h)
    clean = SpiralSearch.from_card(card, np.zeros(3), height_range=0.0)
    assert clean.guard_height == guard  # the clean world: the card's stand-off alone
    assert clean.hop_height == card.robot.approach_height
    plant = Plant(card, world="height:0.5")
    assert plant.board_height_range == pytest.approx(0.5 * h)


def test_the_highest_board_is_met_at_the_guarded_speed() -> None:
    card = load_card("LED")
    h = card.conditions.height
    speed, peak = _first_contact_speed(None, h)  # the card's range, the board at its top
    assert speed <= 1.2 * DESCENT_SPEED
    assert peak < 10.0
    # the same board with a search that ignores the height error: met while still braking
    # from the fast descent (sqrt(2 a 0.1 mm) = 10 mm/s), with a harder impact
    fast, fast_peak = _first_contact_speed(0.0, h)
    assert fast > 3 * DESCENT_SPEED
    assert fast_peak > peak
