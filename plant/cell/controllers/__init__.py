"""Pure controllers of the insertion cell: the same state machines drive the Python plant,
the FMU under an FMI master, and logged bags."""

from plant.cell.controllers._base import RESULT_KEYS, Command, Controller, Observation
from plant.cell.controllers.grid import (
    attempts_bound,
    coverage_radius,
    hex_spacing,
    hex_spiral_nodes,
    plane_basis,
)
from plant.cell.controllers.spiral import SearchResult, SpiralSearch

__all__ = [
    "RESULT_KEYS",
    "Command",
    "Controller",
    "Observation",
    "SearchResult",
    "SpiralSearch",
    "attempts_bound",
    "coverage_radius",
    "hex_spacing",
    "hex_spiral_nodes",
    "plane_basis",
]
