"""Table I (Markdown), results.json and Fig. 7 (PNG) of the simulated experiment."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from plant.workflows.experiment._records import (
    BREAKDOWN_KEYS,
    METHODS,
    PAPER_TABLE_I,
    Summary,
    Trial,
    summarise_all,
)
from vsdata import write_atomic


def _avg(values: list[float]) -> float:
    return sum(values) / len(values)


def _fmt_mm(value: float | None) -> str:
    return "–" if value is None else f"{value * 1e3:.3f}"


def table_markdown(trials: list[Trial], timing_model: str) -> str:
    """Table I laid out like the paper's, the paper's figures beside ours, and the details."""
    summaries = summarise_all(trials)
    components = list(next(iter(summaries.values())).keys())
    head = "| | " + " | ".join([*components, "Avg"]) + " |"
    rule = "|---" * (len(components) + 2) + "|"
    lines = [
        "# Table I (simulation): mean insertion times in seconds with and without visual servoing",
        "",
        head,
        rule,
    ]
    for method in METHODS:
        if method not in summaries:
            continue
        times = [summaries[method][c].mean_time for c in components]
        lines.append(
            f"| {method} (sim) | " + " | ".join(f"{t:.2f}" for t in [*times, _avg(times)]) + " |"
        )
    for method in METHODS:
        paper = PAPER_TABLE_I[method]
        cells = [f"{paper[c]:.1f}" if c in paper else "–" for c in [*components, "Avg"]]
        lines.append(f"| {method} (paper) | " + " | ".join(cells) + " |")
    if all(m in summaries for m in METHODS):
        ratios = [
            summaries["no vs"][c].mean_time / summaries["vs"][c].mean_time for c in components
        ]
        avg_ratio = _avg([summaries["no vs"][c].mean_time for c in components]) / _avg(
            [summaries["vs"][c].mean_time for c in components]
        )
        lines.append(
            "| speed-up (sim) | " + " | ".join(f"{r:.1f}x" for r in [*ratios, avg_ratio]) + " |"
        )
    lines += ["", "## Per component", ""]
    lines.append(
        "| component | method | trials | success | at centre | mean attempts | mean time s"
        " | retro. residual mm | true residual mm | "
        + " | ".join(f"{k} s" for k in BREAKDOWN_KEYS)
        + " |"
    )
    lines.append("|---" * (9 + len(BREAKDOWN_KEYS)) + "|")
    for method, by_component in summaries.items():
        for c in components:
            s: Summary = by_component[c]
            lines.append(
                f"| {c} | {method} | {s.trials} | {s.success_rate:.0%} | {s.centre_share:.0%}"
                f" | {s.mean_attempts:.1f} | {s.mean_time:.2f}"
                f" | {_fmt_mm(s.mean_retrospective_residual)} | {_fmt_mm(s.mean_true_residual)} | "
                + " | ".join(f"{s.breakdown[k]:.2f}" for k in BREAKDOWN_KEYS)
                + " |"
            )
    lines += ["", "## Timing model", "", timing_model, ""]
    return "\n".join(lines)


def plot_fig7(trials: list[Trial], path: Path) -> None:
    """Insertion time vs retrospective initial error, log time axis, both methods (Fig. 7)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.5), dpi=120)
    markers = {"vs": "o", "no vs": "x"}
    for method in METHODS:
        chosen = [t for t in trials if t.method == method]
        if not chosen:
            continue
        ok = [t for t in chosen if t.success]
        failed = [t for t in chosen if not t.success]
        ax.scatter(
            [t.retrospective_initial_error * 1e3 for t in ok],
            [t.insertion_time for t in ok],
            marker=markers[method],
            label=f"{method} ({len(ok)}/{len(chosen)} inserted)",
            alpha=0.75,
        )
        if failed:
            ax.scatter(
                [t.true_initial_error * 1e3 for t in failed],
                [t.insertion_time for t in failed],
                marker="v",
                color="red",
                label=f"{method} failed (true error)",
            )
    ax.set_yscale("log")
    ax.set_xlabel("retrospective initial error [mm]")
    ax.set_ylabel("insertion time [s] (log scale)")
    components = ", ".join(dict.fromkeys(t.component for t in trials))
    ax.set_title(f"Insertion time vs retrospective error ({components})")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


def write_report(
    trials: list[Trial], out: Path, timing_model: str, config: dict[str, Any]
) -> dict[str, Path]:
    """Write ``table.md``, ``results.json`` and ``fig7.png`` into ``out``; return their paths."""
    summaries = summarise_all(trials)
    results = {
        "config": config,
        "timing_model": timing_model,
        "summaries": {m: {c: s.to_dict() for c, s in by.items()} for m, by in summaries.items()},
        "paper_table_i": PAPER_TABLE_I,
        "trials": [t.to_dict() for t in trials],
    }
    paths = {"table": out / "table.md", "results": out / "results.json", "fig7": out / "fig7.png"}
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(paths["table"], table_markdown(trials, timing_model).encode())
    write_atomic(paths["results"], (json.dumps(results, indent=2) + "\n").encode())
    plot_fig7(trials, paths["fig7"])
    return paths
