"""Benchmark: how soon the configure loop detects a drift, what it costs, and its false alarms.

Starting from a deployed model and its dataset (built here, or ``--data`` and
``--registry``), the real loop (:func:`plant.workflows.configure.configure`)
runs the cell's insertions in simulation:

1. **Drift-free**: servoed insertions until ``--drift-free`` of them (default 50)
   are done; every detection is a false alarm (the loop then stops, and another
   run with the next seed goes on until the count is reached).  Also the
   retrospective and true residuals and the time of a normal servoed insertion
   (the median: the reference of the time lost).
2. **Drift** of each kind (``camera``: camera 0 knocked 3 mm sideways and 1 mm
   down; ``lighting``: light gain x 0.3), on from the run's first insertion
   (``--drift-at 0``), ``--events`` runs with seeds 0, 1, ...: each runs until the
   detection (the loop stops: it collects nothing, ``max_collected = 0``) or
   ``--cap`` servoed insertions.  Per event: the detection delay in servoed
   insertions (onset to detection, both included), how many of them had a
   residual beyond clearance/2, their cell time, the **time lost** (that time
   minus a normal servoed insertion's, from step 1, for each), and the time
   against **spiral-only**: the same plants (seed and drift) inserted by the
   spiral search from the nominal estimate, as the cell does once the servo is
   off, paired insertion by insertion.  Each event is run twice on the same
   seeds: with the loop's fallback (the spiral after the servo searches a disc of
   clearance/2 around the servoed position, then from the nominal estimate) and
   without it (the whole search around the servoed position, as before).

Prints the figures and writes ``bench/drift.json`` (with the machine's load).

    python bench/drift.py [--card LED] [--data DIR --registry DIR] [--drift-free 50]
                          [--events 10] [--cap 10] [--kinds camera,lighting]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from plant.cell.controllers import SpiralSearch
from plant.cell.loop import run_controller
from plant.cell.servo_model import load_servo
from plant.sim.physics import Plant
from plant.sim.variation import sample_variation
from plant.workflows.collect import search_estimate
from plant.workflows.configure import ConfigureSettings, LoopReport, configure, drifted_variation
from vsdata.cards import Card, load_card

HERE = Path(__file__).resolve().parent
NEVER = 10**6  # retrain_every: the bench never retrains
FALLBACK = ConfigureSettings().trust_radius or 0.5  # the loop's default, of the clearance


def build_base(card: Card, work: Path) -> tuple[Path, Path, dict[str, Any]]:
    """The card's dataset (its insertions x 100 samples) and a model deployed from it."""
    data, registry = work / "data", work / "registry"
    env = dict(os.environ)
    began = time.perf_counter()
    build = ["vsdata.cli", "build", "--source", "sim", "--card", card.name, "--out", str(data)]
    train = ["models.cli", "train", "--data", str(data), "--registry", str(registry)]
    for cmd in (build, [*train, "--deploy", "--no-leaky-contrast"]):
        proc = subprocess.run(
            [sys.executable, "-m", *cmd, "--quiet"], capture_output=True, text=True, env=env
        )
        if proc.returncode != 0:
            raise SystemExit(f"bench/drift.py: {' '.join(cmd[:2])} failed: {proc.stderr[-500:]}")
    return data, registry, {"built_here": True, "seconds": time.perf_counter() - began}


def run_loop(card: Card, data: Path, registry: Path, **settings: Any) -> LoopReport:
    """One run of the configure loop that never collects nor retrains (the deployed model
    serves until a detection, then the loop stops)."""
    s = ConfigureSettings(max_collected=0, retrain_every=NEVER, **settings)
    return configure(card, registry, data, s, log=lambda _m: None)


def drift_free(card: Card, data: Path, registry: Path, n: int) -> dict[str, Any]:
    """Servoed insertions without drift until ``n``; every detection is a false alarm."""
    rows: list[dict[str, Any]] = []
    alarms: list[dict[str, Any]] = []
    seed = 1000
    while len(rows) < n:
        left = n - len(rows)
        report = run_loop(
            card, data, registry, seed=seed, max_insertions=left, servo_insertions=left
        )
        served = [r for r in report.insertions if r["servo"]]
        if not served:
            raise SystemExit("bench/drift.py: the deployed model does not servo (none deployed?)")
        rows += served
        alarms += [{"seed": seed, **e.as_dict()} for e in report.drift_events]
        seed += 1
    retro = np.array([r["retrospective_residual_mm"] or 0.0 for r in rows])
    true = np.array([r["true_residual_mm"] for r in rows])
    times = np.array([r["time"]["total"] for r in rows])
    return {
        "servoed_insertions": len(rows),
        "false_alarms": len(alarms),
        "alarms": alarms,
        "inserted": int(sum(r["success"] for r in rows)),
        "first_attempt": int(sum(r["attempts"] == 1 for r in rows)),
        "fell_back": int(sum(r["fell_back"] for r in rows)),
        "retrospective_residual_mm": _stats(retro),
        "true_residual_mm": {**_stats(true), "rms": float(np.sqrt(np.mean(true**2)))},
        "beyond_half_clearance": int(np.sum(retro > card.clearance / 2 * 1e3)),
        "max_drift_statistic_mm": float(max(r["drift_statistic_mm"] for r in rows)),
        "servoed_time_s": _stats(times),
    }


