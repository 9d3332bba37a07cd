"""Benchmark: self-supervised collection in simulation, and the spiral search's attempts.

1. Labelled samples per second of ``vsdata build --source sim`` (the CLI, in a
   subprocess, ``--resolution 128``, the card's 2 cameras, its insertions and
   100 samples per insertion), against baselines measured in the same run: the
   rate of the renderer alone (``Plant.crops()`` in a loop, the ceiling of any
   collector that renders every sample), the rate of the spiral searches alone
   (physics, per insertion), and with ``--against REV`` the same build run by
   the code of git revision ``REV`` (its files unpacked to a temporary tree
   put first on ``PYTHONPATH``).  The builds run ``--rounds`` times,
   alternating the two trees so that both see the same swings of the shared
   machine's load; the medians are reported, and the samples per CPU second of
   the build process (its threads included), which the load hardly moves.
   Figure to reach: >= 100 samples/s.
2. Spiral attempts vs initial error for tolerance 0.1 mm against the
   ``(|e| / eps)^2`` law: on the pure grid (attempts until a node within
   ``eps / 2`` of the error, i.e. a hole of exactly the tolerance) and on the
   plant (the hole estimate placed ``|e|`` from the true insertion position,
   several directions; the real hole admits a wider zone than ``eps / 2``, so
   the plant's attempts follow ``((|e| - rho) / eps)^2`` with ``rho`` the
   effective capture radius, fitted).
3. What motion blur costs a capture: an exposure of ``K`` sub-frames along a moving TCP
   (``Plant.begin_exposure``, ``K`` x (a new TCP pose, ``add_subframe``),
   ``end_exposure``: the card's cameras, its conditions of the clean world) against the
   still capture ``Plant.crops()`` timed in the same rounds, alternating, as a ratio.

Parts 1 and 3 run in the world of ``--conditions`` (default: the card's default world, as
``vsdata build`` does): the build, the renderer baseline, the searches and the blurred
captures all in it, so that the ratios compare like with like.  Part 2's plant law stays in
the clean world (the law is the spiral's geometry).

Prints the figures and writes ``bench/collect.json`` (``--blur-only`` runs part 3 alone
and updates that part of the file).

    python bench/collect.py [--card LED] [--insertions N] [--directions 4] [--quick]
                            [--conditions default]
                            [--against REV] [--rounds 3] [--blur-only] [--subframes 1,2,4,8]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from plant.cell.controllers import hex_spacing, hex_spiral_nodes
from plant.cell.loop import spiral_insert
from plant.sim.conditions import DEFAULT_WORLD, parse_world
from plant.sim.physics import Plant
from plant.workflows.collect import with_resolution
from vsdata.cards import load_card

HERE = Path(__file__).resolve().parent
EPS = 1e-4  # the paper's search tolerance, 0.1 mm


def bench_build(
    card_name: str,
    insertions: int,
    samples: int,
    resolution: int,
    world: str,
    tree: Path | None = None,
) -> dict[str, Any]:
    """Run ``vsdata build --source sim`` and time it end to end and in-process.

    ``tree``: a source tree of another revision, put first on ``PYTHONPATH`` (its
    ``plant``, ``vsdata`` and ``cards`` then run instead of this checkout's).
    """
    tmp = Path(tempfile.mkdtemp(prefix="bench_collect_"))
    out = tmp / "ds"
    cmd = [sys.executable, "-m", "vsdata.cli", "build", "--source", "sim", "--out", str(out)]
    cmd += ["--card", card_name, "--insertions", str(insertions), "--samples", str(samples)]
    cmd += ["--resolution", str(resolution), "--conditions", world, "--json", "--quiet"]
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(tree), env.get("PYTHONPATH", "")]).rstrip(
            os.pathsep
        )
    load = list(os.getloadavg())
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    began = time.perf_counter()
    # Run from the tree: ``python -m`` puts the working directory first on sys.path.
    cwd = tree if tree is not None else HERE.parent
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=cwd)
    wall = time.perf_counter() - began
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    shutil.rmtree(tmp, ignore_errors=True)
    if proc.returncode != 0:
        raise SystemExit(f"bench/collect.py: vsdata build failed: {proc.stderr.strip()}")
    summary = json.loads(proc.stdout)
    return {
        "command": " ".join(cmd[1:]),
        "load_average_before": load,
        "insertions": summary["insertions"],
        "samples": summary["samples"],
        "failed_searches": len(summary["failed_searches"]),
        "mean_attempts": summary["mean_attempts"],
        "wall_seconds_end_to_end": wall,
        "wall_seconds_in_build": summary["wall_seconds"],
        "samples_per_second_end_to_end": summary["samples"] / wall,
        "samples_per_second_in_build": summary["samples_per_second"],
        "cpu_seconds": cpu,
        "samples_per_cpu_second": summary["samples"] / cpu,
    }


def unpack_revision(rev: str) -> Path:
    """The files of git revision ``rev`` of this repository, unpacked to a temporary tree."""
    tree = Path(tempfile.mkdtemp(prefix="bench_collect_rev_"))
    archive = subprocess.run(
        ["git", "-C", str(HERE.parent), "archive", rev], capture_output=True, check=False
    )
    if archive.returncode != 0:
        raise SystemExit(f"bench/collect.py: git archive {rev}: {archive.stderr.decode().strip()}")
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive.stdout, check=True)
    return tree


def bench_render(card_name: str, resolution: int, world: str, frames: int = 100) -> dict[str, Any]:
    """Baseline: ``Plant.crops()`` (render every camera + extract) in a loop, nothing else;
    each a new capture (its lights, occluders and noise), as the build's are."""
    card = with_resolution(load_card(card_name), resolution)
    plant = Plant(card, seed=0, world=world)
    start = plant.tcp_position
    step = np.array([1e-6, 0.0, 0.0])
    plant.crops()
    began = time.perf_counter()
    for i in range(frames):
        plant.place(start + step * (i % 2))  # a new state: a new capture
        plant.crops()
    seconds = time.perf_counter() - began
    plant.close()
    return {
        "world": world,
        "samples": frames,
        "seconds": seconds,
        "samples_per_second": frames / seconds,
    }


def bench_blur(
    card_name: str, subframes: list[int], world: str, frames: int = 40, rounds: int = 5
) -> dict[str, Any]:
    """Seconds per capture of an exposure of ``K`` sub-frames along a moving TCP (0.3 mm
    in the plane over the exposure) against the still capture in the same rounds."""
    card = load_card(card_name)
    plant = Plant(card, seed=0, world=world)
    start = plant.tcp_position
    sweep = np.array([0.3e-3, 0.0, 0.0])
    plant.crops()
    times: dict[str, list[float]] = {"still": [], **{str(k): [] for k in subframes}}
    for _ in range(rounds):
        began = time.perf_counter()
        for i in range(frames):
            plant.place(start + sweep * (i % 2))
            plant.crops()
        times["still"].append((time.perf_counter() - began) / frames)
        for k in subframes:
            began = time.perf_counter()
            for _ in range(frames):
                plant.begin_exposure()
                for j in range(k):
                    plant.place(start + sweep * (j + 0.5) / k)
                    plant.add_subframe()
                plant.end_exposure()
            times[str(k)].append((time.perf_counter() - began) / frames)
    plant.close()
    still = float(np.median(times["still"]))
    rows = []
    for k in subframes:
        ratios = [b / a for a, b in zip(times["still"], times[str(k)], strict=True)]
        rows.append(
            {
                "subframes": k,
                "ms_per_capture": 1e3 * float(np.median(times[str(k)])),
                "ratio_to_still": float(np.median(ratios)),
                "ratio_per_round": ratios,
            }
        )
    return {
        "card": card_name,
        "world": world,
        "cameras": card.cameras.count,
        "image_size": list(card.cameras.image_size),
        "rounds": rounds,
        "frames_per_round": frames,
        "still_ms_per_capture": 1e3 * still,
        "blur": rows,
        "load_average": list(os.getloadavg()),
    }


def _print_blur(blur: dict[str, Any]) -> None:
    w, h = blur["image_size"]
    print(
        f"== motion blur: {blur['card']}, {blur['cameras']} cameras of {w}x{h} px,"
        f" medians of {blur['rounds']} alternating rounds of {blur['frames_per_round']}"
    )
    print(f"baseline still capture (Plant.crops): {blur['still_ms_per_capture']:.2f} ms")
    for row in blur["blur"]:
        print(
            f"  {row['subframes']} sub-frames: {row['ms_per_capture']:.2f} ms per capture,"
            f" x{row['ratio_to_still']:.2f} the still capture"
        )


def bench_search(card_name: str, insertions: int, world: str) -> dict[str, Any]:
    """Baseline: the collection's spiral searches alone (physics and controller), the very
    searches of the build (:class:`plant.workflows.collect.CollectionHooks`' controller)."""
    from plant.cell.loop import run_controller
    from plant.sim.variation import sample_variation
    from plant.workflows.collect import SEARCH_CONTROL_PERIOD, CollectionHooks, insertion_seed

    card = load_card(card_name)
    wall = sim = 0.0
    attempts = []
    for i in range(insertions):
        s = insertion_seed(0, i)
        plant = Plant(card, sample_variation(card, s, parse_world(world)), seed=s)
        began = time.perf_counter()
        search_ctl = CollectionHooks().controller(card, plant)
        outcome = run_controller(
            plant, search_ctl, control_period=SEARCH_CONTROL_PERIOD, record=False
        )
        wall += time.perf_counter() - began
        sim += outcome.time.total
        attempts.append(outcome.attempts)
    return {
        "insertions": insertions,
        "attempts": attempts,
        "wall_seconds_per_insertion": wall / insertions,
        "sim_seconds_per_insertion": sim / insertions,
        "real_time_factor": sim / wall,
    }


def grid_law(errors_mm: list[float], directions: int = 720) -> dict[str, Any]:
    """Attempts of the hex spiral until a node within eps/2 of the error (a hole of exactly eps)."""
    nodes = hex_spiral_nodes(EPS, max(errors_mm) * 1e-3 + 2 * EPS)
    rows: list[dict[str, Any]] = []
    phis = np.linspace(0, 2 * np.pi, directions, endpoint=False)
    for e_mm in errors_mm:
        pts = e_mm * 1e-3 * np.stack([np.cos(phis), np.sin(phis)], axis=1)
        d = np.linalg.norm(pts[:, None, :] - nodes[None, :, :], axis=2)
        first = np.argmax(d <= EPS / 2 * (1 + 1e-9), axis=1) + 1
        rows.append(
            {
                "error_mm": e_mm,
                "mean_attempts": float(first.mean()),
                "max_attempts": int(first.max()),
            }
        )
    fit = [r for r in rows if r["error_mm"] >= 0.2]
    x = np.array([r["error_mm"] * 1e-3 / EPS for r in fit])
    y = np.array([r["mean_attempts"] for r in fit])
    slope = float(np.polyfit(np.log(x), np.log(y), 1)[0])
    c = float(np.sum(y * x**2) / np.sum(x**4))  # least squares of y = c x^2
    # Geometry: a node per (sqrt(3)/2) a^2 of plane, so a disc of |e| holds pi |e|^2 / that.
    a = hex_spacing(EPS)
    return {
        "rows": rows,
        "loglog_slope": slope,
        "c_fit": c,
        "c_theory": float(np.pi / (np.sqrt(3) / 2 * (a / EPS) ** 2)),
    }


def plant_law(card_name: str, errors_mm: list[float], directions: int) -> dict[str, Any]:
    """Attempts on the plant with the hole estimate |e| from the true insertion position."""
    card = load_card(card_name)
    rows: list[dict[str, Any]] = []
    for e_mm in errors_mm:
        att, times = [], []
        for k in range(directions):
            plant = Plant(card, seed=1000 + k)
            truth = plant.true_success_tcp
            phi = 2 * np.pi * (k + 0.5) / directions + 0.3 * e_mm
            estimate = truth + e_mm * 1e-3 * np.array([np.cos(phi), np.sin(phi), 0.0])
            plant.reset(estimate + np.array([0.0, 0.0, card.robot.approach_height]))
            radius = max(card.collection.search_radius, e_mm * 1e-3 + card.clearance)
            outcome = spiral_insert(
                plant, card, hole_estimate=estimate, search_radius=radius, control_period=0.002
            )
            if not outcome.success:
                raise SystemExit(f"bench/collect.py: the search failed at |e| = {e_mm} mm")
            att.append(outcome.attempts)
            times.append(outcome.time.total)
            plant.close()
        rows.append(
            {
                "error_mm": e_mm,
                "mean_attempts": float(np.mean(att)),
                "attempts": att,
                "mean_search_seconds": float(np.mean(times)),
                "law_(e/eps)^2": (e_mm * 1e-3 / EPS) ** 2,
            }
        )
    # Fit attempts = 1 + c ((|e| - rho)_+ / eps)^2 over rho on a grid (least squares in c).
    e = np.array([r["error_mm"] * 1e-3 for r in rows])
    y = np.array([r["mean_attempts"] for r in rows])
    best: tuple[float, float, float] | None = None
    for rho in np.linspace(0.0, card.clearance, 61):
        x = np.clip(e - rho, 0.0, None) / EPS
        if not np.any(x > 0):
            continue
        c = float(np.sum((y - 1) * x**2) / np.sum(x**4))
        sse = float(np.sum((1 + c * x**2 - y) ** 2))
        if best is None or sse < best[2]:
            best = (float(rho), c, sse)
    assert best is not None
    big = [r for r in rows if r["error_mm"] >= 0.4]
    slope = None
    if len(big) >= 2:
        slope = float(
            np.polyfit(
                np.log([r["error_mm"] for r in big]), np.log([r["mean_attempts"] for r in big]), 1
            )[0]
        )
    return {
        "card": card_name,
        "clearance_mm": card.clearance * 1e3,
        "directions": directions,
        "rows": rows,
        "fit": {
            "rho_mm": best[0] * 1e3,
            "c": best[1],
            "rms_residual": float(np.sqrt(best[2] / len(rows))),
        },
        "loglog_slope_e_ge_0.4mm": slope,
    }


def _print_build(label: str, build: dict[str, Any], render: dict[str, Any]) -> None:
    print(
        f"{label}: {build['samples']} samples in {build['wall_seconds_end_to_end']:.1f} s:"
        f" {build['samples_per_second_end_to_end']:.1f} samples/s end to end,"
        f" {build['samples_per_second_in_build']:.1f} in the build,"
        f" {build['samples_per_cpu_second']:.1f} per CPU second,"
        f" {build['mean_attempts']:.1f} spiral attempts per insertion"
        f" (target >= 100; renderer ceiling {render['samples_per_second']:.1f};"
        f" load {build['load_average_before'][0]:.1f})"
    )


def _median_build(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The rounds' medians of the rates and times, with every round kept under ``rounds``."""
    out = dict(runs[0])
    for key in (
        "wall_seconds_end_to_end",
        "wall_seconds_in_build",
        "samples_per_second_end_to_end",
        "samples_per_second_in_build",
        "cpu_seconds",
        "samples_per_cpu_second",
    ):
        out[key] = float(np.median([r[key] for r in runs]))
    out["load_average_before"] = runs[0]["load_average_before"]
    out["rounds"] = runs
    return out


def main() -> None:
    """Run the benchmarks, print the figures, write bench/collect.json."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--card", default="LED")
    parser.add_argument(
        "--insertions", type=int, default=None, help="insertions to build (default: the card's)"
    )
    parser.add_argument("--samples", type=int, default=100)
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--directions", type=int, default=4)
    parser.add_argument("--quick", action="store_true", help="fewer errors (a smoke run)")
    parser.add_argument(
        "--against",
        metavar="REV",
        default=None,
        help="also run the build with the code of this git revision (e.g. HEAD~3), same load",
    )
    parser.add_argument(
        "--rounds", type=int, default=3, help="builds per tree, alternating (default 3)"
    )
    parser.add_argument("--blur-only", action="store_true", help="part 3 alone")
    parser.add_argument(
        "--conditions",
        default=DEFAULT_WORLD,
        help=f"the world of parts 1 and 3 (default {DEFAULT_WORLD})",
    )
    parser.add_argument("--subframes", default="1,2,4,8", help="sub-frame counts of part 3")
    args = parser.parse_args()
    try:
        subframes = [int(k) for k in args.subframes.split(",")]
        if not subframes or min(subframes) < 1:
            raise ValueError
    except ValueError:
        print(f"bench/collect.py: --subframes: expected counts >= 1, got {args.subframes!r}")
        raise SystemExit(2) from None
    path = HERE / "collect.json"
    if args.blur_only:
        blur = bench_blur(args.card, subframes, args.conditions)
        _print_blur(blur)
        previous = json.loads(path.read_text()) if path.exists() else {}
        previous["blur"] = blur
        _write(path, previous)
        return
    if args.insertions is None:
        args.insertions = load_card(args.card).collection.insertions

    print(f"== collection: vsdata build --source sim, {args.card}, r = {args.resolution}")
    render = bench_render(args.card, args.resolution, args.conditions)
    print(f"baseline renderer alone (Plant.crops): {render['samples_per_second']:.1f} samples/s")
    search = bench_search(args.card, args.insertions, args.conditions)
    print(
        f"baseline spiral searches alone: {search['wall_seconds_per_insertion']:.2f} s wall"
        f" per insertion ({np.mean(search['attempts']):.1f} attempts,"
        f" {search['sim_seconds_per_insertion']:.1f} s simulated,"
        f" real-time factor {search['real_time_factor']:.1f})"
    )
    tree = unpack_revision(args.against) if args.against is not None else None
    ours: list[dict[str, Any]] = []
    theirs: list[dict[str, Any]] = []
    try:
        # Rounds alternate this tree's build and the other revision's, so that both see
        # the same swings of the machine's load; the medians are the figures.
        for _ in range(args.rounds):
            ours.append(
                bench_build(
                    args.card, args.insertions, args.samples, args.resolution, args.conditions
                )
            )
            _print_build("vsdata build", ours[-1], render)
            if tree is not None:
                theirs.append(
                    bench_build(
                        args.card,
                        args.insertions,
                        args.samples,
                        args.resolution,
                        args.conditions,
                        tree,
                    )
                )
                _print_build(f"  the same at {args.against}", theirs[-1], render)
    finally:
        if tree is not None:
            shutil.rmtree(tree, ignore_errors=True)
    build = _median_build(ours)
    _print_build(f"median of {args.rounds}", build, render)
    against = None
    if args.against is not None:
        against = _median_build(theirs)
        against["revision"] = args.against
        against["commit"] = subprocess.run(
            ["git", "-C", str(HERE.parent), "rev-parse", args.against],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        for key in ("samples_per_second_end_to_end", "samples_per_cpu_second"):
            against[f"speedup_{key}"] = build[key] / against[key]
        print(
            f"  at {args.against} (median): {against['samples_per_second_end_to_end']:.1f}"
            f" samples/s end to end, {against['samples_per_cpu_second']:.1f} per CPU second;"
            f" this tree: x{against['speedup_samples_per_second_end_to_end']:.2f} end to end,"
            f" x{against['speedup_samples_per_cpu_second']:.2f} per CPU second"
        )

    errors = [0.0, 0.1, 0.2, 0.3, 0.5, 0.7, 1.0] if not args.quick else [0.0, 0.2, 0.5]
    print("== spiral attempts vs initial error, tolerance 0.1 mm")
    grid = grid_law([0.1, 0.2, 0.3, 0.5, 0.7, 1.0, 1.5])
    print(
        f"grid (hole of exactly eps): log-log slope {grid['loglog_slope']:.2f} (law: 2),"
        f" attempts = {grid['c_fit']:.2f} (|e|/eps)^2 (geometry: {grid['c_theory']:.2f})"
    )
    for row in grid["rows"]:
        law = grid["c_fit"] * (row["error_mm"] * 10) ** 2
        print(f"  |e| = {row['error_mm']:.1f} mm: {row['mean_attempts']:7.1f}  (law {law:7.1f})")
    plant = plant_law(args.card, errors, args.directions)
    fit = plant["fit"]
    print(
        f"plant {args.card} (clearance {plant['clearance_mm']:.2f} mm): attempts = 1 +"
        f" {fit['c']:.2f} ((|e| - {fit['rho_mm']:.3f} mm) / eps)^2, rms residual"
        f" {fit['rms_residual']:.1f}; log-log slope for |e| >= 0.4 mm:"
        f" {plant['loglog_slope_e_ge_0.4mm']}"
    )
    print("   |e| mm   attempts   (|e|/eps)^2   search s   fit")
    for row in plant["rows"]:
        x = max(row["error_mm"] * 1e-3 - fit["rho_mm"] * 1e-3, 0.0) / EPS
        print(
            f"   {row['error_mm']:5.2f}   {row['mean_attempts']:8.1f}"
            f"   {row['law_(e/eps)^2']:11.1f}"
            f"   {row['mean_search_seconds']:8.2f}   {1 + fit['c'] * x * x:5.1f}"
        )
    result = {
        "machine": {"cpus": os.cpu_count(), "load_average": list(os.getloadavg())},
        "collection": {
            "card": args.card,
            "resolution": args.resolution,
            "world": args.conditions,
            "cameras": load_card(args.card).cameras.count,
            "build": build,
            "build_against_revision": against,
            "baseline_render": render,
            "baseline_search": search,
            "target_samples_per_second": 100,
        },
        "spiral": {"tolerance_mm": EPS * 1e3, "grid": grid, "plant": plant},
    }
    blur = bench_blur(args.card, subframes, args.conditions)
    _print_blur(blur)
    result["blur"] = blur
    _write(path, result)


def _write(path: Path, result: dict[str, Any]) -> None:
    """Write ``result`` to ``path`` atomically (a temporary file, then ``os.replace``)."""
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=2) + "\n")
    os.replace(tmp, path)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
