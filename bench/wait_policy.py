"""Benchmark: OpenMP's wait policy in the test session, quiet and beside a training.

Times a training-heavy part of the suite (``pytest -q tests/models/test_train.py`` by
default) with torch's OpenMP threads waiting passively (``OMP_WAIT_POLICY=PASSIVE``, what
``tests/conftest.py`` sets) and under libgomp's default (spin about 3 ms, then sleep), with
the machine quiet and beside the 2-thread training of ``bench/readme.py``.  libgomp's
default cannot be asked for by name, and the test session sets PASSIVE where the variable
is unset: the default runs give the variable a value libgomp does not know
(:data:`DEFAULT_POLICY`), which it reports once on stderr and then ignores, as if unset.

Prints the figures and writes ``bench/wait_policy.json``.

    python bench/wait_policy.py [--tests tests/models/test_train.py] [--rounds 1]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from readme import LOAD_THREADS, start_load, stop, user_env

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
DEFAULT_POLICY = "libgomp-default"
"""Not a policy libgomp knows: it warns and keeps its default, as if the variable were unset."""
POLICIES = {"passive": "PASSIVE", "default": DEFAULT_POLICY}


def timed(tests: str, policy: str, timeout: float) -> tuple[float, int]:
    """Wall seconds and exit code of ``pytest -q TESTS`` under ``policy``."""
    env = user_env()
    env["OMP_WAIT_POLICY"] = POLICIES[policy]
    env.setdefault("MUJOCO_GL", "egl")
    t0 = time.monotonic()
    res = subprocess.run(
        [str(REPO / ".venv" / "bin" / "python"), "-m", "pytest", "-q", "-p", "no:cacheprovider",
         tests],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout, check=False,
    )  # fmt: skip
    return time.monotonic() - t0, res.returncode


def main(argv: list[str] | None = None) -> int:
    """Run the four configurations ``--rounds`` times; print and write the figures."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tests", default="tests/models/test_train.py", help="pytest's argument")
    p.add_argument("--rounds", type=int, default=1)
    p.add_argument("--timeout", type=float, default=3600.0)
    p.add_argument("--out", type=Path, default=HERE / "wait_policy.json")
    args = p.parse_args(argv)
    logs = HERE / "out"
    logs.mkdir(exist_ok=True)
    runs = []
    for k in range(args.rounds):
        for load in ("quiet", "busy"):
            for policy in POLICIES:
                trainer = (
                    start_load(logs / f"wait-{load}-{policy}-load.log") if load == "busy" else None
                )
                try:
                    seconds, rc = timed(args.tests, policy, args.timeout)
                finally:
                    if trainer is not None:
                        stop(trainer)
                runs.append({"round": k, "load": load, "policy": policy,
                             "seconds": round(seconds, 1), "exit_code": rc})  # fmt: skip
                print(f"{load:>5} {policy:>7}: {seconds:.1f} s (exit {rc})", file=sys.stderr)

    def median(load: str, policy: str) -> float:
        values = sorted(r["seconds"] for r in runs if r["load"] == load and r["policy"] == policy)
        return values[len(values) // 2]

    figures = {f"{load}_{policy}_s": median(load, policy)
               for load in ("quiet", "busy") for policy in POLICIES}  # fmt: skip
    ratios = {
        "busy_over_quiet_passive": round(median("busy", "passive") / median("quiet", "passive"), 2),
        "busy_over_quiet_default": round(median("busy", "default") / median("quiet", "default"), 2),
        "quiet_passive_over_default": round(
            median("quiet", "passive") / median("quiet", "default"), 2
        ),
    }
    result = {
        "what": __doc__.split("\n\n")[0],
        "tests": args.tests,
        "load": {"threads": LOAD_THREADS, "wait_policy": "OpenMP default"},
        "runs": runs,
        "medians": figures,
        "ratios": ratios,
        "all_passed": all(r["exit_code"] == 0 for r in runs),
        "cpu_count": os.cpu_count(),
    }
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    for key, value in {**figures, **ratios}.items():
        print(f"{key}: {value}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
