"""The one way the cell loads a servo's model: a regressor and the geometry it was trained with.

:func:`load_servo` reads ``ref`` (``LED@deployed``, ``LED/3``) from a model
registry, sha256-checked, and returns a :class:`ServoModel`: the regressor,
its :class:`~plant.cell.controllers.servo.ServoGeometry` and the resolved
reference.  Every failure — no registry, an unknown reference, a corrupted
file, a model without camera geometry, a model that does not fit the card —
is a :class:`plant.errors.ServoModelError`.  The servo itself is then
:meth:`VisualServo.from_regressor(model.regressor, model.geometry, card, ...)
<plant.cell.controllers.servo.VisualServo.from_regressor>`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from plant.cell.controllers.servo import Regressor, ServoGeometry
from plant.errors import ServoModelError
from vsdata.cards import Card


@dataclass(frozen=True)
class ServoModel:
    """A regressor, the nominal geometry it was trained with, and its resolved reference."""

    regressor: Regressor
    geometry: ServoGeometry
    ref: str  # e.g. "LED/3"
    component: str

    def require_card(self, card: Card) -> None:
        """Raise :class:`ServoModelError` unless the model is one of ``card``'s cell:
        its component, camera count and crop resolution."""
        if self.component and self.component != card.name:
            raise ServoModelError(f"{self.ref} is a model of {self.component}, not of {card.name}")
        cams, r = card.cameras.count, card.cameras.resolution
        if self.geometry.n_cameras != cams or self.geometry.r != r:
            raise ServoModelError(
                f"{self.ref} was trained on {self.geometry.n_cameras} cameras at "
                f"{self.geometry.r} px; card {card.name} has {cams} at {r} px"
            )


def geometry_from_record(record: Mapping[str, Any], r: int, where: str) -> ServoGeometry:
    """The :class:`ServoGeometry` of a model's ``geometry`` metadata record and resolution."""
    try:
        U = np.asarray(record["U"], dtype=np.float64)
        f = np.asarray(record["f"], dtype=np.float64)
        z = np.asarray(record["z"], dtype=np.float64)
    except KeyError as exc:
        raise ServoModelError(f"{where}: camera geometry lacks {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        raise ServoModelError(f"{where}: camera geometry is not numeric: {exc}") from None
    cams = U.shape[0] if U.ndim == 2 else 0
    if U.ndim != 2 or U.shape[1] != 3 or cams < 2 or f.shape != (cams,) or z.shape != (cams,):
        raise ServoModelError(
            f"{where}: camera geometry must be U [cams >= 2, 3], f and z [cams];"
            f" got {U.shape}, {f.shape}, {z.shape}"
        )
    if not (np.all(np.isfinite(U)) and np.all(f > 0) and np.all(z > 0)):
        raise ServoModelError(f"{where}: camera geometry has non-finite or non-positive values")
    if int(r) < 1:
        raise ServoModelError(f"{where}: crop resolution must be >= 1, got {r!r}")
    return ServoGeometry(U=U, f=f, z=z, r=int(r))


def load_servo(ref: str, registry: str | os.PathLike[str] | None) -> ServoModel:
    """The regressor ``ref`` of ``registry`` (None: ``$PEGVS_REGISTRY`` or the default)
    with its servo geometry, every file sha256-checked."""
    from models import Registry
    from models.errors import ModelsError

    try:
        regressor = Registry(registry).load(ref)
    except ModelsError as exc:
        raise ServoModelError(f"{ref}: {exc}") from exc
    record = regressor.metadata.get("geometry")
    if not record:
        raise ServoModelError(f"{regressor.ref} records no camera geometry; retrain it")
    geometry = geometry_from_record(record, regressor.resolution, regressor.ref)
    if geometry.n_cameras != regressor.n_cameras:
        raise ServoModelError(
            f"{regressor.ref}: geometry of {geometry.n_cameras} cameras,"
            f" the network takes {regressor.n_cameras}"
        )
    return ServoModel(regressor, geometry, regressor.ref, regressor.component)
