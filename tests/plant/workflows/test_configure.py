"""The autonomous configuration loop (Fig. 2): servoing switches on only after the deploy gate."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from vsdata.cards import resolve_card_path

pytestmark = pytest.mark.slow

LOOP = [
    "--min-insertions",
    "3",
    "--samples",
    "40",
    "--retrain-every",
    "50",
    "--train-arg=--epochs=2",
    "--json",
]


def _card(tmp_path: Path, name: str, hole_mm: float, gate: float) -> Path:
    text = resolve_card_path("LED").read_text()
    text = re.sub(r'^diameter = "0.8 mm".*$', f'diameter = "{hole_mm} mm"', text, flags=re.M)
    text = re.sub(r"^pad_diameter = .*$", f'pad_diameter = "{hole_mm + 0.8} mm"', text, flags=re.M)
    text = re.sub(r"^gate_fraction = .*$", f"gate_fraction = {gate}", text, flags=re.M)
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def _configure(tmp_path: Path, card: Path, *extra: str) -> tuple[int, dict[str, Any], str]:
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    where = ["--registry", str(tmp_path / "reg"), "--data", str(tmp_path / "data")]
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "plant.cli",
            "configure",
            "--card",
            str(card),
            *where,
            *LOOP,
            *extra,
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=900,
    )
    assert "Traceback" not in proc.stderr, proc.stderr
    return proc.returncode, json.loads(proc.stdout), proc.stderr


def test_servo_stays_off_when_the_model_fails_the_gate(tmp_path: Path) -> None:
    card = _card(tmp_path, "strict", 0.8, 1e-6)
    code, report, stderr = _configure(tmp_path, card, "--max-insertions", "5")
    assert code == 1, stderr
    kinds = [e["kind"] for e in report["events"]]
    assert kinds[0] == "train" and "gate-failed" in kinds and "servo-on" not in kinds, kinds
    assert not any(r["servo"] for r in report["insertions"])
    assert report["deployed"] is None
    index = json.loads((tmp_path / "reg" / "index.json").read_text())
    entry = index["components"]["LED"]
    assert "deployed" not in entry.get("aliases", {})
    assert entry["versions"]["1"]["passes_gate"] is False
    assert "failed the gate" in stderr


def test_servo_switches_on_after_the_gate(tmp_path: Path) -> None:
    # A wide hole and the loosest gate: a briefly trained model passes, so the
    # loop must deploy it and servo every insertion after the switch.
    card = _card(tmp_path, "lenient", 1.6, 1.0)
    code, report, stderr = _configure(
        tmp_path, card, "--max-insertions", "40", "--servo-insertions", "2", "--max-collected", "3"
    )
    assert code == 0, stderr
    kinds = [e["kind"] for e in report["events"]]
    assert kinds.index("train") < kinds.index("servo-on"), kinds
    switched = report["servo_switched_on_at"]
    rows = report["insertions"]
    first = rows[0]["index"]
    assert all(not r["servo"] for r in rows if r["index"] < switched)
    assert [r["servo"] for r in rows if r["index"] >= switched] == [True, True]
    assert switched - first >= 3  # never before the minimum collection and a training
    assert report["deployed"] == "LED/1"
    assert all(r["success"] for r in rows)
    served = [r for r in rows if r["servo"]]
    assert all(r["true_residual_mm"] is not None for r in served)
    assert "passed the gate" in stderr and "servoing switched on" in stderr
