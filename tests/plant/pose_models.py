"""A real pose model small enough for tests: the LED card at 64 px, 200 rendered one-image
views (``vsdata build --source single-image``), 2 epochs of a 4-DOF compact net.  The
tests that use it check bookkeeping and parity (Python against the FMU, a run against its
bag), never the model's figures."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from models import Registry
from models.pose import PoseTrainResult, train_pose

LED_CARD = Path(__file__).resolve().parents[2] / "cards" / "LED.toml"


def small_pose_card(root: Path) -> Path:
    """The LED card with a 64 px eye-in-hand view, written under ``root``."""
    text = LED_CARD.read_text()
    eye = text.index("[eye_in_hand]")
    tail = re.sub(r"(?m)^resolution = \d+", "resolution = 64", text[eye:], count=1)
    card = root / "LED.toml"
    card.write_text(text[:eye] + tail)
    return card


def small_pose_model(root: Path) -> tuple[Path, PoseTrainResult]:
    """:func:`small_pose_card` and a 2-epoch 4-DOF pose model trained on 200 of its views."""
    card = small_pose_card(root)
    data = root / "LED-pose"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    cmd = [sys.executable, "-m", "vsdata.cli", "build", "--source", "single-image", "--card",
           str(card), "--views", "200", "--out", str(data), "--quiet"]  # fmt: skip
    subprocess.run(cmd, check=True, env=env, capture_output=True)
    # the pooled backbone at the card's [training] rate, not the card's pose defaults
    # (keypoints, a warmup): 2 epochs of those leave a net whose PBVS aborts at once
    return card, train_pose(data, card=card, max_epochs=2, dof=4, progress=False,
                            arch_options={"keypoints": 0}, learning_rate=1e-3,
                            warmup_epochs=0)  # fmt: skip


def small_pose_registry(root: Path) -> tuple[Path, Path]:
    """:func:`small_pose_model` published as ``LED-pose/1`` in the registry ``root/zoo``:
    the card and the registry."""
    card, result = small_pose_model(root)
    Registry(root / "zoo").publish(result)
    return card, root / "zoo"
