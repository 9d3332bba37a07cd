"""Benchmark: the fleet on this machine (Ray core, local), and threads under contention.

1. Collection: labelled samples per second of ``vsdata build --source sim`` (a subprocess
   each) on one process and on Ray (``--ray local``) with 1 and 2 workers, every process
   with the same thread settings (:func:`vsdata.fleet.thread_env` of 1: one OpenMP and
   one llvmpipe thread), plus the best single-process configuration (all threads: the
   thread variables unset).  Figures to reach: 2 workers >= 1.6x 1 worker on 2 cores; Ray
   (1 worker) within 10 % of the single-process build of the same settings.  The rate is
   the build's own (from its summary: writer opened to last insertion written); the
   command's wall time, Ray's start and the actors' included, is reported beside it.
   Every build is checked equal, bit for bit, to the single-process one.  ``--rounds``
   rounds, the configurations alternating; medians.
2. Threads under contention: the wall time of a ``vszoo train`` (fixed epochs, no early
   stop) alone, and two at once, with 2 threads each under OpenMP's default wait policy
   (threads spin a while before sleeping), 2 threads each with ``OMP_WAIT_POLICY=PASSIVE``,
   and 1 thread each with ``PASSIVE`` (what a fleet worker of one CPU gets).
3. Data-parallel training: ``vszoo train --ddp 2`` (two processes under torchrun, gloo, the
   card's batch of 64 split 32 + 32) against one process (batch 64), ``--seeds`` seeds each,
   fixed epochs, on a small sim dataset: the val and test in-plane RMSE, mean and spread
   (sample standard deviation over the seeds).  Figure to reach: the two-process mean
   within the one-process seed-to-seed spread.
4. Configure: ``vsplant configure --cards PH,LED,C1,DSUB,C2`` one after another against
   ``--ray local --workers 2``, with reduced settings (12 insertions, one training of 10
   epochs, the clean world), or with ``--full`` at the cards' own settings (their
   collections, epochs and gates, the default world: a card runs until its model passes
   the gate or its insertion cap).

The machine is shared (other engineers, a background dataset and training job): the load
average before and after each part is recorded with the figures.

Prints the figures and writes ``bench/fleet.json``.

    python bench/fleet.py [--insertions 12] [--samples 100] [--epochs 4] [--seeds 3]
                          [--only PART | --skip PART ...]
"""

from __future__ import annotations

import argparse
import filecmp
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO))

from vsdata.fleet import THREAD_VARS, thread_env  # noqa: E402

BASE_ENV = {k: v for k, v in os.environ.items() if k not in (*THREAD_VARS, "OMP_WAIT_POLICY")}
BASE_ENV.setdefault("MUJOCO_GL", "egl")
BASE_ENV["RAY_USAGE_STATS_ENABLED"] = "0"
CARDS = ("PH", "LED", "C1", "DSUB", "C2")