def spiral_only_time(
    card: Card, seed: int, kind: str, cache: dict[tuple[int, str], float]
) -> float:
    """The cell time of the same drifted plant inserted by the spiral from the nominal estimate."""
    key = (seed, kind)
    if key not in cache:
        plant = Plant(card, drifted_variation(sample_variation(card, seed), kind), seed=seed)
        try:
            search = SpiralSearch.from_card(card, search_estimate(card, plant), plant.l)
            outcome = run_controller(plant, search, start=plant.tcp_position, record=False)
        finally:
            plant.close()
        cache[key] = outcome.time.total
    return cache[key]


def drift_runs(
    card: Card,
    data: Path,
    registry: Path,
    kind: str,
    events: int,
    cap: int,
    trust: float | None,
    reference_s: float,
    cache: dict[tuple[int, str], float],
) -> list[dict[str, Any]]:
    """``events`` runs with the drift on from the first insertion: one event each."""
    half = card.clearance / 2 * 1e3
    out = []
    for seed in range(events):
        report = run_loop(
            card,
            data,
            registry,
            seed=seed,
            max_insertions=cap,
            servo_insertions=cap,
            drift_at=0,
            drift_kind=kind,
            trust_radius=trust,
        )
        served = [r for r in report.insertions if r["servo"]]
        ev = report.drift_events[0].against(reference_s) if report.drift_events else None
        upto = ev.detected_at if ev is not None else served[-1]["index"]
        span = [r for r in served if r["index"] <= upto]
        spiral = [spiral_only_time(card, r["seed"], kind, cache) for r in span]
        time_s = float(sum(r["time"]["total"] for r in span))
        residuals = [r["retrospective_residual_mm"] for r in span]
        out.append(
            {
                "seed": seed,
                "detected": ev is not None,
                "delay_servoed": len(span) if ev is not None else None,
                "servoed_until_stop": len(span),
                "beyond_half_clearance": sum(x is None or x > half for x in residuals),
                "retrospective_residual_mm": residuals,
                "true_residual_mm": [r["true_residual_mm"] for r in span],
                "attempts": [r["attempts"] for r in span],
                "fell_back": [r["fell_back"] for r in span],
                "time_s": time_s,
                "time_lost_s": time_s - len(span) * reference_s,
                "spiral_only_time_s": float(sum(spiral)),
                "over_spiral_s": time_s - float(sum(spiral)),
                "event": None if ev is None else ev.as_dict(),
            }
        )
    return out


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Delay, share detected within 2, time lost per event."""
    hit = [r for r in runs if r["detected"]]
    delays = [r["delay_servoed"] for r in hit]
    drifted_rows = [x for r in runs for x in r["retrospective_residual_mm"]]
    return {
        "events": len(runs),
        "detected": len(hit),
        "delay_servoed": {
            "median": float(np.median(delays)) if delays else None,
            "max": max(delays) if delays else None,
            "within_2": sum(d <= 2 for d in delays),
            "histogram": {str(d): delays.count(d) for d in sorted(set(delays))},
        },
        # the detecting insertion was the n-th of the run with r beyond clearance/2 (a
        # failure counts): n <= 2 is the requirement; 0 when smaller residuals added up
        "detected_at_nth_beyond_half_clearance": {
            str(n): sum(r["beyond_half_clearance"] == n for r in hit)
            for n in sorted({r["beyond_half_clearance"] for r in hit})
        },
        "undetected_with_a_residual_beyond_half_clearance": sum(
            r["beyond_half_clearance"] > 0 for r in runs if not r["detected"]
        ),
        "share_of_drifted_servoed_beyond_half_clearance": (
            sum(r["beyond_half_clearance"] for r in runs) / max(1, len(drifted_rows))
        ),
        "drifted_servoed_insertions": len(drifted_rows),
        "time_lost_s_per_event": _stats(np.array([r["time_lost_s"] for r in runs])),
        "over_spiral_s_per_event": _stats(np.array([r["over_spiral_s"] for r in runs])),
        "mean_time_per_drifted_servoed_insertion_s": float(
            sum(r["time_s"] for r in runs) / max(1, sum(r["servoed_until_stop"] for r in runs))
        ),
        "mean_spiral_only_time_s": float(
            sum(r["spiral_only_time_s"] for r in runs)
            / max(1, sum(r["servoed_until_stop"] for r in runs))
        ),
    }


def _stats(x: np.ndarray[Any, Any]) -> dict[str, float]:
    if x.size == 0:
        return {}
    return {
        "mean": float(np.mean(x)),
        "median": float(np.median(x)),
        "p95": float(np.percentile(x, 95)),
        "max": float(np.max(x)),
        "min": float(np.min(x)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--card", default="LED")
    ap.add_argument("--data", type=Path, help="dataset of the deployed model (else built)")
    ap.add_argument("--registry", type=Path, help="registry with CARD@deployed (else trained)")
    ap.add_argument("--drift-free", type=int, default=50, help="drift-free servoed insertions")
    ap.add_argument("--events", type=int, default=10, help="drift events per kind")
    ap.add_argument("--cap", type=int, default=10, help="servoed insertions per drift run")
    ap.add_argument("--kinds", default="camera,lighting")
    ap.add_argument("--out", type=Path, default=HERE / "drift.json")
    args = ap.parse_args()
    if (args.data is None) != (args.registry is None):
        raise SystemExit("bench/drift.py: give both --data and --registry, or neither")
    card = load_card(args.card)
    load_before = list(os.getloadavg())
    began = time.perf_counter()
    work = Path(tempfile.mkdtemp(prefix="bench_drift_"))
    try:
        if args.data is None:
            data, registry, base = build_base(card, work)
        else:  # a copy: the loop may write to both
            data, registry = work / "data", work / "registry"
            shutil.copytree(args.data, data)
            shutil.copytree(args.registry, registry)
            base = {"built_here": False, "data": str(args.data), "registry": str(args.registry)}
        model = load_servo(f"{card.name}@deployed", registry)
        metrics = getattr(model.regressor, "metadata", {}).get("metrics", {})
        base["deployed"] = model.ref
        base["deployed_metrics"] = {
            k: metrics.get(k) for k in ("val_rmse_mm", "test_rmse_mm", "gate_threshold_mm")
        }
        base["dataset_insertions"] = len(list((data / "insertions").iterdir()))
        free = drift_free(card, data, registry, args.drift_free)
        reference = free["servoed_time_s"]["median"]
        print(
            f"drift-free: {free['servoed_insertions']} servoed insertions, {free['false_alarms']}"
            f" false alarm(s); {free['first_attempt']} at the first attempt; retrospective"
            f" residual max {free['retrospective_residual_mm']['max']:.3f} mm, true RMS"
            f" {free['true_residual_mm']['rms']:.3f} mm (clearance/2"
            f" {card.clearance / 2 * 1e3:.3f} mm); CUSUM max {free['max_drift_statistic_mm']:.3f}"
            f" mm; a servoed insertion takes {reference:.2f} s (median)"
        )
        cache: dict[tuple[int, str], float] = {}
        kinds: dict[str, Any] = {}
        for kind in args.kinds.split(","):
            kinds[kind] = {}
            for label, trust in (("fallback", FALLBACK), ("no_fallback", None)):
                runs = drift_runs(
                    card, data, registry, kind, args.events, args.cap, trust, reference, cache
                )
                s = summarise(runs)
                kinds[kind][label] = {"summary": s, "runs": runs}
                d, nth = s["delay_servoed"], s["detected_at_nth_beyond_half_clearance"]
                print(
                    f"{kind:8s} {label:11s}: detected {s['detected']}/{s['events']}, delay"
                    f" {d['histogram']} servoed insertions ({d['within_2']} within 2), at the"
                    f" n-th residual beyond clearance/2 {nth},"
                    f" undetected with one {s['undetected_with_a_residual_beyond_half_clearance']},"
                    f" {s['share_of_drifted_servoed_beyond_half_clearance']:.0%} of the drifted"
                    f" servoed insertions beyond clearance/2; time lost"
                    f" per event mean {s['time_lost_s_per_event']['mean']:.1f} s (max"
                    f" {s['time_lost_s_per_event']['max']:.1f}), against spiral-only mean"
                    f" {s['over_spiral_s_per_event']['mean']:+.1f} s; a drifted servoed"
                    f" insertion {s['mean_time_per_drifted_servoed_insertion_s']:.1f} s,"
                    f" spiral-only {s['mean_spiral_only_time_s']:.1f} s"
                )
    finally:
        shutil.rmtree(work, ignore_errors=True)
    result = {
        "machine": {
            "cpus": os.cpu_count(),
            "load_average_before": load_before,
            "load_average_after": list(os.getloadavg()),
            "wall_seconds": time.perf_counter() - began,
        },
        "card": card.name,
        "clearance_mm": card.clearance * 1e3,
        "detector": {
            "statistic": "one-sided CUSUM of the retrospective residual r (mm):"
            " S = max(0, S + r - k); drift when S > h; a failed insertion counts k + 2h",
            "k_mm": ConfigureSettings().drift_allowance * card.clearance * 1e3,
            "h_mm": ConfigureSettings().drift_level * card.clearance * 1e3,
            "trust_radius_mm": FALLBACK * card.clearance * 1e3,
        },
        "definitions": {
            "delay_servoed": "servoed insertions from the drift's onset (the run's first"
            " insertion) to the detection, both included",
            "time_lost_s": "cell time of those insertions minus, for each, the median time of"
            " a drift-free servoed insertion (drift_free.servoed_time_s.median)",
            "over_spiral_s": "cell time of those insertions minus that of the same plants"
            " inserted spiral-only from the nominal estimate (what the cell does once it"
            " has switched the servo off)",
        },
        "settings": {
            "drift_free": args.drift_free,
            "events": args.events,
            "cap": args.cap,
            "kinds": args.kinds,
        },
        "base": base,
        "drift_free": free,
        "drift": kinds,
    }
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
