"""Summary statistics of a dataset's values and their one-line text histogram, for
``vsdata inspect`` of either kind of dataset."""

from __future__ import annotations

from typing import Any

import numpy as np

_BARS = " ▁▂▃▄▅▆▇█"


def stats(values: np.ndarray, bins: int = 12) -> dict[str, Any]:
    """min / mean / max / std and a histogram (``bins`` equal bins over [min, max])."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        return {"count": 0}
    lo, hi = float(v.min()), float(v.max())
    counts, edges = np.histogram(v, bins=bins, range=(lo, hi if hi > lo else lo + 1e-12))
    return {
        "count": int(v.size),
        "min": lo,
        "mean": float(v.mean()),
        "max": hi,
        "std": float(v.std()),
        "histogram": {"counts": counts.tolist(), "edges": edges.tolist()},
    }


def sparkline(counts: list[int]) -> str:
    """A one-line text histogram (block characters scaled to the largest bin)."""
    top = max(counts) if counts else 0
    if top == 0:
        return ""
    return "".join(_BARS[0 if c == 0 else max(1, round(8 * c / top))] for c in counts)
