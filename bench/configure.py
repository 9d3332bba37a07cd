"""Benchmark: the time to configure a component, collect plus train to the gate, per card.

For every card, ``vsplant configure --card C`` runs the autonomous loop of
Fig. 2 from nothing in a temporary directory: spiral-only insertions collect
self-supervised data while the trainer runs concurrently; the figure is the
wall time from the loop's start to the event that switches servoing on (the
first model that passes the card's deploy gate on its test insertions), read
off the loop's own ``--json`` report.  It runs in the card's default world of
conditions (``--conditions default``); ``--worlds default,none`` adds the clean
world as the baseline of the same run (the ratio is the cost of the conditions).
Each configure collects until a model passes the gate, as the loop of Fig. 2 does
(``--cap`` stops collecting at the card's own collection size and waits for the
training, as the README's main job does), and stops after one servoed insertion
(``--servo-insertions 1``).  The simulated cell runs at the loop's default CPU niceness
(:mod:`plant.workflows.cell_thread`); ``--cell-niceness 0`` gives the loop before the
cell yielded the cores to the trainer, the baseline of that change.

Figure to reach (issue 11): <= 300 s per card in the default world, on this
2-core machine when it is otherwise quiet.  The load average before and after
every run is recorded: a figure measured beside other jobs says so.

Prints the figures and writes ``bench/configure.json``.

    python bench/configure.py [--cards PH,LED,C1,DSUB,C2] [--worlds default[,none]]
                              [--seed 0] [--cap] [--cell-niceness N]
                              [--out bench/configure.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from vsdata.cards import load_card

HERE = Path(__file__).resolve().parent
TARGET_SECONDS = 300.0
CARDS = ("PH", "LED", "C1", "DSUB", "C2")


def configure_once(
    card: str, world: str, seed: int, tmp: Path, cap: bool = False, niceness: int | None = None
) -> dict[str, Any]:
    """Configure ``card`` from nothing in ``world`` (``cap``: collecting at most the card's
    own collection size, as the README's main job does; ``niceness``: the cell's, None the
    loop's default); the loop's figures and wall time."""
    max_collected = load_card(card).collection.insertions if cap else None
    cmd = [
        sys.executable,
        "-c",
        "import sys; from plant.cli import main; sys.exit(main())",
        "configure",
        *("--card", card, "--conditions", world, "--seed", str(seed)),
        *("--registry", str(tmp / "registry"), "--data", str(tmp / card)),
        *("--servo-insertions", "1", "--json"),
        *(() if max_collected is None else ("--max-collected", str(max_collected))),
        *(() if niceness is None else ("--cell-niceness", str(niceness))),
    ]
    load_before = list(os.getloadavg())
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
    wall = time.perf_counter() - t0
    if done.returncode not in (0, 1):
        raise SystemExit(
            f"configure {card} ({world}): exit {done.returncode}: {done.stderr[-2000:]}"
        )
    report = json.loads(done.stdout)
    on = [e for e in report["events"] if e["kind"] == "servo-on"]
    trainings = [e for e in report["events"] if e["kind"] in ("train", "gate-failed")]
    spiral = [i for i in report["insertions"] if not i["servo"]]
    return {
        "card": card,
        "world": world,
        "seed": seed,
        "cell_niceness": report["cell_niceness"],
        "deployed": report["deployed"],
        "seconds_to_gate": on[0]["wall_time"] if on else None,
        "insertions_to_gate": on[0]["insertion"] if on else None,
        "max_collected": max_collected,
        "collected_insertions": len(spiral),
        "trainings": len(trainings),
        "events": [f"{e['kind']}: {e['message']}" for e in report["events"]],
        "command_seconds": wall,
        "exit_code": done.returncode,
        "load_before": load_before,
        "load_after": list(os.getloadavg()),
    }


def main() -> int:
    """Run the benchmark, print the figures, write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cards", default=",".join(CARDS))
    parser.add_argument("--worlds", default="default", help="e.g. default,none (baseline)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--cap", action="store_true", help="collect at most the card's collection size"
    )
    parser.add_argument(
        "--cell-niceness",
        type=int,
        default=None,
        help="the simulated cell's CPU niceness (default: the loop's; 0: equal shares with the"
        " trainer, the loop before the cell yielded)",
    )
    parser.add_argument("--out", type=Path, default=HERE / "configure.json")
    args = parser.parse_args()
    cards = [c.strip() for c in args.cards.split(",") if c.strip()]
    worlds = [w.strip() for w in args.worlds.split(",") if w.strip()]
    runs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench-configure-") as tmp:
        for card in cards:
            for world in worlds:
                where = Path(tmp) / f"{card}-{world}"
                where.mkdir()
                row = configure_once(
                    card, world, args.seed, where, cap=args.cap, niceness=args.cell_niceness
                )
                runs.append(row)
                took = row["seconds_to_gate"]
                verdict = (
                    "never passed the gate"
                    if took is None
                    else f"{took:6.1f} s to the gate"
                    f" ({'met' if took <= TARGET_SECONDS else 'MISSED'} <= {TARGET_SECONDS:g} s)"
                )
                print(
                    f"configure {card:<5} {world:<8} {verdict}; {row['collected_insertions']}"
                    f" insertions, {row['trainings']} trainings, deployed {row['deployed']};"
                    f" load {row['load_before'][0]:.1f} -> {row['load_after'][0]:.1f}",
                    flush=True,
                )
    ratios = {}
    if "none" in worlds:
        for card in cards:
            by = {r["world"]: r["seconds_to_gate"] for r in runs if r["card"] == card}
            for world in worlds:
                if world != "none" and by.get(world) and by.get("none"):
                    ratios[f"{card} {world}/none"] = by[world] / by["none"]
    for name, ratio in ratios.items():
        print(f"configure {name}: {ratio:.2f}x")
    result = {
        "target_seconds": TARGET_SECONDS,
        "cards": cards,
        "worlds": worlds,
        "cap_collection": args.cap,
        "runs": runs,
        "ratios_to_clean_world": ratios,
        "all_met": all(
            r["seconds_to_gate"] is not None and r["seconds_to_gate"] <= TARGET_SECONDS
            for r in runs
            if r["world"] != "none"
        ),
        "machine": {"cpus": os.cpu_count()},
        "command": " ".join(["python", "bench/configure.py", *sys.argv[1:]]),
    }
    tmp_path = args.out.with_name(f".{args.out.name}.tmp")
    tmp_path.write_text(json.dumps(result, indent=2) + "\n")
    os.replace(tmp_path, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
