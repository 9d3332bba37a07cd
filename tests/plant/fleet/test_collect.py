"""``vsdata build --source sim --ray ... --workers N`` against a real Ray cluster.

Bit for bit the single-process build of the same seed (one node, one GL driver); a worker
killed in the middle (``ray.kill``) loses no committed insertion and the build goes on;
bad input ends in one line and exit 2 with nothing written.
"""

from __future__ import annotations

import filecmp
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import RayCluster
from vsdata import Dataset

VSDATA = [sys.executable, "-m", "vsdata.cli"]
BUILD = ["--card", "LED", "--conditions", "none", "--seed", "3", "--resolution", "24"]
SMALL = [*BUILD, "--insertions", "4", "--samples", "6"]
LONG = [*BUILD, "--insertions", "12", "--samples", "40"]


def _build(out: Path, *extra: str, env: dict[str, str] | None = None, timeout: float = 300):
    cmd = [*VSDATA, "build", "--source", "sim", "--out", str(out), "--quiet", "--json", *extra]
    env = env or {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)


def _same_tree(a: Path, b: Path) -> list[str]:
    """The files that differ between two dataset directories (empty: bit for bit equal)."""
    left = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    right = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    if left != right:
        return [f"file lists differ: {sorted(set(left) ^ set(right))}"]
    return [str(p) for p in left if not filecmp.cmp(a / p, b / p, shallow=False)]


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The single-process builds the Ray builds must equal."""
    root = tmp_path_factory.mktemp("single")
    out = {"small": root / "small", "long": root / "long"}
    for key, args in (("small", SMALL), ("long", LONG)):
        done = _build(out[key], *args)
        assert done.returncode == 0, done.stderr
    return out


@pytest.mark.slow
def test_ray_build_equals_the_single_process_build(
    ray_cluster: RayCluster, reference: dict[str, Path], tmp_path: Path
) -> None:
    out = tmp_path / "ray"
    done = _build(out, *SMALL, "--ray", ray_cluster.address, "--workers", "2", env=ray_cluster.env)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["workers"] == 2 and summary["respawned"] == 0
    assert summary["insertions"] == 4
    assert _same_tree(reference["small"], out) == []
    # a different seed is a different dataset: the comparison can fail
    other = tmp_path / "other"
    args = [*SMALL[: SMALL.index("--seed")], "--seed", "4", *SMALL[SMALL.index("--seed") + 2 :]]
    done = _build(other, *args, "--ray", ray_cluster.address, "--workers", "1", env=ray_cluster.env)
    assert done.returncode == 0, done.stderr
    assert _same_tree(reference["small"], other) != []


def _committed(out: Path) -> dict[str, tuple[int, int, str]]:
    """Every file of every committed insertion: inode, mtime and sha256."""
    try:
        ids = Dataset.open(out).insertion_ids
    except Exception:
        return {}
    files = {}
    for i in ids:
        for p in sorted((out / "insertions" / i).iterdir()):
            st = p.stat()
            files[str(p.relative_to(out))] = (
                st.st_ino,
                st.st_mtime_ns,
                hashlib.sha256(p.read_bytes()).hexdigest(),
            )
    return files


@pytest.mark.slow
def test_a_worker_killed_mid_build_loses_no_committed_insertion(
    ray_cluster: RayCluster, reference: dict[str, Path], tmp_path: Path
) -> None:
    # before Ray is imported: it reads the loopback switch at import
    for key in ("RAY_AUTH_TOKEN_PATH", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"):
        os.environ[key] = ray_cluster.env[key]
    import ray

    ray.init(address=ray_cluster.address, namespace="pegvs", logging_level="ERROR")
    try:
        out = tmp_path / "killed"
        cmd = [*VSDATA, "build", "--source", "sim", "--out", str(out), "--json", *LONG]
        cmd += ["--ray", ray_cluster.address, "--workers", "2"]
        build = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ray_cluster.env
        )
        deadline = time.monotonic() + 240
        before: dict[str, tuple[int, int, str]] = {}
        while not before:
            assert build.poll() is None, build.communicate()
            assert time.monotonic() < deadline
            time.sleep(0.05)
            before = _committed(out)
        names = [n for n in ray.util.list_named_actors() if n.startswith("collect-LED-")]
        assert len(names) == 2, names
        ray.kill(ray.get_actor(sorted(names)[0]))
        killed_with = len(Dataset.open(out).insertion_ids)
        stdout, stderr = build.communicate(timeout=300)
    finally:
        ray.shutdown()
    assert build.returncode == 0, stderr
    assert killed_with < 12, "the build ended before the kill: make it longer"
    summary = json.loads(stdout)
    assert summary["respawned"] == 1, stderr
    assert "died" in stderr
    after = _committed(out)
    assert {k: after[k] for k in before} == before  # untouched: same inode, time and bytes
    # and the build went on to the dataset the single-process build makes
    assert _same_tree(reference["long"], out) == []


def test_bad_fleet_input_is_one_line_and_exit_2(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    cases = {
        "--workers 0": (["--ray", "local", "--workers", "0"], "--workers"),
        "unreachable": (["--ray", "127.0.0.1:9"], "cannot reach the Ray cluster"),
        "auto, no RAY_ADDRESS": (["--ray", "auto"], "RAY_ADDRESS is not set"),
        "workers without ray": (["--workers", "2"], "--workers needs --ray"),
    }
    for name, (extra, words) in cases.items():
        out = tmp_path / name.replace(" ", "_")
        done = _build(out, *SMALL, *extra, env=env, timeout=60)
        assert done.returncode == 2, (name, done.stderr)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and words in lines[0], (name, done.stderr)
        assert not out.exists(), name


@pytest.mark.slow
def test_a_card_missing_on_a_worker_is_one_line_and_exit_2(
    ray_cluster: RayCluster, tmp_path: Path
) -> None:
    cards = tmp_path / "cards"
    cards.mkdir()
    led = (Path(__file__).resolve().parents[3] / "cards" / "LED.toml").read_text()
    (cards / "HERE.toml").write_text(led.replace('name = "LED"', 'name = "HERE"', 1))
    env = {**ray_cluster.env, "PEGVS_CARDS": str(cards)}  # the driver's, not the cluster's
    out = tmp_path / "out"
    args = ["--card", "HERE", "--insertions", "2", "--samples", "2", "--resolution", "24"]
    done = _build(out, *args, "--ray", ray_cluster.address, "--workers", "1", env=env)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "card 'HERE' on worker" in lines[0], done.stderr
    assert not out.exists()


@pytest.mark.slow
def test_a_collector_keeps_its_compiled_model_and_gl_context(ray_cluster: RayCluster) -> None:
    for key in ("RAY_AUTH_TOKEN_PATH", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"):
        os.environ[key] = ray_cluster.env[key]
    import ray

    from plant.fleet.collect import _actor_class
    from vsdata.fleet import thread_env

    ray.init(address=ray_cluster.address, namespace="pegvs", logging_level="ERROR")
    try:
        env = {"env_vars": {**thread_env(1), "MUJOCO_GL": ray_cluster.env["MUJOCO_GL"]}}
        actor = _actor_class(ray, 1).options(runtime_env=env).remote("LED", 24, "none")
        first = ray.get(actor.stats.remote())  # after the warm-up: compiled, context open
        for index in range(3):
            ray.get(actor.insertion.remote(3, index, 2))
        after = ray.get(actor.stats.remote())
        ray.kill(actor)
    finally:
        ray.shutdown()
    assert first["compiled_models"] == 1 and first["renderers"] >= 1
    assert after["insertions"] == 3 and after["pid"] == first["pid"]
    assert (after["compiled_models"], after["renderers"]) == (1, first["renderers"])
    assert after["threads"]["OMP_WAIT_POLICY"] == "PASSIVE"
    assert after["threads"]["LP_NUM_THREADS"] == "1"
