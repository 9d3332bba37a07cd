"""Centring the label position by probing, on the real plant of every card."""

from __future__ import annotations

import numpy as np
import pytest

from plant.cell.loop import run_controller
from plant.sim.physics import Plant
from plant.sim.variation import sample_variation
from plant.workflows.centring import centre_success, probe_steps
from plant.workflows.collect import (
    SEARCH_CONTROL_PERIOD,
    SEARCH_GUARD_HEIGHT,
    SEARCH_HOP_HEIGHT,
    collection_search,
    insertion_seed,
    search_estimate,
)
from vsdata.cards import load_card

CARDS = ("PH", "LED", "C1", "DSUB", "C2")


@pytest.mark.slow
@pytest.mark.parametrize("name", CARDS)
def test_probing_finds_the_centre_of_the_insertable_region(name: str) -> None:
    card = load_card(name)
    seed = insertion_seed(7, 0)
    plant = Plant(card, sample_variation(card, seed), seed=seed)
    try:
        search = collection_search(card, search_estimate(card, plant), plant.l)
        outcome = run_controller(plant, search, control_period=SEARCH_CONTROL_PERIOD, record=False)
        assert outcome.success and outcome.success_position is not None
        raw = outcome.success_position
        centring = centre_success(
            plant, card, raw, hop_height=SEARCH_HOP_HEIGHT, guard_height=SEARCH_GUARD_HEIGHT
        )
        truth = plant.true_success_tcp
        before = np.linalg.norm((raw - truth)[:2])
        after = np.linalg.norm((centring.position - truth)[:2])
        # Within a few resolutions of the pins' centre (bent pins shift the region's centre
        # off it by microns), and never worse than the search's own position.
        assert after < 3 * card.collection.centring_resolution, (before, after)
        assert after <= before + 1e-6
        assert centring.probes == 2 * len(centring.chords) * probe_steps(card)
        assert centring.sim_seconds > 0
        # The last chord runs through the centre: about a clearance long.
        minus, plus = centring.chords[-1]
        assert 0.7 * card.clearance < minus + plus < 1.05 * card.clearance
        # The pins are out of the holes and the label lies on the contact plane.
        assert not plant.inserted
        assert abs(float((centring.position - raw) @ plant.l)) < 1e-12
    finally:
        plant.close()
