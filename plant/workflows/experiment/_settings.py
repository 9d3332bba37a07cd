"""What every trial of one experiment run shares."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from plant.cell.controllers.servo import SERVO_HEIGHT
from plant.cell.loop import DEFAULT_MAX_TIME
from plant.errors import ExperimentError


@dataclass(frozen=True)
class ExperimentSettings:
    """Trials per card, the draws and the controllers' settings of a run (SI units)."""

    trials: int = 20
    initial_error_radius: float = 1e-3
    n_iters: int = 3
    tolerance: float = 0.1e-3
    seed: int = 0
    inference_time: float | None = None  # None: charge the measured forward-pass time
    max_time: float = DEFAULT_MAX_TIME
    control_period: float = 0.005  # the controllers tick at 200 Hz, a robot interface's rate
    servo_height: float = SERVO_HEIGHT
    world: str = "default"  # the world of conditions of every trial (plant.sim.conditions)

    def __post_init__(self) -> None:
        from plant.errors import ConditionsError
        from plant.sim.conditions import parse_world

        problems = []
        try:
            parse_world(self.world)
        except ConditionsError as exc:
            problems.append(str(exc))
        if self.trials < 1:
            problems.append(f"trials must be >= 1, got {self.trials}")
        if self.n_iters < 1:
            problems.append(f"n_iters must be >= 1, got {self.n_iters}")
        if self.seed < 0:
            problems.append(f"seed must be >= 0, got {self.seed}")
        if not self.initial_error_radius >= 0:
            problems.append(f"initial_error_radius must be >= 0, got {self.initial_error_radius}")
        for name in ("tolerance", "max_time", "control_period", "servo_height"):
            value = getattr(self, name)
            if not value > 0:
                problems.append(f"{name} must be > 0, got {value}")
        if self.inference_time is not None and not self.inference_time >= 0:
            problems.append(f"inference_time must be >= 0, got {self.inference_time}")
        if problems:
            raise ExperimentError("; ".join(problems))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return asdict(self)


_SCALE = {"mm": 1e3, "mm/s": 1e3, "mm/s²": 1e3, "ms": 1e3, "s": 1.0, "N": 1.0, "deg": 1.0}


def quantity(value: float, unit: str) -> str:
    """``value`` (SI) in ``unit``, to 4 significant digits: ``quantity(3e-3, "mm/s")`` is
    ``"3 mm/s"``."""
    return f"{value * _SCALE[unit]:.4g} {unit}"
