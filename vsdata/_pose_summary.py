"""What ``vsdata inspect`` reports of a pose dataset: views per draw and split, the label
spread per DOF (mm and degrees) and the reference camera."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from vsdata._histogram import sparkline, stats
from vsdata._pose_store import PoseDataset

DOFS = ("tx", "ty", "tz", "rx", "ry", "rz")


def summarise_pose(dataset: PoseDataset) -> dict[str, Any]:
    """JSON-ready summary (``"task": "pose"``)."""
    info = dataset.info
    labels = np.asarray(dataset.labels, dtype=np.float64)
    scale = np.array([1e3] * 3 + [math.degrees(1.0)] * 3)  # mm, deg
    per_draw = {}
    for k, draw in enumerate(info.draws):
        rows = labels[dataset.draw == k] * scale
        per_draw[draw["name"]] = {
            "views": len(rows),
            "sigma_drawn": [s * c for s, c in zip(draw["sigma"], scale, strict=True)],
            "labels": {dof: stats(rows[:, j]) for j, dof in enumerate(DOFS)},
        }
    return {
        "path": str(dataset.root),
        "task": "pose",
        "component": info.component,
        "source": info.source,
        "views": len(dataset),
        "resolution": info.resolution,
        "reference": {"width": info.camera.width, "height": info.camera.height},
        "plane": {"n": info.n.tolist(), "d": info.d},
        "draws": per_draw,
        "splits": {k: len(v) for k, v in dataset.splits.items()},
        "units": "labels in mm (tx, ty, tz) and degrees (rx, ry, rz: thetau)",
        "fingerprint": dataset.fingerprint(),
    }


def render_pose(summary: dict[str, Any]) -> str:
    """The text form of :func:`summarise_pose`."""
    ref = summary["reference"]
    lines = [
        f"{summary['path']}: pose dataset of {summary['component']} ({summary['source']}),"
        f" {summary['views']} views of {summary['resolution']} px from a"
        f" {ref['width']}x{ref['height']} reference,"
        f" plane d = {summary['plane']['d'] * 1e3:.1f} mm",
        "splits: " + (", ".join(f"{k} {v}" for k, v in summary["splits"].items()) or "none"),
    ]
    for name, draw in summary["draws"].items():
        sig = ", ".join(f"{s:.3g}" for s in draw["sigma_drawn"])
        lines.append(f"draw {name}: {draw['views']} views, sigma drawn ({sig}) mm/deg")
        for dof, s in draw["labels"].items():
            if s.get("count"):
                spark = sparkline(s["histogram"]["counts"])
                lines.append(
                    f"  {dof}: std {s['std']:.3g}  [{s['min']:+.3g}, {s['max']:+.3g}] {spark}"
                )
    lines.append(f"fingerprint {summary['fingerprint'][:12]}")
    return "\n".join(lines)
