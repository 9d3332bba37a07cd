"""Table II (Markdown) and the covered-fraction figure (PNG) of a run over several worlds.

Table II compares every arm (a model variant, a servo) in every world of
conditions on the same draws: per card and world the share inserted, the
share inserted at the spiral centre (Wilson intervals), the mean true residual
of the positioning stage and the mean insertion time (percentile bootstrap),
and the same pooled over the cards.  The figure plots the true residual and
the share at the centre against the fraction of the crops an occluder covered
during the servo's captures (:attr:`Trial.mean_covered`), pooled over cards
and worlds.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from plant.sim.conditions import parse_world
from plant.workflows.experiment import stats
from plant.workflows.experiment._arms import Arm
from plant.workflows.experiment._records import (
    Trial,
    arms_of,
    components_of,
    worlds_of,
)

POOLED = "all cards"

COVERED_BINS = (0.0, 1e-6, 0.02, 0.05, 0.10, 0.15, 1.0)
"""Edges of the figure's bins of the mean covered fraction (the first bin: no occluder)."""


def _cell(chosen: list[Trial]) -> dict[str, Any]:
    """The figures of one (card or pool, world, arm) cell."""
    n = len(chosen)
    inserted = sum(t.success for t in chosen)
    centre = sum(t.at_centre for t in chosen)
    residuals = [t.true_residual for t in chosen if t.true_residual is not None]
    times = [t.insertion_time for t in chosen]
    covered = [c for t in chosen if (c := t.mean_covered) is not None]
    return {
        "trials": n,
        "inserted": inserted,
        "inserted_share": inserted / n,
        "inserted_ci": stats.wilson(inserted, n).as_list(),
        "centre": centre,
        "centre_share": centre / n,
        "centre_ci": stats.wilson(centre, n).as_list(),
        "true_residual": float(np.mean(residuals)) if residuals else None,
        "true_residual_ci": stats.mean_interval(residuals).as_list() if residuals else None,
        "mean_time": float(np.mean(times)),
        "mean_time_ci": stats.mean_interval(times).as_list(),
        "mean_covered": float(np.mean(covered)) if covered else None,
    }


def table_ii(trials: list[Trial]) -> dict[str, Any]:
    """Table II as data: ``cells[card or POOLED][world][arm]`` (:func:`_cell`'s figures)."""
    if not trials:
        raise ValueError("no trials to tabulate")
    components, worlds, arms = components_of(trials), worlds_of(trials), arms_of(trials)
    cells: dict[str, dict[str, dict[str, Any]]] = {}
    for group in [*components, POOLED]:
        cells[group] = {}
        for world in worlds:
            row = {}
            for arm in arms:
                chosen = [
                    t
                    for t in trials
                    if t.world == world and t.arm == arm and group in (POOLED, t.component)
                ]
                if chosen:
                    row[arm] = _cell(chosen)
            cells[group][world] = row
    return {"components": components, "worlds": worlds, "arms": arms, "cells": cells}


def _share(c: dict[str, Any], key: str) -> str:
    low, high = c[f"{key}_ci"]
    return f"{c[f'{key}_share']:.0%} [{low:.0%}, {high:.0%}]"


def _mm(c: dict[str, Any]) -> str:
    if c["true_residual"] is None:
        return "–"
    low, high = c["true_residual_ci"]
    return f"{c['true_residual'] * 1e3:.3f} [{low * 1e3:.3f}, {high * 1e3:.3f}]"


def _seconds(c: dict[str, Any]) -> str:
    low, high = c["mean_time_ci"]
    return f"{c['mean_time']:.2f} [{low:.2f}, {high:.2f}]"


def _rows(table: dict[str, Any], group: str, label: bool) -> list[str]:
    lines = []
    for world in table["worlds"]:
        for arm, c in table["cells"][group][world].items():
            head = f"| {group} | {world} | {arm}" if label else f"| {world} | {arm}"
            lines.append(
                f"{head} | {c['trials']} | {_share(c, 'inserted')} | {_share(c, 'centre')}"
                f" | {_mm(c)} | {_seconds(c)} |"
            )
    return lines


_COLUMNS = "| trials | inserted | at the centre | true residual mm | mean time s |"


