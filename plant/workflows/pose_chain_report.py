"""The report of the chain experiment (issue 12 §6c): statistics, a Markdown table, a figure.

Per method and error level: the success rate and the share inserted at the first attempt
(at the spiral centre), each with its Wilson 95 % interval; the mean simulated time over
every trial (a failure counts with its time, as in Table I) with its percentile-bootstrap
interval, and the mean over the successes; for the PBVS method, the share PBVS converged
and the hand-over's in-plane error against the simulator's true hole (the grasp offset,
which the in-plane stage corrects, not in it).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from plant.errors import ExperimentError
from plant.workflows.experiment import stats


def _share(hits: int, n: int) -> dict[str, Any]:
    w = stats.wilson(hits, n)
    return {"share": hits / n, "count": hits, "of": n, "wilson95": [w.low, w.high]}


def _cell(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    n = len(rows)
    times = [float(r["time"]["total"]) for r in rows]
    ok = [t for t, r in zip(times, rows, strict=True) if r["success"]]
    out: dict[str, Any] = {
        "trials": n,
        "success": _share(sum(bool(r["success"]) for r in rows), n),
        "first_attempt": _share(sum(bool(r["at_centre"]) for r in rows), n),
        "mean_time_s": float(np.mean(times)),
        "mean_time_ci95": stats.mean_interval(times).as_list(),
        "mean_time_of_successes_s": float(np.mean(ok)) if ok else None,
        "mean_attempts": float(np.mean([r["attempts"] for r in rows])),
    }
    pbvs = [r["pbvs"] for r in rows if "pbvs" in r]
    if pbvs:
        errors = [p["handover_hole_error_mm"] for p in pbvs if p["handover"]["trusted"]]
        out["pbvs_converged"] = _share(sum(p["status"] == "converged" for p in pbvs), len(pbvs))
        out["handover_hole_error_mm"] = (
            {"median": float(np.median(errors)), "max": float(np.max(errors))} if errors else None
        )
        out["pbvs_time_s"] = float(np.mean([p["time"]["total"] for p in pbvs]))
    return out


def summarise(records: Sequence[dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """``{method: {level_mm: statistics}}`` over the trial records, in their order."""
    if not records:
        raise ExperimentError("no trials to summarise")
    grouped: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for r in records:
        grouped.setdefault(r["method"], {}).setdefault(f"{r['level_mm']:g}", []).append(r)
    return {m: {lv: _cell(rows) for lv, rows in by.items()} for m, by in grouped.items()}


def _pct(share: dict[str, Any]) -> str:
    lo, hi = share["wilson95"]
    return f"{share['count']}/{share['of']} ({share['share']:.0%}, [{lo:.0%}, {hi:.0%}])"


def table_markdown(report: dict[str, Any]) -> str:
    """The summary as a Markdown table."""
    lines = [
        f"Chain (issue 12 §6c), card {report['card']}, world `{report['world']}`:"
        f" {report['trials_per_level']} draws per level, rz uniform in"
        f" ±{report['max_rotation_deg']:g}°; pose model {report['pose_model']},"
        f" in-plane model {report['servo_model']}.",
        "",
        "| method | error mm | inserted [Wilson 95 %] | first attempt [Wilson 95 %]"
        " | mean time s [bootstrap 95 %] | time of successes s | PBVS converged"
        " | hand-over vs true hole mm (median / max) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for method, by in report["summary"].items():
        for level, s in by.items():
            lo, hi = s["mean_time_ci95"]
            ok = s["mean_time_of_successes_s"]
            conv = _pct(s["pbvs_converged"]) if "pbvs_converged" in s else "–"
            hand = s.get("handover_hole_error_mm")
            hand_s = "–" if not hand else f"{hand['median']:.3f} / {hand['max']:.3f}"
            lines.append(
                f"| {method} | {level} | {_pct(s['success'])} | {_pct(s['first_attempt'])}"
                f" | {s['mean_time_s']:.1f} [{lo:.1f}, {hi:.1f}]"
                f" | {'–' if ok is None else f'{ok:.1f}'} | {conv} | {hand_s} |"
            )
    return "\n".join(lines) + "\n"


def plot(report: dict[str, Any], path: Path) -> None:
    """Success and first-attempt share against the initial error, one line per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, key, title in zip(
        axes, ("success", "first_attempt"), ("inserted", "first attempt"), strict=True
    ):
        for method, by in report["summary"].items():
            x = [float(lv) for lv in by]
            y = [by[lv][key]["share"] * 100 for lv in by]
            lo = [by[lv][key]["wilson95"][0] * 100 for lv in by]
            hi = [by[lv][key]["wilson95"][1] * 100 for lv in by]
            err = np.array([np.subtract(y, lo), np.subtract(hi, y)])
            ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=method)
        ax.set_xlabel("initial error of the believed hole (mm)")
        ax.set_title(f"{title} (Wilson 95 %)")
        ax.set_ylim(-5, 105)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("share of trials (%)")
    axes[0].legend(loc="lower left")
    fig.suptitle(
        f"{report['card']}, world {report['world']}: {report['trials_per_level']} draws per level,"
        f" rz within ±{report['max_rotation_deg']:g}°"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_report(report: dict[str, Any], out: Path) -> None:
    """``results.json``, ``table.md`` and ``chain.png`` under ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    (out / "table.md").write_text(table_markdown(report), encoding="utf-8")
    plot(report, out / "chain.png")


__all__ = ["plot", "summarise", "table_markdown", "write_report"]
