"""Parsing of quantities written with units in cards ("0.9 mm", "45 deg") into SI floats."""

from __future__ import annotations

import math
import re

LENGTH = "length"
ANGLE = "angle"
TIME = "time"
SPEED = "speed"
ACCELERATION = "acceleration"
FORCE = "force"
ANGULAR_SPEED = "angular speed"
ANGULAR_ACCELERATION = "angular acceleration"

# unit symbol -> (dimension, factor to SI)
_UNITS: dict[str, tuple[str, float]] = {
    "m": (LENGTH, 1.0),
    "cm": (LENGTH, 1e-2),
    "mm": (LENGTH, 1e-3),
    "um": (LENGTH, 1e-6),
    "µm": (LENGTH, 1e-6),
    "deg": (ANGLE, math.pi / 180.0),
    "rad": (ANGLE, 1.0),
    "s": (TIME, 1.0),
    "ms": (TIME, 1e-3),
    "m/s": (SPEED, 1.0),
    "mm/s": (SPEED, 1e-3),
    "m/s2": (ACCELERATION, 1.0),
    "mm/s2": (ACCELERATION, 1e-3),
    "N": (FORCE, 1.0),
    "deg/s": (ANGULAR_SPEED, math.pi / 180.0),
    "rad/s": (ANGULAR_SPEED, 1.0),
    "deg/s2": (ANGULAR_ACCELERATION, math.pi / 180.0),
    "rad/s2": (ANGULAR_ACCELERATION, 1.0),
}

_QUANTITY = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([^\s\d].*?)\s*$")


class UnitError(ValueError):
    """A quantity string is malformed or has a unit of the wrong dimension."""


def _article(word: str) -> str:
    return "an" if word[0] in "aeiou" else "a"


def units_of(dimension: str) -> list[str]:
    """The unit symbols accepted for a dimension, for error messages."""
    return [u for u, (dim, _) in _UNITS.items() if dim == dimension and u != "µm"]


def parse_quantity(value: object, dimension: str) -> float:
    """Return ``value`` (a string like ``"0.9 mm"``) in SI units of ``dimension``.

    A bare number is refused: a card states its units, so "0.9" cannot be
    misread as metres when millimetres were meant.
    """
    if isinstance(value, bool) or not isinstance(value, str):
        raise UnitError(
            f"expected {_article(dimension)} {dimension} written with its unit,"
            f' e.g. "1.5 {units_of(dimension)[0]}",'
            f" got {value!r}"
        )
    match = _QUANTITY.match(value)
    if match is None:
        raise UnitError(f"cannot read {value!r} as a number followed by a unit")
    number, unit = float(match.group(1)), match.group(2)
    if unit not in _UNITS:
        raise UnitError(
            f"unknown unit {unit!r} in {value!r}; {_article(dimension)} {dimension} takes one of "
            + ", ".join(units_of(dimension))
        )
    dim, factor = _UNITS[unit]
    if dim != dimension:
        raise UnitError(
            f"{value!r} is {_article(dim)} {dim}, expected {_article(dimension)} {dimension} ("
            + ", ".join(units_of(dimension))
            + ")"
        )
    return number * factor
