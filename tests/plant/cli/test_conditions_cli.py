"""``--conditions`` on every command that simulates: bad input is one line, exit 2 and
nothing written; ``vsplant show`` draws the conditions."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
VSPLANT = [sys.executable, "-m", "plant.cli"]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*VSPLANT, *args], capture_output=True, text=True, env=ENV, timeout=300)


def _commands(out: Path) -> dict[str, list[str]]:
    return {
        "show": ["show", "--card", "LED", "--out", str(out / "x.png")],
        "experiment": ["experiment", "--cards", "LED", "--out", str(out / "exp")],
        "configure": [
            "configure",
            "--card",
            "LED",
            "--registry",
            str(out / "reg"),
            "--data",
            str(out / "data"),
        ],
        "record": ["record", "--card", "LED", "--out", str(out / "run.mcap")],
        "export-fmu": ["export-fmu", "--card", "LED", "--out", str(out / "x.fmu")],
    }


@pytest.mark.parametrize("command", ["show", "experiment", "configure", "record", "export-fmu"])
@pytest.mark.parametrize(
    ("world", "message"),
    [("glare", "unknown condition 'glare'"), ("occluders:1.5", "must lie in [0, 1]")],
)
def test_a_bad_world_is_one_line_exit_2_and_nothing_written(
    tmp_path: Path, command: str, world: str, message: str
) -> None:
    out = tmp_path / "out"
    out.mkdir()
    proc = _run(*_commands(out)[command], "--conditions", world)
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
    assert list(out.iterdir()) == []


def test_show_draws_the_conditions(tmp_path: Path) -> None:
    import cv2

    pictures = {}
    for world in ("none", "all"):
        out = tmp_path / f"{world}.png"
        proc = _run("show", "--card", "LED", "--out", str(out), "--conditions", world, "--json")
        assert proc.returncode == 0, proc.stderr
        summary = json.loads(proc.stdout)
        assert summary["world"] == world
        covered = summary["occlusion"]
        assert (min(covered) > 0.1) if world == "all" else (max(covered) == 0.0)
        pictures[world] = cv2.imread(str(out))
    assert pictures["none"].shape == pictures["all"].shape
    assert (pictures["none"] != pictures["all"]).mean() > 0.2
