"""Benchmark of the plant: real-time factor during spiral searches, against the bare MJCF.

Figures (all on this machine, in this run):

- ``bare``: physics steps per second of the card's MJCF stepped in one
  ``mj_step(nstep=N)`` call (no Python per step) — the TCP hovering above the
  board, and the pins pressed on the board surface (contacts active).
- ``glue``: simulated seconds per wall second of :class:`plant.Plant` driven at
  1 kHz by a scripted attempt loop (set_target, step(1), readings() every
  physics step: the plant's own cost, no controller).
- ``spiral``: simulated seconds per wall second (and per CPU second of this
  process: the machine is shared) of complete spiral searches
  (``plant.cell.loop.spiral_insert``: the pure controller + the plant) for several
  plant variations, at control periods of 1, 2, 4 (the cell's default,
  ``plant.cell.loop.DEFAULT_CONTROL_PERIOD``) and 5 ms.
- ``render``: camera images per second (2 cameras, the card's image size) and
  crop sets per second.

Target: real-time factor >= 20 during the spiral search at the cell's default
control period; each spiral RTF is also given as a share of the bare MJCF's
RTF measured in the same run (the machine is shared: the share moves less with
the load than the RTF).  With ``--against REV`` the same benchmark of git
revision ``REV`` (its files unpacked to a temporary tree) runs right after, and
its figures are stored beside these.  The two runs are put on one machine speed
by a gauge that is the same MJCF in both: this tree's MJCF of every card,
stepped bare before, between and after the two runs.  The revisions' own MJCFs
are compared by sha256 (``mjcf_sha256``, ``same_mjcf``): where they differ, the
bare figures of each revision are its own physics, not the machine's speed.
Writes ``bench/physics.json`` next to this file, with the load average.

    python bench/physics.py [--cards LED,DSUB] [--seeds 3] [--against REV]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np

from plant import Plant, build_mjcf, no_variation
from plant.cell.loop import DEFAULT_CONTROL_PERIOD, spiral_insert
from vsdata.cards import BUILTIN_CARDS, Card, load_card

TARGET_RTF = 20.0
PERIODS = tuple(sorted({0.001, 0.002, DEFAULT_CONTROL_PERIOD, 0.005}))
HERE = Path(__file__).resolve().parent


def bare_steps_per_second(
    card: Card, pressed: bool, steps: int = 20000, xml: str | None = None
) -> float:
    """Steps/s of the raw MJCF (``xml``, else the card's from this tree): TCP held 1 mm
    above the board, or pins pressed on it."""
    model = mujoco.MjModel.from_xml_string(xml if xml is not None else build_mjcf(card))
    data = mujoco.MjData(model)
    x = card.clearance / 2 + 0.3e-3  # beside the holes: the pins land on the board
    z = -1e-3 if pressed else 1e-3
    data.qpos[:3] = (x, 0.0, max(z, 0.0))
    data.ctrl[:3] = (x, 0.0, z)
    mujoco.mj_step(model, data, nstep=200)  # settle (onto the surface when pressed)
    t0 = time.perf_counter()
    mujoco.mj_step(model, data, nstep=steps)
    return steps / (time.perf_counter() - t0)


def glue_rtf(card: Card, attempts: int = 12) -> dict[str, float]:
    """The Plant at 1 kHz: guarded descents at 3 mm/s beside and over the holes, retracts."""
    plant = Plant(card, no_variation(card))
    miss = card.clearance / 2 + 0.15e-3
    steps = 0
    t0 = time.perf_counter()
    for k in range(attempts):
        xy = np.zeros(2) if k == attempts - 1 else miss * np.array([np.cos(k), np.sin(k)])
        plant.reset(np.array([xy[0], xy[1], 0.2e-3]))
        z = 0.2e-3
        while z > -card.hole.board_thickness:
            z -= 3e-3 * plant.timestep
            plant.set_target(np.array([xy[0], xy[1], z]))
            plant.step(1)
            steps += 1
            r = plant.readings()
            if r.inserted or r.force > card.robot.contact_force:
                break
        for _ in range(100):  # retract 0.3 mm over 0.1 s
            z += 3e-6
            plant.set_target(np.array([xy[0], xy[1], z]))
            plant.step(1)
            steps += 1
            plant.readings()
    wall = time.perf_counter() - t0
    simulated = steps * plant.timestep
    return {"simulated_s": simulated, "wall_s": wall, "rtf": simulated / wall}


def spiral_rtf(card: Card, seeds: int, period: float) -> dict[str, Any]:
    """Complete spiral searches on varied plants: simulated time over wall time."""
    sim = wall = cpu = 0.0
    attempts, successes = [], 0
    for seed in range(1, seeds + 1):
        plant = Plant(card, seed=seed)
        t0, c0 = time.perf_counter(), time.process_time()
        out = spiral_insert(plant, card, control_period=period)
        wall += time.perf_counter() - t0
        cpu += time.process_time() - c0
        sim += out.time.total
        attempts.append(out.attempts)
        successes += int(out.success)
    return {
        "control_period_s": period,
        "simulated_s": sim,
        "wall_s": wall,
        "cpu_s": cpu,
        "rtf": sim / wall,
        "rtf_cpu": sim / cpu,
        "attempts": attempts,
        "successes": successes,
        "runs": seeds,
    }


def render_rates(card: Card, frames: int = 60) -> dict[str, float]:
    """Camera images per second and crop sets per second (shadows as the card says)."""
    plant = Plant(card, no_variation(card))
    plant.render()  # create the GL context outside the timing
    t0 = time.perf_counter()
    for _ in range(frames):
        plant.render()
    images = frames * card.cameras.count / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    for _ in range(frames):
        plant.crops()
    crops = frames / (time.perf_counter() - t0)
    plant.close()
    return {"images_per_s": images, "crop_sets_per_s": crops, "cameras": card.cameras.count}


def mjcf_sha256(card: Card) -> str:
    """sha256 of the card's MJCF as this tree generates it."""
    return hashlib.sha256(build_mjcf(card).encode()).hexdigest()


_REV_MJCF = (
    "import hashlib, json, sys\n"
    "from plant import build_mjcf\n"
    "from vsdata.cards import load_card\n"
    "print(json.dumps({n: hashlib.sha256(build_mjcf(load_card(n)).encode()).hexdigest()"
    " for n in sys.argv[1].split(',')}))\n"
)


def gauge(cards: list[Card], xmls: dict[str, str], steps: int = 60000) -> float:
    """The machine-speed gauge: mean bare steps/s (free) of the same MJCF strings."""
    rates = [bare_steps_per_second(c, False, steps, xml=xmls[c.name]) for c in cards]
    return float(np.mean(rates))


def unpack_revision(rev: str) -> Path:
    """The files of git revision ``rev`` of this repository, unpacked to a temporary tree."""
    tree = Path(tempfile.mkdtemp(prefix="bench_physics_rev_"))
    archive = subprocess.run(["git", "-C", str(HERE.parent), "archive", rev], capture_output=True)
    if archive.returncode != 0:
        raise SystemExit(f"bench/physics.py: git archive {rev}: {archive.stderr.decode().strip()}")
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive.stdout, check=True)
    return tree


