"""Table I (Markdown), results.json and Fig. 7 (PNG) of the simulated experiment, any arms.

Table I has one row of mean insertion times per arm, the paper's two rows
beside them, and one row of speed-ups per arm against the spiral-only arm
(the first arm whose chain is the spiral alone; none, no speed-ups).  Every
figure of ours carries its 95 % interval (:mod:`.stats`): a percentile
bootstrap for means and ratios of means — the speed-ups resample the paired
trials of the two arms together — and Wilson for shares.  The "Avg" column
averages the cards' means, each card resampled on its own.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from plant.workflows.experiment import stats
from plant.workflows.experiment._arms import Arm
from plant.workflows.experiment._records import (
    BREAKDOWN_KEYS,
    PAPER_TABLE_I,
    Summary,
    Trial,
    arms_of,
    components_of,
    summarise_all,
    worlds_of,
)
from plant.workflows.experiment._table2 import (
    covered_bins,
    covered_groups,
    plot_covered,
    table2_markdown,
    table_ii,
)
from plant.workflows.experiment.stats import Interval
from vsdata import write_atomic

AVG = "Avg"


def _times(trials: list[Trial], arm: str, component: str) -> dict[int, float]:
    return {t.index: t.insertion_time for t in trials if t.arm == arm and t.component == component}


def _figure(value: float, ci: Interval) -> dict[str, Any]:
    return {"value": value, "ci": ci.as_list()}


def baseline_arm(trials: list[Trial], arms: Sequence[Arm]) -> str | None:
    """The spiral-only arm the speed-ups are against (None: no such arm ran)."""
    ran = set(arms_of(trials))
    return next((a.name for a in arms if a.spiral_only and a.name in ran), None)


def table_i(trials: list[Trial], arms: Sequence[Arm]) -> dict[str, Any]:
    """Table I as data: per arm the mean time of each card and their average, and per arm
    its speed-up against the spiral-only arm, each ``{"value", "ci"}``."""
    if not trials:
        raise ValueError("no trials to tabulate")
    components = components_of(trials)
    names = arms_of(trials)
    summaries = summarise_all(trials)
    rows: dict[str, dict[str, Any]] = {}
    for arm in names:
        row = {
            c: _figure(summaries[arm][c].mean_time, summaries[arm][c].mean_time_ci)
            for c in components
        }
        groups = [list(_times(trials, arm, c).values()) for c in components]
        row[AVG] = _figure(
            float(np.mean([summaries[arm][c].mean_time for c in components])),
            stats.mean_of_means_interval(groups),
        )
        rows[arm] = row
    base = baseline_arm(trials, arms)
    speedups: dict[str, dict[str, Any]] = {}
    if base is not None:
        for arm in names:
            if arm == base:
                continue
            pairs = []
            row = {}
            for c in components:
                b, a = _times(trials, base, c), _times(trials, arm, c)
                if set(b) != set(a):
                    raise ValueError(f"{c}: arms {base!r} and {arm!r} ran different trials")
                pair = np.array([[b[i], a[i]] for i in sorted(b)])
                pairs.append(pair)
                row[c] = _figure(
                    float(pair[:, 0].mean() / pair[:, 1].mean()),
                    stats.ratio_of_means_interval([pair]),
                )
            row[AVG] = _figure(
                float(
                    np.mean([p[:, 0].mean() for p in pairs])
                    / np.mean([p[:, 1].mean() for p in pairs])
                ),
                stats.ratio_of_means_interval(pairs),
            )
            speedups[arm] = row
    return {
        "components": components,
        "arms": names,
        "baseline_arm": base,
        "mean_time_s": rows,
        "speed_up": speedups,
        "paper": _paper(components),
    }


def _paper(components: list[str]) -> dict[str, dict[str, float | None]]:
    """The paper's rows over ``components``; its "Avg" over them where it has every one."""
    out: dict[str, dict[str, float | None]] = {}
    for arm, row in PAPER_TABLE_I.items():
        cells: dict[str, float | None] = {c: row.get(c) for c in components}
        have = [v for v in cells.values() if v is not None]
        cells[AVG] = float(np.mean(have)) if have and len(have) == len(components) else None
        out[arm] = cells
    return out


