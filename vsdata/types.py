"""Array type aliases shared by every package of pegvs (one definition, imported everywhere)."""

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
"""Positions, offsets and geometry: float64 arrays, SI units (metres, radians)."""
