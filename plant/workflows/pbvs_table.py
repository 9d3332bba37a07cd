"""Issue 12 §6a/§6b: PBVS alone for several pose models and worlds, all on the same starts.

Per model (a registry reference; its DOF, 4 or 6, from its training record) and world of
conditions (:mod:`plant.sim.conditions`; what changes per capture changes during the
servo), PBVS alone (:mod:`plant.workflows.pbvs_alone`) from two sets of starts:

* ``draw``: ``n`` starts of the training distribution of the model's DOF — the 4-DOF draw
  (:func:`plant.workflows.pbvs_alone.four_dof_sigma`) or the paper's 6-DOF coarse draw
  (:data:`vsdata.single_image.PAPER_SIGMA` scaled to the working distance);
* ``large``: the paper's large displacement (:func:`plant.workflows.pbvs_alone.large_starts`).

The servo's distribution check uses the model's own training labels' spread (its
``y_scale``; the tilt of a 4-DOF model floored as
:meth:`plant.workflows.pbvs_alone.AloneSettings.servo_settings` does), so a start beyond
what a model was trained on aborts, and an abort counts as a failure.  Every row reports
the share converged by the servo's own rule and the shares within the 4-DOF and 6-DOF
figures of §7 against the simulator's truth, each with its Wilson 95 % interval, the final
true errors, iterations and simulated time (:func:`plant.workflows.pbvs_alone.summarise`).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from plant.cell.refine import RefineSettings
from plant.errors import ExperimentError
from plant.sim.conditions import World
from plant.workflows.pbvs_alone import (
    FIGURES_4DOF,
    FIGURES_6DOF,
    TILT_SIGMA,
    AloneSettings,
    draw_starts,
    four_dof_sigma,
    large_starts,
    run_starts,
    summarise,
)
from vsdata.cards import Card
from vsdata.single_image import PAPER_DEPTH, PAPER_SIGMA

START_SETS = ("draw", "large")
LARGE_WORKSPACE = 0.1
"""The workspace radius (m) of the large-displacement starts (the default one, 60 mm, is
shorter than the paper's 60 mm displacement scaled to 200 mm plus its jitter)."""


@dataclass(frozen=True)
class PoseModel:
    """A pose model of the experiment: its name in the table, its reference, its DOF and the
    spread of its training labels (the distribution check)."""

    name: str
    ref: str
    dof: int
    sigma: tuple[float, ...]
    regressor: Any = None


def load_pose_model(registry: Any, name: str, ref: str) -> PoseModel:
    """The model ``ref`` of ``registry`` (a :class:`models.registry.Registry`)."""
    regressor = registry.load_pose(ref)
    meta = regressor.metadata
    dof = int(meta.get("training", {}).get("dof", 6))
    scale = [float(v) for v in meta["model_config"]["y_scale"]]
    if dof == 4:
        scale[3] = scale[4] = TILT_SIGMA
    resolved = f"{meta['component']}/{meta['version']}"
    return PoseModel(name, resolved, dof, tuple(scale), regressor)


def six_dof_sigma(depth: float) -> tuple[float, ...]:
    """The paper's coarse sigma at ``depth`` m (translations scaled)."""
    k = depth / PAPER_DEPTH
    return tuple(s * k for s in PAPER_SIGMA[:3]) + tuple(PAPER_SIGMA[3:])


def starts_for(card: Card, dof: int, kind: str, n: int, seed: int) -> np.ndarray:
    """The ``kind`` starts (:data:`START_SETS`) of a model of ``dof``."""
    depth = card.eye_in_hand.height  # type: ignore[union-attr]
    if kind == "large":
        return large_starts(depth, n, seed, dof)
    sigma = four_dof_sigma(depth) if dof == 4 else six_dof_sigma(depth)
    return draw_starts(sigma, n, seed)


def run_table(
    card: Card,
    models: Sequence[PoseModel],
    worlds: Sequence[World],
    starts: int,
    large: int,
    seed: int = 0,
    inference_time: float | None = None,
    progress: Callable[[str], None] | None = None,
    fuse: int = 1,
    refine: bool = False,
) -> dict[str, Any]:
    """Every model in every world from the same starts; the report (rows and settings).
    ``refine``: the net's estimates refined photometrically (:mod:`plant.cell.refine`)."""
    if card.eye_in_hand is None:
        raise ExperimentError(f"card {card.name!r} has no [eye_in_hand] section")
    if starts < 1 or large < 0:
        raise ExperimentError(f"starts must be >= 1 and large >= 0, got {starts}, {large}")
    rows = []
    for model in models:
        for world in worlds:
            for kind, n in (("draw", starts), ("large", large)):
                if n == 0:
                    continue
                began = time.perf_counter()
                points = starts_for(card, model.dof, kind, n, seed)
                radius = LARGE_WORKSPACE if kind == "large" else AloneSettings.workspace_radius
                settings = AloneSettings(
                    workspace_radius=radius,
                    inference_time=inference_time,
                    fuse=fuse,
                    refine=refine,
                )
                outcomes = run_starts(
                    card, points, model.sigma, model.regressor, settings, model.dof, world
                )
                row: dict[str, Any] = {
                    "model": model.name,
                    "ref": model.ref,
                    "dof": model.dof,
                    "world": world.name,
                    "starts": kind,
                    "summary": summarise(outcomes),
                    "runs": [o.as_dict() for o in outcomes],
                    "wall_s": round(time.perf_counter() - began, 1),
                }
                rows.append(row)
                if progress is not None:
                    s = row["summary"]
                    progress(
                        f"{model.name} ({model.ref}) {world.name} {kind}: converged"
                        f" {s['converged']['count']}/{n}, in the 4-DOF figures"
                        f" {s['within_4dof_figures']['count']}/{n} ({row['wall_s']:.0f} s)"
                    )
    return {
        "card": card.name,
        "models": {m.name: {"ref": m.ref, "dof": m.dof, "sigma": list(m.sigma)} for m in models},
        "worlds": [w.name for w in worlds],
        "starts_per_world": starts,
        "large_starts": large,
        "seed": seed,
        "settings": {
            **AloneSettings(inference_time=inference_time, fuse=fuse, refine=refine).__dict__,
            **({"refine_settings": RefineSettings().to_dict()} if refine else {}),
            "large_workspace_radius": LARGE_WORKSPACE,
        },
        "rows": rows,
    }


def _pct(share: dict[str, Any]) -> str:
    lo, hi = share["wilson95"]
    return f"{share['count']}/{share['of']} [{lo * 100:.0f}, {hi * 100:.0f}]"


def table_markdown(report: dict[str, Any]) -> str:
    """One row per model, world and start set."""
    lines = [
        "| model | DOF | world | starts | converged [Wilson 95 %] | 4-DOF figures | 6-DOF"
        " figures | final lateral mm (median / p95) | depth mm | rz deg | iterations | rejected"
        " (mean) | sim time s | stopped otherwise |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in report["rows"]:
        s = row["summary"]
        f = s["final"]
        other = "; ".join(f"{k} ×{v}" for k, v in s["stopped_otherwise"].items()) or "–"
        lines.append(
            f"| {row['model']} ({row['ref']}) | {row['dof']} | {row['world']} | {row['starts']}"
            f" | {_pct(s['converged'])} | {_pct(s['within_4dof_figures'])}"
            f" | {_pct(s['within_6dof_figures'])}"
            f" | {f['final_lateral_mm']['median']:.2f} / {f['final_lateral_mm']['p95']:.2f}"
            f" | {f['final_depth_mm']['median']:.2f} | {f['final_rz_deg']['median']:.2f}"
            f" | {s['iterations']['median']:.0f} | {s['rejected_estimates']['mean']:.1f}"
            f" | {s['sim_time_s']['mean']:.2f} | {other} |"
        )
    four = ", ".join(f"{k} <= {v:g}" for k, v in FIGURES_4DOF.items())
    six = ", ".join(f"{k} <= {v:g}" for k, v in FIGURES_6DOF.items())
    lines += ["", f"4-DOF figures: {four}; 6-DOF figures: {six} (the simulator's truth)."]
    return "\n".join(lines) + "\n"


def plot(report: dict[str, Any], path: Path) -> None:
    """Per start set, the share converged and within the figures of the model's DOF, one
    group of bars per world, one bar per model, Wilson 95 % whiskers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = [k for k in START_SETS if any(r["starts"] == k for r in report["rows"])]
    fig, axes = plt.subplots(1, len(kinds), figsize=(6 * len(kinds), 4), squeeze=False)
    models = list(report["models"])
    worlds = report["worlds"]
    width = 0.8 / max(1, len(models))
    for ax, kind in zip(axes[0], kinds, strict=True):
        for m, name in enumerate(models):
            for key, hatch in (("converged", None), ("figures", "//")):
                x: list[float] = []
                y: list[float] = []
                err: list[list[float]] = [[], []]
                for w, world in enumerate(worlds):
                    row = next(
                        (
                            r
                            for r in report["rows"]
                            if r["model"] == name and r["world"] == world and r["starts"] == kind
                        ),
                        None,
                    )
                    if row is None:
                        continue
                    dof = row["dof"]
                    share = row["summary"][
                        "converged" if key == "converged" else f"within_{dof}dof_figures"
                    ]
                    x.append(w + (m - (len(models) - 1) / 2) * width)
                    y.append(share["share"] * 100)
                    err[0].append(y[-1] - share["wilson95"][0] * 100)
                    err[1].append(share["wilson95"][1] * 100 - y[-1])
                ax.bar(
                    x,
                    y,
                    width * (0.9 if key == "converged" else 0.5),
                    yerr=np.array(err),
                    capsize=3,
                    color=f"C{m}",
                    alpha=1.0 if key == "converged" else 0.5,
                    hatch=hatch,
                    label=f"{name}: {'converged' if key == 'converged' else 'within §7 figures'}",
                )
        ax.set_xticks(range(len(worlds)), worlds)
        ax.set_ylim(0, 105)
        ax.set_ylabel("share of starts (%)")
        ax.set_title(f"starts: {kind}")
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].legend(fontsize=7, loc="lower left")
    fig.suptitle(f"{report['card']}: PBVS alone, Wilson 95 % intervals")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_report(report: dict[str, Any], out: Path) -> None:
    """``results.json``, ``table.md`` and ``pbvs.png`` under ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    (out / "table.md").write_text(table_markdown(report), encoding="utf-8")
    plot(report, out / "pbvs.png")


__all__ = [
    "LARGE_WORKSPACE",
    "START_SETS",
    "PoseModel",
    "load_pose_model",
    "plot",
    "run_table",
    "six_dof_sigma",
    "starts_for",
    "table_markdown",
    "write_report",
]
