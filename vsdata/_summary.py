"""What ``vsdata inspect`` reports: a JSON-ready summary of a dataset and its text rendering."""

from __future__ import annotations

from typing import Any

import numpy as np

from vsdata._histogram import sparkline, stats
from vsdata._reader import Dataset
from vsdata._verify import unlisted_insertions


def summarise(dataset: Any) -> dict[str, Any]:
    """Everything ``vsdata inspect`` shows, as plain JSON types (a pose dataset's: see
    :mod:`vsdata._pose_summary`)."""
    if not isinstance(dataset, Dataset):
        from vsdata._pose_summary import summarise_pose

        return summarise_pose(dataset)
    info = dataset.info
    per = dataset.samples_per_insertion()
    ids = list(per)
    offsets = [np.asarray(dataset.insertion(i).offsets) for i in ids]
    labels = [np.asarray(dataset.insertion(i).labels) for i in ids]
    all_off = np.concatenate(offsets) if offsets else np.zeros((0, 3))
    all_y = np.concatenate(labels) if labels else np.zeros((0, info.n_cameras))
    along = all_off @ info.l
    in_plane = np.linalg.norm(all_off - along[:, None] * info.l, axis=1)
    splits = dataset.splits
    assigned = {i for members in splits.values() for i in members}
    counts = list(per.values())
    return {
        "path": str(dataset.root),
        "format": "pegvs-dataset",
        "version": dataset.manifest["version"],
        "fingerprint": dataset.fingerprint(),
        "component": info.component,
        "source": info.source,
        "card_fingerprint": info.card_fingerprint,
        "resolution": info.resolution,
        "crop_side_m": info.crop_side,
        "l": info.l.tolist(),
        "h_m": info.h.tolist(),
        "cameras": [
            {
                **cam.to_dict(),
                "u": g.u.tolist(),
                "z_m": g.z,
                "f_crop_px": g.f,
            }
            for cam, g in zip(info.cameras, info.geometry, strict=True)
        ],
        "insertions": len(ids),
        "samples": int(sum(counts)),
        "samples_per_insertion": per,
        "samples_per_insertion_stats": {
            "min": min(counts, default=0),
            "mean": float(np.mean(counts)) if counts else 0.0,
            "max": max(counts, default=0),
        },
        "splits": {
            name: {"insertions": len(members), "samples": sum(per[i] for i in members)}
            for name, members in splits.items()
        },
        "unassigned_insertions": len([i for i in ids if i not in assigned]),
        "offsets_mm": {
            "in_plane": stats(in_plane * 1e3),
            "along_l": stats(along * 1e3),
        },
        "labels": {cam.name: stats(all_y[:, j]) for j, cam in enumerate(info.cameras)},
        "attempts": stats(np.array([dataset.insertion(i).attempts for i in ids])),
        "disk_bytes": dataset.disk_size(),
        "unlisted_insertions": unlisted_insertions(dataset.root, dataset.manifest),
    }


def _size(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} GB"  # pragma: no cover


def _stat_line(name: str, s: dict[str, Any], fmt: str = "{:+.4f}") -> str:
    if not s.get("count"):
        return f"  {name:<12} (no samples)"
    spark = sparkline(s["histogram"]["counts"])
    lo, mean, hi = (fmt.format(s[k]) for k in ("min", "mean", "max"))
    return f"  {name:<12} min {lo}  mean {mean}  max {hi}  [{spark}]"


def render(summary: dict[str, Any]) -> str:
    """The human-readable ``vsdata inspect`` text."""
    if summary.get("task") == "pose":
        from vsdata._pose_summary import render_pose

        return render_pose(summary)
    s = summary
    lines = [
        f"dataset     {s['path']}  ({s['format']} {s['version']},"
        f" fingerprint {s['fingerprint'][:12]})",
        f"component   {s['component']}  (source {s['source']}"
        + (f", card sha256 {s['card_fingerprint'][:12]})" if s["card_fingerprint"] else ")"),
        f"crop        r = {s['resolution']} px, side {s['crop_side_m'] * 1e3:.2f} mm;"
        f"  l = ({', '.join(f'{v:+.3f}' for v in s['l'])});"
        f"  h = ({', '.join(f'{v * 1e3:.2f}' for v in s['h_m'])}) mm",
        f"cameras     {len(s['cameras'])}",
    ]
    for cam in s["cameras"]:
        pos = ", ".join(f"{v * 1e3:.1f}" for v in cam["position"])
        u = ", ".join(f"{v:+.3f}" for v in cam["u"])
        lines.append(
            f"  {cam['name']:<12} {cam['width']}x{cam['height']} fx {cam['fx']:.1f} px"
            f" at ({pos}) mm;"
            f" u = ({u}), z = {cam['z_m'] * 1e3:.1f} mm, f = {cam['f_crop_px']:.1f} crop px"
        )
    per = s["samples_per_insertion_stats"]
    lines.append(
        f"insertions  {s['insertions']}, samples {s['samples']}"
        f" (per insertion: min {per['min']}, mean {per['mean']:.1f}, max {per['max']})"
    )
    items = list(s["samples_per_insertion"].items())
    shown = items[:24]
    row: list[str] = []
    for ident, n in shown:
        row.append(f"{ident}:{n}")
        if len(row) == 6:
            lines.append("  " + "  ".join(row))
            row = []
    if row:
        lines.append("  " + "  ".join(row))
    if len(items) > len(shown):
        lines.append(f"  ... and {len(items) - len(shown)} more (--json lists all)")
    if s["splits"]:
        parts = [f"{k} {v['insertions']} ({v['samples']} samples)" for k, v in s["splits"].items()]
        lines.append(f"splits      {', '.join(parts)}; unassigned {s['unassigned_insertions']}")
    else:
        lines.append("splits      none (vsdata split DIR --val 0.2)")
    lines.append("offsets (mm)")
    lines.append(_stat_line("|in-plane|", s["offsets_mm"]["in_plane"]))
    lines.append(_stat_line("along l", s["offsets_mm"]["along_l"]))
    lines.append("labels y")
    for name, st in s["labels"].items():
        lines.append(_stat_line(name, st))
    lines.append("attempts")
    lines.append(_stat_line("per search", s["attempts"], "{:.1f}"))
    lines.append(f"disk        {_size(s['disk_bytes'])}")
    if s["unlisted_insertions"]:
        lines.append(
            f"note        {len(s['unlisted_insertions'])} unlisted insertion folder(s) from an"
            " interrupted write (invisible to readers; the next writer adopts complete ones)"
        )
    return "\n".join(lines)
