"""Benchmark: the README's two commands on a fresh clone, quiet and beside a training.

Each command is the README's own line (the first code block: line 1 sets up and runs the
main job, line 2 sets up and runs the checks, as CI does), run with bash in a fresh clone of
the repository's HEAD (``git clone``: nothing of this checkout's ``.venv`` or build caches;
pip's download cache is the machine's), its wall time and exit code kept.  Each runs twice:
with the machine quiet, and beside one training that uses two threads (a compact regressor
from :mod:`models.architectures` on synthetic 64 px crops, Adam, batches of 64, in a loop,
in its own process with ``torch.set_num_threads(2)`` and OpenMP's default wait policy, as a
training that is not ours would run), started just before the command and ended with it.
The ratio busy / quiet is the figure: the test command must stay within
:data:`TARGET_RATIO` (its OpenMP threads wait passively, ``tests/conftest.py``).

Prints the figures and writes ``bench/readme.json``; each run's output goes to
``bench/out/readme-<command>-<load>.log``.

    python bench/readme.py [--commands tests,main] [--loads quiet,busy] [--commit HEAD]
                           [--timeout 5400]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
TARGET_RATIO = 2.5
"""The test command beside one 2-thread training, against quiet (the issue's figure)."""
LOAD_THREADS = 2
COMMANDS = {"main": 0, "tests": 1}
"""The command's line in the README's first code block."""

LOAD = f"""
import torch
from models.architectures import build_model

torch.set_num_threads({LOAD_THREADS})
torch.manual_seed(0)
model, _ = build_model("compact")
opt = torch.optim.Adam(model.parameters(), lr=1e-3)
images = torch.rand(64, 3, 64, 64)
target = torch.rand(64)
steps = 0
while True:
    loss = torch.nn.functional.mse_loss(model(images), target)
    opt.zero_grad()
    loss.backward()
    opt.step()
    steps += 1
    if steps % 20 == 0:
        print(steps, flush=True)
"""


def readme_lines(tree: Path) -> list[str]:
    """The lines of the first code block of ``tree``'s README."""
    lines, inside = [], False
    for line in (tree / "README.md").read_text().splitlines():
        if line.startswith("```"):
            if inside:
                return lines
            inside = True
        elif inside:
            lines.append(line)
    raise SystemExit("bench/readme.py: the README has no code block")


def user_env() -> dict[str, str]:
    """This environment without what a checkout or a tuned shell adds."""
    drop = ("VIRTUAL_ENV", "PYTHONPATH", "OMP_WAIT_POLICY", "OMP_NUM_THREADS", "PEGVS_CARDS")
    return {k: v for k, v in os.environ.items() if k not in drop}


def start_load(log: Path) -> subprocess.Popen[bytes]:
    """The 2-thread training, in its own process group (with the checkout's .venv)."""
    env = user_env()
    env["PYTHONPATH"] = str(REPO)
    return subprocess.Popen(
        [str(REPO / ".venv" / "bin" / "python"), "-c", LOAD],
        env=env,
        stdout=log.open("w"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def stop(proc: subprocess.Popen[bytes]) -> None:
    """End a process group: SIGTERM, then SIGKILL."""
    with_group = os.getpgid(proc.pid)
    os.killpg(with_group, signal.SIGTERM)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        os.killpg(with_group, signal.SIGKILL)
        proc.wait()


def run(command: str, load: str, commit: str, timeout: float, out: Path) -> dict[str, Any]:
    """One README line in a fresh clone at ``commit``; its time and exit code."""
    with tempfile.TemporaryDirectory(prefix="pegvs-readme-") as tmp:
        clone = Path(tmp) / "pegvs"
        subprocess.run(["git", "clone", "-q", str(REPO), str(clone)], check=True)
        subprocess.run(["git", "-C", str(clone), "checkout", "-q", commit], check=True)
        line = readme_lines(clone)[COMMANDS[command]]
        log = out / f"readme-{command}-{load}.log"
        trainer = start_load(out / f"readme-{command}-{load}-load.log") if load == "busy" else None
        load_before = os.getloadavg()[0]
        t0 = time.monotonic()
        try:
            with log.open("w") as fh:
                proc = subprocess.Popen(
                    ["bash", "-c", line],
                    cwd=clone,
                    env=user_env(),
                    stdout=fh,
                    stderr=subprocess.STDOUT,
                    start_new_session=True,
                )
                try:
                    rc = proc.wait(timeout=timeout)
                except subprocess.TimeoutExpired:
                    stop(proc)
                    rc = 124
            seconds = time.monotonic() - t0
        finally:
            if trainer is not None:
                stop(trainer)
    steps = None
    if trainer is not None:
        printed = (out / f"readme-{command}-{load}-load.log").read_text().split()
        steps = int(printed[-1]) if printed else 0
    return {
        "command": command,
        "line": line,
        "load": load,
        "commit": commit,
        "exit_code": rc,
        "seconds": round(seconds, 1),
        "load_average_at_start": round(load_before, 2),
        "training_steps_beside": steps,
        "training_steps_per_s": None if steps is None else round(steps / seconds, 2),
        "log": os.path.relpath(log, REPO),
    }


def main(argv: list[str] | None = None) -> int:
    """Run the commands under the loads; print and write the figures."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--commands", default="tests,main", help="comma-separated: tests, main")
    p.add_argument("--loads", default="quiet,busy", help="comma-separated: quiet, busy")
    p.add_argument("--timeout", type=float, default=5400.0, help="seconds a run may take")
    p.add_argument("--commit", default="HEAD", help="the commit to clone (resolved at start)")
    p.add_argument("--out", type=Path, default=HERE / "readme.json")
    args = p.parse_args(argv)
    commands = args.commands.split(",")
    loads = args.loads.split(",")
    if not set(commands) <= set(COMMANDS) or not set(loads) <= {"quiet", "busy"}:
        p.error("--commands takes tests and main, --loads quiet and busy")
    logs = HERE / "out"
    logs.mkdir(exist_ok=True)
    commit = subprocess.run(
        ["git", "-C", str(REPO), "rev-parse", args.commit],
        capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip
    runs = []
    for command in commands:
        for load in loads:
            r = run(command, load, commit, args.timeout, logs)
            runs.append(r)
            print(
                f"{command:>5} {load:>5}: exit {r['exit_code']}, {r['seconds']:.1f} s",
                file=sys.stderr,
                flush=True,
            )
    ratios = {}
    for command in commands:
        by = {r["load"]: r for r in runs if r["command"] == command}
        if {"quiet", "busy"} <= set(by):
            ratios[command] = round(by["busy"]["seconds"] / by["quiet"]["seconds"], 2)
    result = {
        "what": __doc__.split("\n\n")[0],
        "load": {"threads": LOAD_THREADS, "wait_policy": "OpenMP default"},
        "target_ratio_tests": TARGET_RATIO,
        "runs": runs,
        "busy_over_quiet": ratios,
        "tests_met": ratios.get("tests", float("inf")) <= TARGET_RATIO
        and all(r["exit_code"] == 0 for r in runs if r["command"] == "tests"),
        "cpu_count": os.cpu_count(),
    }
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print("command  load   exit  seconds")
    for r in runs:
        print(f"{r['command']:<8} {r['load']:<6} {r['exit_code']:>4}  {r['seconds']:>8.1f}")
    for command, ratio in ratios.items():
        target = f" (target <= {TARGET_RATIO})" if command == "tests" else ""
        print(f"{command}: beside a {LOAD_THREADS}-thread training {ratio:.2f}x quiet{target}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