def table2_markdown(trials: list[Trial], timing_models: dict[str, str], arms: Sequence[Arm]) -> str:
    """Table II: the pooled rows, the per-card rows, the worlds' conditions and timing."""
    table = table_ii(trials)
    ci = stats.describe()
    specs = {a.name: a.spec() for a in arms}
    lines = [
        "# Table II (simulation): robustness to the cell's conditions",
        "",
        "Arms: "
        + "; ".join(f"`{specs.get(a, a)}`" for a in table["arms"])
        + ". Worlds: "
        + ", ".join(f"`{w}`" for w in table["worlds"])
        + ". Every arm and world inserts on the same draws of each card (initial error and"
        " plant variation per trial index; each world draws its conditions on top). In"
        f" brackets: {ci['level']} confidence intervals (shares: {ci['shares']}; means:"
        f" {ci['means']}). The true residual is where the positioning stage left the part,"
        " against the simulator's true hole, in the plane.",
        "",
        f"## {POOLED.capitalize()}, pooled",
        "",
        "| world | arm " + _COLUMNS,
        "|---" * 7 + "|",
        *_rows(table, POOLED, label=False),
        "",
        "## Per card",
        "",
        "| card | world | arm " + _COLUMNS,
        "|---" * 8 + "|",
    ]
    for card in table["components"]:
        lines += _rows(table, card, label=True)
    lines += ["", "## Timing model and conditions, per world", ""]
    for world, text in timing_models.items():
        lines += [f"**{world}.** {text}", ""]
    return "\n".join(lines)


def covered_bins(trials: list[Trial], arm: str) -> list[dict[str, Any]]:
    """Per bin of :data:`COVERED_BINS`, the ``arm``'s trials with a capture: their count,
    mean covered fraction, mean true residual and share at the centre with intervals."""
    chosen = [t for t in trials if t.arm == arm and t.mean_covered is not None]
    out = []
    for low, high in itertools.pairwise(COVERED_BINS):
        inside = [t for t in chosen if low <= (t.mean_covered or 0.0) < high]
        if not inside:
            continue
        residuals = [t.true_residual for t in inside if t.true_residual is not None]
        centre = sum(t.at_centre for t in inside)
        out.append(
            {
                "bin": [low, high],
                "trials": len(inside),
                "mean_covered": float(np.mean([t.mean_covered or 0.0 for t in inside])),
                "true_residual": float(np.mean(residuals)) if residuals else None,
                "true_residual_ci": stats.mean_interval(residuals).as_list() if residuals else None,
                "centre_share": centre / len(inside),
                "centre_ci": stats.wilson(centre, len(inside)).as_list(),
            }
        )
    return out


def _error_bars(y: NDArray[np.float64], ci: NDArray[np.float64]) -> NDArray[np.float64]:
    """Matplotlib's ``yerr`` of intervals ``ci`` around ``y`` (rounding can put a bound a
    hair inside its value: 20/20 has a Wilson upper bound of 1 - 1e-16)."""
    return np.maximum(0.0, np.stack([y - ci[:, 0], ci[:, 1] - y]))


def covered_groups(trials: list[Trial]) -> dict[str, list[Trial]]:
    """The trials of the figure's lines: per arm, those of worlds that draw their conditions
    within the card's ranges, and apart from them those of worlds at the maximum (``all``),
    whose every other condition is extreme too and would otherwise pass for the occluders'
    effect."""
    groups: dict[str, list[Trial]] = {}
    for arm in arms_of(trials):
        mine = [t for t in trials if t.arm == arm]
        drawn = [t for t in mine if not parse_world(t.world).extreme]
        extreme = [t for t in mine if parse_world(t.world).extreme]
        if drawn:
            groups[arm] = drawn
        if extreme:
            groups[f"{arm}, every condition at its maximum"] = extreme
    return groups


def plot_covered(trials: list[Trial], path: Path) -> None:
    """True residual and share at the centre against the covered fraction, one line per
    group of :func:`covered_groups`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7.0, 6.5), dpi=120, sharex=True)
    for label, group in covered_groups(trials).items():
        bins = covered_bins(group, group[0].arm)
        if not bins:
            continue
        x = np.array([b["mean_covered"] for b in bins]) * 100
        with_res = [b for b in bins if b["true_residual"] is not None]
        if with_res:
            xr = np.array([b["mean_covered"] for b in with_res]) * 100
            y = np.array([b["true_residual"] for b in with_res]) * 1e3
            ci = np.array([b["true_residual_ci"] for b in with_res]) * 1e3
            top.errorbar(xr, y, yerr=_error_bars(y, ci), marker="o", capsize=3, label=label)
        share = np.array([b["centre_share"] for b in bins]) * 100
        sci = np.array([b["centre_ci"] for b in bins]) * 100
        bottom.errorbar(x, share, yerr=_error_bars(share, sci), marker="o", capsize=3, label=label)
        for xi, b in zip(x, bins, strict=True):
            bottom.annotate(str(b["trials"]), (xi, 2), fontsize=7, ha="center", alpha=0.6)
    top.set_ylabel("mean true residual [mm]")
    top.set_title(
        "After the servo, against the covered fraction of its crops\n"
        f"({', '.join(components_of(trials))}; {len(worlds_of(trials))} worlds pooled)",
        fontsize=9,
    )
    bottom.set_ylabel("inserted at the spiral centre [%]")
    bottom.set_xlabel("mean fraction of the crops an occluder covered [%] (bins; n per bin)")
    bottom.set_ylim(0, 105)
    for ax in (top, bottom):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)
