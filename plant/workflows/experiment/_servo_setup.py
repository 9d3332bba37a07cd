"""Loading the deployed regressor of a component and the servo geometry it was trained with."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

import numpy as np

from plant.errors import ExperimentError
from plant.workflows.experiment._run import ServoGeometry

if TYPE_CHECKING:
    from models import Regressor


def load_servo_model(
    component: str, registry: str | os.PathLike[str] | None, alias: str = "deployed"
) -> tuple[Regressor, ServoGeometry]:
    """``(regressor, geometry)`` of ``component@alias`` from the registry, sha256-checked."""
    from models import Registry

    regressor = Registry(registry).load(f"{component}@{alias}")
    geometry = regressor.metadata.get("geometry")
    if not geometry:
        raise ExperimentError(f"{regressor.ref} records no camera geometry; retrain it")
    return regressor, ServoGeometry(
        U=np.asarray(geometry["U"], dtype=np.float64),
        f=np.asarray(geometry["f"], dtype=np.float64),
        z=np.asarray(geometry["z"], dtype=np.float64),
        r=regressor.resolution,
    )