def median(values: list[float]) -> float:
    ordered = sorted(values)
    n = len(ordered)
    return ordered[n // 2] if n % 2 else 0.5 * (ordered[n // 2 - 1] + ordered[n // 2])


def load() -> float:
    return os.getloadavg()[0]


def run(cmd: list[str], env: dict[str, str], timeout: float = 3600) -> tuple[float, str, str]:
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    wall = time.perf_counter() - t0
    if done.returncode not in (0, 1):
        raise SystemExit(f"{' '.join(cmd[:6])}... exit {done.returncode}: {done.stderr[-1500:]}")
    return wall, done.stdout, done.stderr


def same_tree(a: Path, b: Path) -> bool:
    left = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    right = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    return left == right and all(filecmp.cmp(a / p, b / p, shallow=False) for p in left)


def bench_collect(tmp: Path, insertions: int, samples: int, rounds: int) -> dict[str, Any]:
    args = ["--card", "LED", "--insertions", str(insertions), "--samples", str(samples)]
    args += ["--conditions", "none", "--seed", "0", "--quiet", "--json"]
    one = {**BASE_ENV, **thread_env(1)}
    configs = {
        "single, 1 thread": ([], one),
        "ray, 1 worker": (["--ray", "local", "--workers", "1"], one),
        "ray, 2 workers": (["--ray", "local", "--workers", "2"], one),
        "single, all threads": ([], dict(BASE_ENV)),
    }
    out: dict[str, Any] = {"insertions": insertions, "samples": samples, "rounds": rounds}
    rows: dict[str, list[dict[str, Any]]] = {name: [] for name in configs}
    reference = tmp / "reference"
    cmd = [sys.executable, "-m", "vsdata.cli", "build", "--source", "sim", "--out"]
    run([*cmd, str(reference), *args], configs["single, 1 thread"][1])
    for k in range(rounds):  # the configurations alternate, so all see the load's swings
        for name, (extra, env) in configs.items():
            target = tmp / f"{name.replace(' ', '_').replace(',', '')}-{k}"
            before = load()
            wall, stdout, _ = run([*cmd, str(target), *args, *extra], env)
            summary = json.loads(stdout)
            row = {
                "samples_per_second": summary["samples_per_second"],
                "build_seconds": summary["wall_seconds"],
                "command_seconds": wall,
                "command_samples_per_second": summary["samples"] / wall,
                "equal_to_single_process": same_tree(reference, target),
                "load_before": before,
                "load_after": load(),
            }
            shutil.rmtree(target)
            rows[name].append(row)
            print(
                f"collect {name:<20} {row['samples_per_second']:6.1f} samples/s (build),"
                f" {row['command_samples_per_second']:6.1f} with start-up ({wall:.0f} s);"
                f" equal: {row['equal_to_single_process']}; load {before:.1f}",
                flush=True,
            )
    out["runs"] = {}
    for name, got in rows.items():
        out["runs"][name] = {
            "samples_per_second": median([g["samples_per_second"] for g in got]),
            "command_seconds": median([g["command_seconds"] for g in got]),
            "equal_to_single_process": all(g["equal_to_single_process"] for g in got),
            "rounds": got,
        }
    r = out["runs"]
    out["speedup_2_vs_1_worker"] = (
        r["ray, 2 workers"]["samples_per_second"] / r["ray, 1 worker"]["samples_per_second"]
    )
    out["ray_overhead"] = (
        r["single, 1 thread"]["samples_per_second"] / r["ray, 1 worker"]["samples_per_second"] - 1
    )
    out["ray_overhead_with_startup"] = (
        r["ray, 1 worker"]["command_seconds"] / r["single, 1 thread"]["command_seconds"] - 1
    )
    out["best_single_process"] = max(
        ("single, 1 thread", "single, all threads"), key=lambda k: r[k]["samples_per_second"]
    )
    print(
        f"collect (medians of {rounds}): 2 workers / 1 worker ="
        f" {out['speedup_2_vs_1_worker']:.2f}x (target >= 1.6x);"
        f" Ray overhead {100 * out['ray_overhead']:+.1f} % of the build (target <= 10 %),"
        f" {100 * out['ray_overhead_with_startup']:+.1f} % with Ray's start-up",
        flush=True,
    )
    return out


def bench_threads(tmp: Path, data: Path, epochs: int) -> dict[str, Any]:
    def train_cmd(k: int) -> list[str]:
        return [
            sys.executable, "-m", "models.cli", "train", "--data", str(data), "--card", "LED",
            "--registry", str(tmp / f"zoo{k}"), "--epochs", str(epochs), "--patience",
            str(epochs), "--no-leaky-contrast", "--quiet", "--json",
        ]  # fmt: skip

    def env_for(threads: int, passive: bool) -> dict[str, str]:
        env = dict(BASE_ENV)
        for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            env[k] = str(threads)
        if passive:
            env["OMP_WAIT_POLICY"] = "PASSIVE"
        return env

    def together(n: int, env: dict[str, str]) -> list[float]:
        t0 = time.perf_counter()
        procs = [
            subprocess.Popen(
                train_cmd(k), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
            )
            for k in range(n)
        ]
        walls = []
        for p in procs:
            _, err = p.communicate(timeout=3600)
            if p.returncode not in (0, 1):
                raise SystemExit(f"vszoo train exit {p.returncode}: {err[-1000:]}")
            walls.append(time.perf_counter() - t0)
        return walls

    scenarios = {
        "alone, 2 threads, default wait": (1, env_for(2, False)),
        "two at once, 2 threads each, default wait": (2, env_for(2, False)),
        "two at once, 2 threads each, PASSIVE": (2, env_for(2, True)),
        "two at once, 1 thread each, PASSIVE": (2, env_for(1, True)),
        "alone, 1 thread, PASSIVE": (1, env_for(1, True)),
    }
    out: dict[str, Any] = {"epochs": epochs, "runs": {}}
    for name, (n, env) in scenarios.items():
        before = load()
        walls = together(n, env)
        out["runs"][name] = {
            "wall_seconds": walls,
            "last_done_seconds": max(walls),
            "trainings_per_hour": 3600 * n / max(walls),
            "load_before": before,
            "load_after": load(),
        }
        each = ", ".join(f"{w:.0f}" for w in walls)
        print(
            f"threads {name:<44} {max(walls):6.1f} s for {n} ({each}); load {before:.1f}",
            flush=True,
        )
    return out


def bench_ddp(tmp: Path, data: Path, epochs: int, seeds: int) -> dict[str, Any]:
    import statistics

    out: dict[str, Any] = {"epochs": epochs, "seeds": seeds, "runs": {}}
    for name, extra in (("1 process", []), ("2 processes (--ddp 2)", ["--ddp", "2"])):
        rows = []
        for seed in range(seeds):
            cmd = [sys.executable, "-m", "models.cli", "train", "--data", str(data)]
            cmd += ["--card", "LED", "--registry", str(tmp / "zoo"), "--epochs", str(epochs)]
            cmd += ["--patience", str(epochs), "--seed", str(seed), "--no-leaky-contrast"]
            cmd += ["--quiet", "--json", *extra]
            wall, stdout, _ = run(cmd, {**BASE_ENV, "OMP_WAIT_POLICY": "PASSIVE"})
            m = json.loads(stdout)["metrics"]
            rows.append(
                {
                    "seed": seed,
                    "val_rmse_mm": m["val_rmse_mm"],
                    "test_rmse_mm": m.get("test_rmse_mm"),
                    "world_size": m["world_size"],
                    "wall_seconds": wall,
                }
            )
            print(
                f"ddp {name:<22} seed {seed}: val {m['val_rmse_mm']:.4f} mm, test"
                f" {m.get('test_rmse_mm') or float('nan'):.4f} mm ({wall:.0f} s)",
                flush=True,
            )
        stats: dict[str, Any] = {"rows": rows}
        for key in ("val_rmse_mm", "test_rmse_mm"):
            values = [r[key] for r in rows if r[key] is not None]
            stats[key] = {
                "mean": statistics.fmean(values),
                "sd": statistics.stdev(values) if len(values) > 1 else None,
            }
        out["runs"][name] = stats
    one, two = out["runs"]["1 process"], out["runs"]["2 processes (--ddp 2)"]
    for key in ("val_rmse_mm", "test_rmse_mm"):
        diff = two[key]["mean"] - one[key]["mean"]
        out[f"{key}_difference"] = diff
        out[f"{key}_within_spread"] = one[key]["sd"] is not None and abs(diff) <= one[key]["sd"]
        print(
            f"ddp {key}: 1 process {one[key]['mean']:.4f} +- {one[key]['sd'] or 0:.4f} mm,"
            f" 2 processes {two[key]['mean']:.4f} +- {two[key]['sd'] or 0:.4f} mm; difference"
            f" {diff:+.4f} mm, within the 1-process spread: {out[f'{key}_within_spread']}",
            flush=True,
        )
    return out


def bench_configure(tmp: Path, settings: list[str]) -> dict[str, Any]:
    """Five cards configured one after another and on Ray; ``settings`` the extra options
    (none: the cards' own, in the default world)."""
    out: dict[str, Any] = {"settings": settings or "the cards' own, default world", "runs": {}}
    for name, extra in (("one after another", []), ("ray, 2 workers", ["--ray", "local"])):
        folder = tmp / name.replace(" ", "_").replace(",", "")
        cmd = [sys.executable, "-m", "plant.cli", "configure", "--cards", ",".join(CARDS)]
        cmd += ["--registry", str(folder / "zoo"), "--data", str(folder / "data"), *settings]
        cmd += ["--json", *extra, *(["--workers", "2"] if extra else [])]
        before = load()
        wall, stdout, _ = run(cmd, dict(BASE_ENV))
        summary = json.loads(stdout)
        out["runs"][name] = {
            "wall_seconds": wall,
            "deployed": [r["card"] for r in summary["cards"] if r["status"] == "deployed"],
            "per_card_seconds": {r["card"]: r["wall_seconds"] for r in summary["cards"]},
            "per_card": {
                r["card"]: {k: r.get(k) for k in ("status", "insertions", "trainings", "error")}
                for r in summary["cards"]
            },
            "load_before": before,
            "load_after": load(),
        }
        print(f"configure 5 cards, {name:<18} {wall:6.0f} s; load {before:.1f}", flush=True)
    r = out["runs"]
    out["speedup"] = r["one after another"]["wall_seconds"] / r["ray, 2 workers"]["wall_seconds"]
    print(f"configure: 2 workers {out['speedup']:.2f}x one after another", flush=True)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--insertions", type=int, default=12)
    p.add_argument("--samples", type=int, default=100)
    p.add_argument("--epochs", type=int, default=4, help="epochs of the thread runs")
    p.add_argument("--ddp-epochs", type=int, default=15)
    p.add_argument("--rounds", type=int, default=3, help="rounds of the collection builds")
    p.add_argument("--seeds", type=int, default=3, help="seeds of the DDP comparison")
    parts = ("collect", "threads", "ddp", "configure")
    p.add_argument("--skip", action="append", default=[], choices=parts)
    p.add_argument(
        "--full", action="store_true", help="configure at the cards' own settings (long)"
    )
    p.add_argument("--only", action="append", default=[], choices=parts)
    args = p.parse_args()
    if args.only:
        args.skip = [x for x in parts if x not in args.only]
    # reduced: the cards' 12 insertions of 100 samples, one training of 10 epochs (the
    # cards': 60, several minutes each on this machine), 3 servoed insertions if it passes
    quick = [
        "--max-insertions", "20", "--min-insertions", "12", "--max-collected", "12",
        "--samples", "100", "--servo-insertions", "3", "--train-arg=--epochs=10",
        "--conditions", "none",
    ]  # fmt: skip
    result: dict[str, Any] = {
        "cpus": os.cpu_count(),
        "git": subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=REPO
        ).stdout.strip(),
        "load_start": load(),
    }
    tmp = Path(tempfile.mkdtemp(prefix="pegvs-bench-fleet-"))
    try:
        if "collect" not in args.skip:
            result["collect"] = bench_collect(
                tmp / "collect", args.insertions, args.samples, args.rounds
            )
        data = tmp / "train-data"
        if "threads" not in args.skip or "ddp" not in args.skip:
            cmd = [sys.executable, "-m", "vsdata.cli", "build", "--source", "sim", "--out"]
            cmd += [str(data), "--card", "LED", "--insertions", "8", "--samples", "40"]
            run([*cmd, "--conditions", "none", "--quiet"], dict(BASE_ENV))
        if "threads" not in args.skip:
            result["threads"] = bench_threads(tmp / "threads", data, args.epochs)
        if "ddp" not in args.skip:
            result["ddp"] = bench_ddp(tmp / "ddp", data, args.ddp_epochs, args.seeds)
        if "configure" not in args.skip:
            key = "configure_full" if args.full else "configure"
            result[key] = bench_configure(tmp / "configure", [] if args.full else quick)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    result["load_end"] = load()
    target = HERE / "fleet.json"
    if args.skip and target.exists():  # a partial run keeps the other parts' figures
        result = {**json.loads(target.read_text()), **result}
    target.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {target}")


if __name__ == "__main__":
    main()
