"""The deploy gate's rule, in one place: the test figure against the card's threshold.

The figure is the in-plane RMSE (mm) on the ``test`` insertions, which neither
training nor the choice of the best epoch saw, measured once after training.
The ``val`` figure chose the epoch, so it is biased low: it is reported beside
the test figure, never gated on.  A model with no test figure (trained on a
split without test insertions) does not pass: the gate refuses it rather than
fall back to the selection figure; ``promote --force`` is the recorded way past.
"""

from __future__ import annotations

import math
from typing import Any

GATE_SPLIT = "test"
GATE_METRIC = "test_rmse_mm"

NO_TEST_FIGURE = (
    "no test figure: it was trained on a split without test insertions, and the val figure"
    " chose its best epoch, so it cannot also decide the gate"
)
NO_TEST_HINT = (
    "store a test split (vsdata split DIR --val 0.2 --test 0.1) and retrain,"
    " or promote with --force (recorded)"
)


def figure(metrics: dict[str, Any]) -> float | None:
    """The gate figure of a metrics record (mm), or None where it has none."""
    value = metrics.get(GATE_METRIC)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return None
    return float(value)


def passes(figure_mm: float | None, threshold_mm: float) -> bool:
    """Whether a gate figure is strictly below the threshold (no figure: never)."""
    return figure_mm is not None and figure_mm < threshold_mm
