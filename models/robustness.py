"""Offline robustness of a published regressor: its error on held-out crops, clean and perturbed.

``evaluate_perturbed(regressor, dataset, chains)`` runs the regressor as the registry
loads it (its deployed form) on the held-out insertions of a dataset — the stored
``test`` split if there is one, else ``val`` — once on the clean crops and once per
perturbation item (:mod:`vsdata.perturb`; each camera's crop perturbed on its own, e.g.
``patch:0.1`` covers 10 % of both crops).  Per row: the RMSE and p95 (mm) of the
in-plane error reconstructed by least squares over the cameras, as training measures
it (:mod:`models._metrics`), and the share of samples whose error exceeds clearance/2,
where the pins would miss the hole after servoing.

Each item draws from a generator seeded by (``seed``, the item's canonical spec), so
an item gives the same pixels whatever else is evaluated beside it.  ``patch`` cuts
from the ``eval`` photographs by default, none of which trains a model.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from models._data import SampleSet, load_samples
from models._metrics import in_plane_errors
from models.errors import InputError
from models.regressor import Regressor
from vsdata import Dataset, error_from_offsets
from vsdata.perturb import Chain, Photos, load_photos

CLEAN = "clean"


def held_out(dataset: Dataset, split: str | None = None) -> tuple[str, list[str]]:
    """The held-out split's name and insertion ids: ``test`` if stored (non-empty), else
    ``val``; or the ``split`` asked for."""
    stored = dataset.splits
    names = [split] if split else ["test", "val"]
    for name in names:
        ids = [i for i in stored.get(name, []) if i in dataset]
        if ids:
            return name, sorted(ids)
    asked = f"{split} split" if split else "test or val split"
    have = ", ".join(f"{k} {len(v)}" for k, v in stored.items() if v) or "none"
    raise InputError(
        f"{dataset.root}: stores no {asked} to evaluate on (stored splits: {have});"
        f" set one with: vsdata split {dataset.root} --val 0.2 --test 0.2"
    )


def _seed(seed: int, chain: Chain) -> list[int]:
    digest = hashlib.sha256(str(chain).encode()).digest()
    return [seed, int.from_bytes(digest[:8], "little")]


def _row(
    name: str,
    y: NDArray[np.float32],
    samples: SampleSet,
    dataset: Dataset,
    half_clearance: float,
    covered: float,
) -> dict[str, Any]:
    info = dataset.info
    e_true = error_from_offsets(samples.offsets, info.l)
    residual = np.linalg.norm(in_plane_errors(y, info) - e_true, axis=1)
    return {
        "perturbation": name,
        "rmse_mm": float(np.sqrt(np.mean(residual**2)) * 1e3),
        "p95_mm": float(np.percentile(residual, 95) * 1e3),
        "beyond_half_clearance": float(np.mean(residual > half_clearance)),
        "covered": covered,
    }


def evaluate_perturbed(
    regressor: Regressor,
    dataset: Dataset,
    chains: Sequence[Chain],
    *,
    photos: Photos | str = "eval",
    seed: int = 0,
    split: str | None = None,
    clearance: float | None = None,
) -> dict[str, Any]:
    """Rows of figures, clean then one per item of ``chains``; see the module doc.

    ``clearance`` (metres) defaults to the one the model's card recorded at training.
    """
    info = dataset.info
    p = regressor.preprocessing
    if regressor.component != info.component:
        raise InputError(
            f"{regressor.ref} regresses {regressor.component!r}; the dataset is of"
            f" {info.component!r}"
        )
    if (p.n_cameras, p.resolution) != (info.n_cameras, info.resolution):
        raise InputError(
            f"{regressor.ref} takes {p.n_cameras} cameras x {p.resolution} px; the dataset has"
            f" {info.n_cameras} x {info.resolution} px"
        )
    if clearance is None:
        clearance = float(regressor.metadata.get("card", {}).get("clearance_m", 0.0))
        if not clearance > 0:
            raise InputError(f"{regressor.ref} records no clearance; pass one")
    name, ids = held_out(dataset, split)
    trained_on = set(regressor.metadata.get("dataset", {}).get("train", []))
    used = sorted(set(ids) & trained_on)
    shown = photos if isinstance(photos, Photos) else None
    if shown is None and any(c.uses_photos for c in chains):
        shown = load_photos(photos)  # type: ignore[arg-type]
    samples = load_samples(dataset, ids)
    rows = [_row(CLEAN, regressor.predict(samples.crops), samples, dataset, clearance / 2, 0.0)]
    for chain in chains:
        result = chain.apply(samples.crops, np.random.default_rng(_seed(seed, chain)), shown)
        y = regressor.predict(result.images)
        rows.append(
            _row(str(chain), y, samples, dataset, clearance / 2, float(result.covered.mean()))
        )
    return {
        "ref": regressor.ref,
        "form": regressor.form,
        "data": str(dataset.root),
        "split": name,
        "insertions": ids,
        "samples": len(samples),
        "cameras": [c.name for c in info.cameras],
        "trained_on_held_out": used,
        "clearance_mm": clearance * 1e3,
        "half_clearance_mm": clearance * 0.5e3,
        "gate_mm": regressor.metrics.get("gate_threshold_mm"),
        "photos": shown.describe() if shown is not None else None,
        "seed": seed,
        "rows": rows,
    }


def render(report: dict[str, Any]) -> str:
    """The report as a table for a person."""
    gate = report.get("gate_mm")
    lines = [
        f"{report['ref']} ({report['form']}) on {report['data']}: {report['split']} split,"
        f" {len(report['insertions'])} insertions, {report['samples']} samples"
        f" x {len(report['cameras'])} cameras; seed {report['seed']}",
        f"  clearance/2 {report['half_clearance_mm']:.3f} mm"
        + (f", gate {gate:.3f} mm" if isinstance(gate, int | float) else "")
        + (f"; photos: {report['photos']['set']}" if report.get("photos") else ""),
    ]
    if report["trained_on_held_out"]:
        lines.append(
            f"  NOTE: the model trained on {len(report['trained_on_held_out'])} of these"
            " insertions: the figures flatter it"
        )
    width = max(len("perturbation"), *(len(r["perturbation"]) for r in report["rows"]))
    lines.append(
        f"  {'perturbation':<{width}}  {'RMSE mm':>8}  {'p95 mm':>8}  {'> c/2':>6}  {'covered':>7}"
    )
    for r in report["rows"]:
        covered = f"{r['covered']:.3f}" if r["covered"] else "-"
        lines.append(
            f"  {r['perturbation']:<{width}}  {r['rmse_mm']:>8.4f}  {r['p95_mm']:>8.4f}"
            f"  {r['beyond_half_clearance'] * 100:>5.1f}%  {covered:>7}"
        )
    return "\n".join(lines)
