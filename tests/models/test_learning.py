"""Real learning on rendered simulator data: the compact model generalises to new insertions.

The dataset comes from the simulated cell through ``vsdata build --source sim``
(spiral search, probes centring the success position in the region where the
pins go in, then the paper's sampling around it), so the labels are within a few
microns of the simulator's truth (recorded for evaluation only) and the figures
against them are the model's own accuracy: val (it chose the epoch) and test (the
build's held-out insertion, the deploy figure).  Finally the published model,
loaded from the registry, corrects fresh renders of an insertion it never saw.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from models import Registry, train
from vsdata import load_card

CLEARANCE_MM = 0.3  # LED: 0.8 mm holes, 0.5 mm pins


@pytest.mark.slow
def test_compact_model_learns_the_in_plane_error(sim_root: Path, tmp_path: Path) -> None:
    result = train(sim_root, card="LED", max_epochs=40, progress=False)
    m = result.metrics
    # against the self-supervised labels, on insertions never trained on: the build holds
    # out 2 val and 2 test insertions of 12 (the card's fractions 0.2 and 0.15)
    assert len(result.dataset["val"]) == 2 and len(result.dataset["test"]) == 2
    assert m["val_rmse_mm"] < 0.25 * CLEARANCE_MM, m
    assert m["val_rmse_mm"] < 0.35 * m["val_zero_rmse_mm"], m
    # the deploy figure: the test insertion, which neither training nor selection saw
    assert m["test_rmse_mm"] < 0.25 * CLEARANCE_MM, m
    assert m["test_rmse_mm"] < 0.35 * m["test_zero_rmse_mm"], m
    assert result.passes_gate and m["passes_gate"] is True
    # against the simulator's truth (evaluation only): the same, the labels being centred
    assert m["val_true_rmse_mm"] < 0.25 * CLEARANCE_MM, m
    assert 0.0 < m["val_label_noise_rms_mm"] < 0.01, m
    # the leaky contrast is reported next to it
    assert math.isfinite(m["leaky_val_rmse_mm"]) and m["leaky_val_rmse_mm"] > 0

    # publish, load the exported form from the registry, and servo fresh renders of an
    # insertion the model never saw (another variation seed than the dataset's)
    registry = Registry(tmp_path / "zoo")
    row = registry.publish(result)
    regressor = registry.load(row.ref)
    assert regressor.form == "onnx"
    from plant.sim.physics import Plant
    from plant.sim.variation import sample_variation

    card = load_card("LED")
    plant = Plant(card, sample_variation(card, 987_654))
    try:
        rng = np.random.default_rng(11)
        target = plant.true_success_tcp
        before, after = [], []
        for _ in range(12):
            radius, angle = rng.uniform(0.3e-3, 1.0e-3), rng.uniform(0, 2 * math.pi)
            error = np.array([radius * math.cos(angle), radius * math.sin(angle), 0.0])
            tcp = target - error + np.array([0.0, 0.0, rng.uniform(0.0, 1e-3)])
            plant.reset(start=tcp)
            e = regressor.in_plane_error(plant.crops())
            before.append(np.linalg.norm(error[:2]))
            after.append(np.linalg.norm((error - e)[:2]))
    finally:
        plant.close()
    rms_before = float(np.sqrt(np.mean(np.square(before))) * 1e3)
    rms_after = float(np.sqrt(np.mean(np.square(after))) * 1e3)
    assert rms_after < 0.35 * rms_before, (rms_before, rms_after)
    assert rms_after < 0.5 * CLEARANCE_MM, (rms_before, rms_after)
