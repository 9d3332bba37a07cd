"""The zoo on a fleet: ``vszoo sweep`` (its variants Ray tasks on a real cluster),
``vszoo train --ddp 2`` (two processes under the real torchrun, gloo), ``--device``, and the
card's ``[training] cpus`` and ``device``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from models import Registry
from models.errors import ModelsError
from models.sweep import parse_archs, parse_seeds
from tests.conftest import RayCluster
from tests.models.conftest import LED_CARD
from vsdata.cards import load_card
from vsdata.errors import CardError

VSZOO = [sys.executable, "-m", "models.cli"]


def _vszoo(*args: str, env: dict[str, str] | None = None, timeout: float = 600):
    env = env or dict(os.environ)
    return subprocess.run([*VSZOO, *args], capture_output=True, text=True, env=env, timeout=timeout)


def test_seeds_and_archs_parse() -> None:
    assert parse_seeds("0-7") == list(range(8))
    assert parse_seeds("0-3,9,2") == [0, 1, 2, 3, 9]
    assert parse_archs("compact,resnet18,compact") == ["compact", "resnet18"]
    for bad in ("", "3-1", "a", "-1"):
        with pytest.raises(ModelsError):
            parse_seeds(bad)
    with pytest.raises(ModelsError, match="known"):
        parse_archs("compact,nope")


@pytest.mark.slow
def test_sweep_on_ray_publishes_every_variant_and_the_best_val_is_candidate(
    ray_cluster: RayCluster, synth_root: Path, tmp_path: Path
) -> None:
    registry = tmp_path / "zoo"
    done = _vszoo(
        "sweep", "--data", str(synth_root), "--card", "LED", "--seeds", "0-2",
        "--archs", "compact", "--epochs", "2", "--registry", str(registry),
        "--ray", ray_cluster.address, "--json",
        env=ray_cluster.env,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    rows = summary["variants"]
    assert [(r["arch"], r["seed"]) for r in rows] == [("compact", s) for s in (0, 1, 2)]
    assert all(r.get("ref") and not r.get("error") for r in rows), rows
    assert all(r["threads"] == "1" for r in rows)  # each task's process: the worker settings
    best = min(rows, key=lambda r: r["val_rmse_mm"])
    assert summary["candidate"] == best["ref"] and best["candidate"]
    reg = Registry(registry)
    assert sorted(r.ref for r in reg.list_versions()) == sorted(r["ref"] for r in rows)
    assert reg.resolve("LED@candidate") == reg.resolve(best["ref"])
    # the seeds differ, so do the figures: the choice is a real one
    assert len({r["val_rmse_mm"] for r in rows}) == 3


def test_sweep_refuses_a_registry_it_cannot_write(synth_root: Path, tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    done = _vszoo(
        "sweep", "--data", str(synth_root), "--seeds", "0", "--registry", str(blocker / "zoo")
    )
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "not writable" in lines[0], done.stderr


@pytest.mark.slow
def test_ddp_trains_one_model_on_two_processes_under_torchrun(
    synth_root: Path, tmp_path: Path
) -> None:
    registry = tmp_path / "zoo"
    done = _vszoo(
        "train", "--data", str(synth_root), "--card", "LED", "--registry", str(registry),
        "--epochs", "2", "--no-leaky-contrast", "--quiet", "--json", "--ddp", "2",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)  # rank 0 alone prints
    assert summary["metrics"]["world_size"] == 2
    assert summary["metrics"]["device"] == "cpu"
    reg = Registry(registry)
    assert [r.ref for r in reg.list_versions()] == ["LED/1"]  # rank 0 alone publishes
    assert len({e["pid"] for e in reg.events()}) == 1
    reg.load("LED/1")


def test_device_cuda_without_a_gpu_is_one_line_and_exit_2(synth_root: Path, tmp_path: Path) -> None:
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    done = _vszoo(
        "train", "--data", str(synth_root), "--registry", str(tmp_path / "zoo"),
        "--epochs", "1", "--device", "cuda", "--quiet",
    )  # fmt: skip
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "sees no GPU" in lines[0], done.stderr
    assert not (tmp_path / "zoo").exists()


def test_the_card_names_cpus_and_device(tmp_path: Path) -> None:
    text = LED_CARD.read_text()
    good = tmp_path / "A.toml"
    good.write_text(text.replace("[training]\n", '[training]\ncpus = 3\ndevice = "cpu"\n', 1))
    card = load_card(good)
    assert (card.training.cpus, card.training.device) == (3, "cpu")
    assert (load_card(LED_CARD).training.cpus, load_card(LED_CARD).training.device) == (
        None,
        "auto",
    )
    for line, field in (("cpus = 0", "training.cpus"), ('device = "tpu"', "training.device")):
        bad = tmp_path / "B.toml"
        bad.write_text(text.replace("[training]\n", f"[training]\n{line}\n", 1))
        with pytest.raises(CardError, match=field):
            load_card(bad)