def run_against(rev: str, cards: str, seeds: int) -> dict[str, Any]:
    """This benchmark as revision ``rev`` has it, on its own code (PYTHONPATH and cwd), and
    the sha256 of that revision's MJCF of each card (None where it cannot say)."""
    commit = subprocess.run(
        ["git", "-C", str(HERE.parent), "rev-parse", rev], capture_output=True, text=True
    ).stdout.strip()
    tree = unpack_revision(rev)
    try:
        env = dict(os.environ, PYTHONPATH=str(tree))
        load = list(os.getloadavg())
        proc = subprocess.run(
            [sys.executable, "bench/physics.py", "--cards", cards, "--seeds", str(seeds)],
            cwd=tree,
            env=env,
            capture_output=True,
            text=True,
        )
        if proc.returncode != 0:
            raise SystemExit(f"bench/physics.py: the run at {rev} failed: {proc.stderr.strip()}")
        theirs = json.loads((tree / "bench" / "physics.json").read_text())
        hashes = subprocess.run(
            [sys.executable, "-c", _REV_MJCF, cards], cwd=tree, env=env, capture_output=True
        )
        their_mjcf = json.loads(hashes.stdout) if hashes.returncode == 0 else {}
    finally:
        shutil.rmtree(tree, ignore_errors=True)
    print(proc.stdout, end="")
    return {
        "revision": rev,
        "commit": commit,
        "load_average_before": load,
        "load_average_after": list(os.getloadavg()),
        "mjcf_sha256": {name: their_mjcf.get(name) for name in cards.split(",") if name},
        "spiral_rtf_by_period": theirs["spiral_rtf_by_period"],
        "glue_rtf": {name: e["glue"]["rtf"] for name, e in theirs["cards"].items()},
        "bare_steps_per_s_free": {
            name: e["bare"]["steps_per_s_free"] for name, e in theirs["cards"].items()
        },
        "render_images_per_s": {
            name: e["render"]["images_per_s"] for name, e in theirs["cards"].items()
        },
    }


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, print the figures, write bench/physics.json."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cards", default=",".join(BUILTIN_CARDS))
    parser.add_argument("--seeds", type=int, default=3, help="plant variations per card")
    parser.add_argument(
        "--against", metavar="REV", default=None, help="also run this git revision's benchmark"
    )
    args = parser.parse_args(argv)
    cards = [load_card(n) for n in args.cards.split(",") if n]
    xmls = {card.name: build_mjcf(card) for card in cards}
    gauges = [gauge(cards, xmls)] if args.against is not None else []
    results: dict[str, Any] = {
        "machine": {
            "cpu_count": os.cpu_count(),
            "load_average": list(os.getloadavg()),
            "python": platform.python_version(),
            "mujoco": mujoco.__version__,
        },
        "target_rtf": TARGET_RTF,
        "default_control_period_s": DEFAULT_CONTROL_PERIOD,
        "cards": {},
    }
    for card in cards:
        dt = float(mujoco.MjModel.from_xml_string(build_mjcf(card)).opt.timestep)
        free = bare_steps_per_second(card, pressed=False)
        pressed = bare_steps_per_second(card, pressed=True, steps=5000)
        entry: dict[str, Any] = {
            "timestep_s": dt,
            "mjcf_sha256": mjcf_sha256(card),
            "bare": {
                "steps_per_s_free": free,
                "steps_per_s_pressed": pressed,
                "rtf_free": free * dt,
                "rtf_pressed": pressed * dt,
            },
            "glue": glue_rtf(card),
            "spiral": [spiral_rtf(card, args.seeds, p) for p in PERIODS],
            "render": render_rates(card),
        }
        results["cards"][card.name] = entry
        print(
            f"{card.name:5s} bare {free:8.0f} steps/s free, {pressed:7.0f} pressed"
            f" | glue@1kHz RTF {entry['glue']['rtf']:5.1f}"
            + "".join(
                f" | spiral@{s['control_period_s'] * 1e3:.0f}ms RTF {s['rtf']:5.1f}"
                f" ({s['successes']}/{s['runs']})"
                for s in entry["spiral"]
            )
            + f" | render {entry['render']['images_per_s']:.0f} img/s",
            flush=True,
        )
    summary, summary_cpu = {}, {}
    for period_index, period in enumerate(PERIODS):
        runs = [e["spiral"][period_index] for e in results["cards"].values()]
        sim = sum(r["simulated_s"] for r in runs)
        summary[f"{period * 1e3:.0f}ms"] = sim / sum(r["wall_s"] for r in runs)
        summary_cpu[f"{period * 1e3:.0f}ms"] = sim / sum(r["cpu_s"] for r in runs)
    results["spiral_rtf_by_period"] = summary
    results["spiral_rtf_cpu_by_period"] = summary_cpu
    # The same run's baseline: the bare MJCF's RTF (free, no Python per step) of the cards.
    bare_rtf = float(np.mean([e["bare"]["rtf_free"] for e in results["cards"].values()]))
    results["bare_rtf_free_mean"] = bare_rtf
    results["spiral_rtf_vs_bare_by_period"] = {k: v / bare_rtf for k, v in summary.items()}
    default = f"{DEFAULT_CONTROL_PERIOD * 1e3:.0f}ms"
    results["spiral_rtf_at_default_period"] = summary[default]
    met = [k for k, v in summary.items() if v >= TARGET_RTF]
    results["target_met_at_periods"] = met
    print(
        "spiral RTF over all cards (wall): "
        + ", ".join(f"{k}: {v:.1f}" for k, v in summary.items())
        + f"  (target >= {TARGET_RTF:.0f}: met at {', '.join(met) or 'no period'};"
        + f" the cell's default is {default}); per CPU second: "
        + ", ".join(f"{k}: {v:.1f}" for k, v in summary_cpu.items())
    )
    results["machine"]["load_average_after"] = list(os.getloadavg())
    print(
        "spiral RTF / bare MJCF RTF (same run): "
        + ", ".join(f"{k}: {v:.2f}" for k, v in results["spiral_rtf_vs_bare_by_period"].items())
        + f"  (bare {bare_rtf:.1f}); load average {results['machine']['load_average'][0]:.1f}"
        + f" -> {results['machine']['load_average_after'][0]:.1f}"
    )
    if args.against is not None:
        gauges.append(gauge(cards, xmls))
        against = results["against"] = run_against(args.against, args.cards, args.seeds)
        gauges.append(gauge(cards, xmls))
        theirs = against["spiral_rtf_by_period"]
        ours_mjcf = {name: e["mjcf_sha256"] for name, e in results["cards"].items()}
        their_mjcf = against["mjcf_sha256"]
        same = {
            n: None if their_mjcf.get(n) is None else their_mjcf[n] == h
            for n, h in ours_mjcf.items()
        }
        against["same_mjcf"] = same
        # The load changes between the two runs.  The gauge is the same MJCF (this tree's)
        # stepped bare around each run, so it measures the machine's speed for each; the
        # revisions' own bare figures are not a gauge where their MJCFs differ.
        ours_gauge, their_gauge = (gauges[0] + gauges[1]) / 2, (gauges[1] + gauges[2]) / 2
        against["gauge"] = {
            "what": "this tree's MJCF of every card, bare steps/s (free), mean over the cards,"
            " before, between and after the two runs",
            "steps_per_s": gauges,
            "this_run": ours_gauge,
            "their_run": their_gauge,
            # how far the machine's speed moved between the gauge's readings: the
            # normalised speed-ups are uncertain by about this factor
            "spread": max(gauges) / min(gauges),
        }
        # Each revision's bare steps/s of its own MJCF over the gauge of its run: the
        # cost of the physics itself, which the old normalisation mistook for load.
        ours_bare = float(
            np.mean([e["bare"]["steps_per_s_free"] for e in results["cards"].values()])
        )
        their_bare = float(np.mean(list(against["bare_steps_per_s_free"].values())))
        against["own_mjcf_bare_vs_gauge"] = {
            "this_tree": ours_bare / ours_gauge,
            "that_revision": their_bare / their_gauge,
        }
        ratio = {k: summary[k] / theirs[k] for k in summary if k in theirs}
        against["speedup"] = ratio
        against["speedup_normalised_by_gauge"] = {
            k: v * their_gauge / ours_gauge for k, v in ratio.items()
        }
        differ = sorted(n for n, ok in same.items() if ok is False)
        unknown = sorted(n for n, ok in same.items() if ok is None)
        print(
            f"at {args.against}: spiral RTF "
            + ", ".join(f"{k}: {v:.1f}" for k, v in theirs.items())
            + "; this tree / that: "
            + ", ".join(f"{k}: x{v:.2f}" for k, v in ratio.items())
            + f" (gauge, the same MJCF: {ours_gauge:.0f} vs {their_gauge:.0f} steps/s,"
            + f" readings {' / '.join(f'{g:.0f}' for g in gauges)};"
            + " normalised "
            + ", ".join(f"{k}: x{v:.2f}" for k, v in against["speedup_normalised_by_gauge"].items())
            + "); the revisions' MJCFs "
            + (f"differ for {', '.join(differ)}" if differ else "are the same")
            + (f" (unknown for {', '.join(unknown)})" if unknown else "")
            + " (sha256 in bench/physics.json); each one's own MJCF bare over the gauge:"
            + f" this tree {ours_bare / ours_gauge:.2f}, that revision"
            + f" {their_bare / their_gauge:.2f}"
        )
    out = Path(__file__).with_suffix(".json")
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(results, indent=2) + "\n")
    os.replace(tmp, out)
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
