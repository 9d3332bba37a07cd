"""The deploy gate's rule, in one place: the test figure against the card's threshold.

The pose regressor's gate (:func:`pose_gate`) is here too: the lateral RMSE (mm) and the
rotation RMSE (degrees) of the fine draw's test views against the card's
``[eye_in_hand]`` thresholds (see :mod:`models.pose`).

The figure is the in-plane RMSE (mm) on the ``test`` insertions, which neither
training nor the choice of the best epoch saw, measured once after training.
The ``val`` figure chose the epoch, so it is biased low: it is reported beside
the test figure, never gated on.  A model with no test figure (trained on a
split without test insertions) does not pass: the gate refuses it rather than
fall back to the selection figure; ``promote --force`` is the recorded way past.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from models.errors import TrainingError

if TYPE_CHECKING:
    from vsdata.cards import Card

GATE_SPLIT = "test"
DOFS = (4, 6)  # the pose gate's rotation: rz (4-DOF) or the whole rotation (6-DOF)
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


# --- the pose regressor's gate (models.pose) ---------------------------------------
@dataclass(frozen=True)
class PoseGate:
    """The pose gate's decision on a set of figures (see the module docstring)."""

    lateral_mm: float | None
    rotation_deg: float | None  # the 6-DOF rotation (dof 6) or rz (dof 4)
    translation_threshold_mm: float
    rotation_threshold_deg: float
    dof: int
    passed: bool
    passed_4dof: bool
    passed_6dof: bool


def pose_gate(
    figures: dict[str, float], translation_mm: float, rotation_deg: float, dof: int = 6
) -> PoseGate:
    """The gate on a figures record (no figures: never passes)."""
    if dof not in DOFS:
        raise TrainingError(f"dof must be 4 or 6, got {dof!r}")

    def ok(rotation_key: str) -> bool:
        lateral, rot = figures.get("lateral_rmse_mm"), figures.get(rotation_key)
        return (
            lateral is not None
            and rot is not None
            and math.isfinite(lateral)
            and math.isfinite(rot)
            and lateral < translation_mm
            and rot < rotation_deg
        )

    rot_key = "rotation_rmse_deg" if dof == 6 else "rz_rmse_deg"
    return PoseGate(
        lateral_mm=figures.get("lateral_rmse_mm"),
        rotation_deg=figures.get(rot_key),
        translation_threshold_mm=translation_mm,
        rotation_threshold_deg=rotation_deg,
        dof=dof,
        passed=ok(rot_key),
        passed_4dof=ok("rz_rmse_deg"),
        passed_6dof=ok("rotation_rmse_deg"),
    )


def card_gate(card: Card) -> tuple[float, float]:
    """The card's pose gate: lateral RMSE (mm) and rotation RMSE (degrees)."""
    eye = card.eye_in_hand
    if eye is None:
        raise TrainingError(f"card {card.name!r} has no [eye_in_hand] section (no pose gate)")
    return eye.gate_translation * 1e3, math.degrees(eye.gate_rotation)
