"""The faster guarded descent on the plant: each lever (in-hole speed, declared depth,
direct descent) a setting, each one faster, the contact-force stop kept, and a declared
insertion checked against the plant's own depth."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from plant import Plant
from plant.cell.controllers import SpiralSearch
from plant.cell.controllers.spiral import GUARD_HEIGHT
from plant.cell.loop import VERIFY_DEPTH, Outcome, run_controller
from plant.sim import conditions as cond
from plant.sim.variation import no_variation
from vsdata.cards import CardError, load_card


def _insert(start_height: float, dz: float = 0.0, off: float = 0.0, **options: object) -> Outcome:
    """One search on the clean LED plant (the board ``dz`` below nominal) from
    ``start_height`` above the hole, ``off`` beside it."""
    card = load_card("LED")
    v = no_variation(card)
    if dz:
        v = dataclasses.replace(v, board_height=-dz, world=cond.parse_world("height"))
    plant = Plant(card, v)
    centre = plant.nominal_hole + np.array([off, 0.0, 0.0])
    start = centre - plant.l * start_height
    plant.reset(start)
    levers: dict[str, object] = {  # the descent of before, unless the test turns one on
        "guard_height": GUARD_HEIGHT,
        "in_hole_speed": None,
        "declare_depth": None,
        "direct_descent": False,
    }
    levers.update(options)
    search = SpiralSearch.from_card(
        card, centre, plant.l, height_range=0.0, search_radius=0.1e-3, **levers
    )
    outcome = run_controller(plant, search, start=start, record=True, max_time=5.0)
    outcome.info["depth"] = plant.insertion_depth
    plant.close()
    return outcome


def test_each_lever_inserts_faster() -> None:
    base = _insert(0.5e-3)
    assert base.success and base.attempts == 1 and not base.info["declared"]
    times = {"base": base.time.total}
    for name, options in {
        "in_hole": {"in_hole_speed": 20e-3},
        "declare": {"declare_depth": 0.2e-3},
        "direct": {"direct_descent": True},
        "stand_off": {"guard_height": 0.05e-3},
    }.items():
        o = _insert(0.5e-3, **options)
        assert o.success and o.attempts == 1, name
        assert o.trajectory is not None and o.trajectory.force.max() < 1.0  # free in the hole
        times[name] = o.time.total
        assert times[name] < times["base"] - 0.03, (name, times)
    declared = _insert(0.5e-3, declare_depth=0.2e-3)
    assert declared.info["declared"] and declared.info["verified"]
    assert declared.info["depth"] == pytest.approx(0.2e-3, abs=10e-6)


def test_the_contact_force_still_stops_a_descent_on_the_surface() -> None:
    # beside the hole: every attempt stands on the board, none is declared
    o = _insert(0.5e-3, off=0.5e-3, in_hole_speed=20e-3, declare_depth=0.2e-3, guard_height=5e-5)
    assert not o.success
    assert o.info["contacts"] == o.attempts and not o.info["declared"]
    assert o.trajectory is not None and o.trajectory.force.max() < 15.0


def test_a_declared_insertion_the_plant_does_not_confirm_fails() -> None:
    # the board sits 0.3 mm lower than the search allows for: the part passes the declared
    # depth in free air, and the plant's depth sensor says the pins are not in
    o = _insert(0.8e-3, dz=0.3e-3, off=0.5e-3, declare_depth=0.2e-3)
    assert o.info["declared"]
    assert not o.info["verified"] and o.info["verified_depth"] < VERIFY_DEPTH
    assert not o.success


_LEVER_KEYS = ("guard_height", "in_hole_speed", "entry_depth", "declare_depth", "direct_descent")


def test_the_card_sets_the_levers(tmp_path: Path) -> None:
    shipped = load_card("LED").path.read_text()
    text = "\n".join(  # the card without the levers: the descent of before
        line for line in shipped.splitlines() if line.split("=")[0].strip() not in _LEVER_KEYS
    )
    levers = (
        'contact_force = "2 N"\nguard_height = "0.05 mm"\nin_hole_speed = "20 mm/s"\n'
        'entry_depth = "0.1 mm"\ndeclare_depth = "0.2 mm"\ndirect_descent = true'
    )
    path = tmp_path / "LED.toml"
    path.write_text(text.replace('contact_force = "2 N"', levers, 1))
    card = load_card(path)
    s = SpiralSearch.from_card(card, np.zeros(3), height_range=0.3e-3)
    assert s.guard_height == pytest.approx(0.35e-3)
    assert s.in_hole_speed == pytest.approx(20e-3)
    assert s.declare_depth == pytest.approx(0.2e-3) and s.board_range == pytest.approx(0.3e-3)
    assert s.direct_descent
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "LED.toml").write_text(text)
    old = SpiralSearch.from_card(load_card(tmp_path / "old" / "LED.toml"), np.zeros(3))
    assert old.in_hole_speed is None and old.declare_depth is None and not old.direct_descent
    assert old.guard_height == pytest.approx(GUARD_HEIGHT + old.board_range)
    path.write_text(
        text.replace('contact_force = "2 N"', 'contact_force = "2 N"\ndeclare_depth = "2 mm"', 1)
    )
    with pytest.raises(CardError, match="declare_depth"):
        load_card(path)