def _fmt_mm(value: float | None) -> str:
    return "–" if value is None else f"{value * 1e3:.3f}"


def _fmt_ci(ci: Interval | list[float] | None, fmt: str, scale: float = 1.0) -> str:
    if ci is None:
        return ""
    low, high = ci.as_list() if isinstance(ci, Interval) else ci
    return f" [{low * scale:{fmt}}, {high * scale:{fmt}}]"


def _share(value: float, ci: Interval) -> str:
    return f"{value:.0%}{_fmt_ci(ci, '.0%')}"


def table_markdown(trials: list[Trial], timing_model: str, arms: Sequence[Arm]) -> str:
    """Table I laid out like the paper's, the paper's figures beside ours, and the details."""
    table = table_i(trials, arms)
    components: list[str] = table["components"]
    columns = [*components, AVG]
    ci = stats.describe()
    specs = {a.name: a.spec() for a in arms}
    lines = [
        "# Table I (simulation): mean insertion times in seconds",
        "",
        "Arms: "
        + "; ".join(f"`{specs.get(a, a)}`" for a in table["arms"])
        + f". In brackets: {ci['level']} confidence intervals (means and speed-ups: "
        f"{ci['means']}; shares: {ci['shares']}).",
        "",
        "| | " + " | ".join(columns) + " |",
        "|---" * (len(columns) + 1) + "|",
    ]
    for arm, row in table["mean_time_s"].items():
        cells = [f"{row[c]['value']:.2f}{_fmt_ci(row[c]['ci'], '.2f')}" for c in columns]
        lines.append(f"| {arm} (sim) | " + " | ".join(cells) + " |")
    for arm, row in table["paper"].items():
        cells = ["–" if row[c] is None else f"{row[c]:.1f}" for c in columns]
        lines.append(f"| {arm} (paper) | " + " | ".join(cells) + " |")
    base = table["baseline_arm"]
    for arm, row in table["speed_up"].items():
        cells = [f"{row[c]['value']:.1f}x{_fmt_ci(row[c]['ci'], '.1f')}" for c in columns]
        lines.append(f"| speed-up of {arm} over {base} (sim) | " + " | ".join(cells) + " |")
    lines += ["", "## Per card and arm", ""]
    lines.append(
        "| card | arm | trials | inserted | at centre | mean attempts | mean time s"
        " | retro. residual mm | true residual mm | "
        + " | ".join(f"{k} s" for k in BREAKDOWN_KEYS)
        + " |"
    )
    lines.append("|---" * (9 + len(BREAKDOWN_KEYS)) + "|")
    for arm, by_component in summarise_all(trials).items():
        for c in components:
            s: Summary = by_component[c]
            lines.append(
                f"| {c} | {arm} | {s.trials} | {_share(s.success_rate, s.success_ci)}"
                f" | {_share(s.centre_share, s.centre_ci)}"
                f" | {s.mean_attempts:.1f} | {s.mean_time:.2f}{_fmt_ci(s.mean_time_ci, '.2f')}"
                f" | {_fmt_mm(s.mean_retrospective_residual)}"
                f" | {_fmt_mm(s.mean_true_residual)}"
                f"{_fmt_ci(s.mean_true_residual_ci, '.3f', 1e3)} | "
                + " | ".join(f"{s.breakdown[k]:.2f}" for k in BREAKDOWN_KEYS)
                + " |"
            )
    lines += ["", "## Timing model", "", timing_model, ""]
    return "\n".join(lines)


_MARKERS = ("o", "x", "s", "^", "D", "P", "*")


