"""``vsplant configure --cards ... --ray ADDRESS`` against a real Ray cluster: each card's
loop an actor, its trainings Ray tasks with the card's CPUs and thread settings, one
registry; a card that fails is named and the others go on; bad input is one line, exit 2."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from models import Registry
from tests.conftest import RayCluster

REPO = Path(__file__).resolve().parents[3]
VSPLANT = [sys.executable, "-m", "plant.cli"]
# a short loop: 3 insertions of 6 samples (1 train / 1 val / 1 test), a 3-epoch training,
# then 2 servoed insertions
LOOP = [
    "--max-insertions", "8", "--min-insertions", "3", "--max-collected", "3", "--samples", "6",
    "--servo-insertions", "2", "--train-arg=--epochs=3", "--conditions", "none",
]  # fmt: skip


def _card(folder: Path, name: str, *, hole_mm: float, gate: float, cpus: int | None) -> None:
    """A copy of LED: another name, hole and gate, and [training] cpus."""
    text = (REPO / "cards" / "LED.toml").read_text()
    text = re.sub(r'(?m)^name = "LED"', f'name = "{name}"', text)
    text = re.sub(r'(?m)^diameter = "0.8 mm".*$', f'diameter = "{hole_mm} mm"', text)
    text = re.sub(r'(?m)^pad_diameter = "1.6 mm"', f'pad_diameter = "{hole_mm + 0.5} mm"', text)
    text = re.sub(r"(?m)^gate_fraction = .*$", f"gate_fraction = {gate}", text)
    if cpus is not None:
        text = text.replace("[training]\n", f"[training]\ncpus = {cpus}\n", 1)
    (folder / f"{name}.toml").write_text(text)


def _configure(*args: str, env: dict[str, str], timeout: float = 600):
    cmd = [*VSPLANT, "configure", *args]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)


@pytest.mark.slow
def test_cards_configure_on_ray_and_a_failing_card_is_named(
    ray_cluster: RayCluster, tmp_path: Path
) -> None:
    # EASY: 0.7 mm clearance, gate 0.63 mm, trainings of 2 CPUs; BROKEN: no [deploy]
    _card(ray_cluster.cards, "EASY", hole_mm=1.2, gate=0.9, cpus=2)
    led = (REPO / "cards" / "LED.toml").read_text()
    broken = led.split("[deploy]")[0].replace('name = "LED"', 'name = "BROKEN"', 1)
    (ray_cluster.cards / "BROKEN.toml").write_text(broken)
    registry, data = tmp_path / "zoo", tmp_path / "data"
    done = _configure(
        "--cards", "BROKEN,EASY", "--registry", str(registry), "--data", str(data),
        "--ray", ray_cluster.address, "--workers", "2", "--json", *LOOP,
        env=ray_cluster.env,
    )  # fmt: skip
    assert done.returncode == 1, done.stderr  # one card is not deployed
    summary = json.loads(done.stdout)
    rows = {r["card"]: r for r in summary["cards"]}
    assert [r["card"] for r in summary["cards"]] == ["BROKEN", "EASY"]
    assert summary["not_deployed"] == ["BROKEN"]
    assert rows["BROKEN"]["status"] == "failed" and "deploy" in rows["BROKEN"]["error"]
    easy = rows["EASY"]
    assert easy["status"] == "deployed", easy
    assert easy["train_cpus"] == 2 and easy["trainings"] >= 1
    # the training ran as a Ray task with the card's CPUs as its threads, and published
    meta = Registry(registry).metadata("EASY@deployed")
    assert meta["metrics"]["threads"] == 2
    assert _insertions(data / "EASY") >= 3
    assert not (data / "BROKEN").exists()


def _insertions(path: Path) -> int:
    from vsdata import Dataset

    return len(Dataset.open(path).insertion_ids)


@pytest.mark.slow
def test_a_registry_the_workers_cannot_write_is_one_line_and_exit_2(
    ray_cluster: RayCluster, tmp_path: Path
) -> None:
    _card(ray_cluster.cards, "EASY2", hole_mm=1.2, gate=0.9, cpus=None)
    blocker = tmp_path / "file"
    blocker.write_text("")
    done = _configure(
        "--cards", "EASY2", "--registry", str(blocker / "zoo"), "--data", str(tmp_path / "d"),
        "--ray", ray_cluster.address, *LOOP,
        env=ray_cluster.env,
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "on worker node" in lines[0] and "not writable" in lines[0], lines
    assert not (tmp_path / "d").exists() or not any((tmp_path / "d").iterdir())


def test_bad_cards_input_is_one_line_and_exit_2(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    common = ["--registry", str(tmp_path / "zoo"), "--data", str(tmp_path / "d"), *LOOP]
    cases = {
        "unknown card": (["--cards", "LED,NOPE"], "--cards"),
        "both": (["--card", "LED", "--cards", "LED"], "one of --card"),
        "workers 0": (["--cards", "LED", "--ray", "local", "--workers", "0"], "--workers"),
        "unreachable": (["--cards", "LED", "--ray", "127.0.0.1:9"], "cannot reach"),
        "workers without ray": (["--card", "LED", "--workers", "2"], "--workers needs --ray"),
    }
    for name, (extra, words) in cases.items():
        done = _configure(*extra, *common, env=env, timeout=120)
        assert done.returncode == 2, (name, done.stderr)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and words in lines[0], (name, done.stderr)
    assert not (tmp_path / "zoo").exists()
