"""Exceptions of the plant: one type per kind of problem, each with a precise message.

The ``vsplant`` CLI turns every :class:`PlantError` into one line on stderr and exit code 2.
"""

from __future__ import annotations


class PlantError(Exception):
    """Base of every error raised by :mod:`plant`."""


class ModelBuildError(PlantError):
    """The MJCF generated from a card does not compile or is inconsistent."""


class SimulationError(PlantError):
    """MuJoCo reported an error or the simulation became unstable."""


class ControllerError(PlantError):
    """A controller was configured or driven inconsistently."""


class FmuBuildError(PlantError):
    """Building the FMU failed (no compiler, compile or link error)."""


class FmuError(PlantError):
    """An FMU could not be loaded or co-simulated."""


class BagError(PlantError):
    """A ROS bag is missing, truncated, corrupted or lacks what is needed."""


class ExperimentError(PlantError):
    """An experiment could not be set up or run."""


class ServoModelError(PlantError):
    """A servo's model could not be loaded (registry, integrity, reference) or does not fit
    the cell (no camera geometry, another component, other cameras or resolution)."""


class TrainerOutputError(ExperimentError):
    """The configure loop's trainer (``vszoo train --json``) reported something it cannot read."""


class ConditionsError(PlantError):
    """A world of conditions is malformed: an unknown condition or world name, a strength
    that is not a number in [0, 1], a condition given twice."""