def plot_fig7(trials: list[Trial], path: Path) -> None:
    """Insertion time vs retrospective initial error, log time axis, every arm (Fig. 7)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.5), dpi=120)
    for k, arm in enumerate(arms_of(trials)):
        chosen = [t for t in trials if t.arm == arm]
        ok = [t for t in chosen if t.success and t.retrospective_initial_error is not None]
        failed = [
            t for t in chosen if not (t.success and t.retrospective_initial_error is not None)
        ]
        ax.scatter(
            [float(t.retrospective_initial_error or 0.0) * 1e3 for t in ok],
            [t.insertion_time for t in ok],
            marker=_MARKERS[k % len(_MARKERS)],
            label=f"{arm} ({len(ok)}/{len(chosen)} inserted)",
            alpha=0.75,
        )
        if failed:
            ax.scatter(
                [t.true_initial_error * 1e3 for t in failed],
                [t.insertion_time for t in failed],
                marker="v",
                color="red",
                label=f"{arm} failed (at the true error)",
            )
    ax.set_yscale("log")
    ax.set_xlabel("retrospective initial error [mm]")
    ax.set_ylabel("insertion time [s] (log scale)")
    ax.set_title(f"Insertion time vs retrospective error ({', '.join(components_of(trials))})")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


def _world_dir(world: str) -> str:
    """A directory name for ``world`` (``occluders:0.5`` becomes ``occluders-0.5``)."""
    return re.sub(r"[^\w.+-]", "-", world)


def report_markdown(trials: list[Trial], timing_models: dict[str, str], arms: Sequence[Arm]) -> str:
    """Table I for a run in one world, Table II for a run over several."""
    worlds = worlds_of(trials)
    if len(worlds) == 1:
        return table_markdown(trials, timing_models[worlds[0]], arms)
    return table2_markdown(trials, timing_models, arms)


def results_record(
    trials: list[Trial],
    timing_models: dict[str, str],
    config: dict[str, Any],
    arms: Sequence[Arm],
) -> dict[str, Any]:
    """What ``results.json`` holds: Table I per world, Table II over several worlds."""
    worlds = worlds_of(trials)
    per_world: dict[str, Any] = {}
    for world in worlds:
        chosen = [t for t in trials if t.world == world]
        summaries = summarise_all(chosen)
        per_world[world] = {
            "timing_model": timing_models[world],
            "table_i": table_i(chosen, arms),
            "summaries": {
                a: {c: s.to_dict() for c, s in by.items()} for a, by in summaries.items()
            },
        }
    record: dict[str, Any] = {
        "config": config,
        "arms": [{**a.to_dict(), "spec": a.spec()} for a in arms],
        "intervals": stats.describe(),
    }
    if len(worlds) == 1:
        record.update(per_world[worlds[0]])
    else:
        record["worlds"] = per_world
        record["table_ii"] = table_ii(trials)
        record["covered"] = {
            label: covered_bins(group, group[0].arm)
            for label, group in covered_groups(trials).items()
        }
    record["trials"] = [t.to_dict() for t in trials]
    return record


def write_report(
    trials: list[Trial],
    out: Path,
    timing_models: dict[str, str],
    config: dict[str, Any],
    arms: Sequence[Arm],
) -> dict[str, Path]:
    """Write the report into ``out`` and return its files' paths: ``table.md``,
    ``results.json`` and ``fig7.png`` for one world; for several, ``table2.md``,
    ``results.json``, ``covered.png`` and each world's Table I and Fig. 7 in
    ``worlds/WORLD/``."""
    results = results_record(trials, timing_models, config, arms)
    worlds = worlds_of(trials)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"results": out / "results.json"}
    # the trials first: whatever fails after, `vsplant experiment --from` writes the rest
    write_atomic(paths["results"], (json.dumps(results, indent=2, allow_nan=False) + "\n").encode())
    if len(worlds) == 1:
        paths |= {"table": out / "table.md", "fig7": out / "fig7.png"}
        write_atomic(paths["table"], report_markdown(trials, timing_models, arms).encode())
        plot_fig7(trials, paths["fig7"])
    else:
        paths |= {"table2": out / "table2.md", "covered": out / "covered.png"}
        write_atomic(paths["table2"], report_markdown(trials, timing_models, arms).encode())
        plot_covered(trials, paths["covered"])
        for world in worlds:
            chosen = [t for t in trials if t.world == world]
            where = out / "worlds" / _world_dir(world)
            where.mkdir(parents=True, exist_ok=True)
            write_atomic(
                where / "table.md",
                table_markdown(chosen, timing_models[world], arms).encode(),
            )
            plot_fig7(chosen, where / "fig7.png")
    return paths
