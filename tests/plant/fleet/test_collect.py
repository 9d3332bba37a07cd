"""``vsdata build --source sim --ray ... --workers N`` against a real Ray cluster.

Bit for bit the single-process build of the same seed (one node, one GL driver); a worker
killed in the middle (``ray.kill``) loses no committed insertion and the build goes on;
workers that keep dying end the build with exit 1, every committed insertion kept, and the
resume command it prints (also after Ctrl-C) completes it to the uninterrupted build;
bad input ends in one line and exit 2 with nothing written.
"""

from __future__ import annotations

import filecmp
import hashlib
import json
import os
import shlex
import signal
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


def _resume_command(stderr: str) -> list[str]:
    """The command the one line on ``stderr`` says resumes the build, as ``VSDATA`` runs it."""
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "resume with: vsdata build " in lines[0], stderr
    assert "Traceback" not in stderr
    command = shlex.split(lines[0].split("resume with: ", 1)[1])
    assert command[0] == "vsdata" and command.count("--append") == 1, command
    return [*VSDATA, *command[1:]]


def _passes_verify_and_inspect(out: Path, env: dict[str, str]) -> None:
    for command in (["verify", str(out), "--quiet"], ["inspect", str(out), "--json"]):
        done = subprocess.run([*VSDATA, *command], capture_output=True, text=True, env=env)
        assert done.returncode == 0, (command, done.stdout, done.stderr)


@pytest.mark.slow
def test_workers_that_keep_dying_end_the_build_and_the_resume_completes_it(
    ray_cluster: RayCluster, reference: dict[str, Path], tmp_path: Path
) -> None:
    """Every actor of a 1-worker build is killed once it has started (4 deaths: the first
    and its 3 replacements): the build gives up with exit 1 and one line, keeps every
    committed insertion untouched (each file's inode, time and sha256, and each equal to the
    uninterrupted build's), the dataset verifies; the command it prints resumes it, a Ctrl-C
    of that resume keeps what it added, and the command printed then completes the build
    bit for bit to the uninterrupted one."""
    from plant.fleet.collect import MAX_RESPAWNS

    for key in ("RAY_AUTH_TOKEN_PATH", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"):
        os.environ[key] = ray_cluster.env[key]
    import ray

    out = tmp_path / "dying"
    cmd = [*VSDATA, "build", "--source", "sim", "--out", str(out), "--quiet", "--json", *LONG]
    cmd += ["--ray", ray_cluster.address, "--workers", "1"]
    ray.init(address=ray_cluster.address, namespace="pegvs", logging_level="ERROR")
    killed: list[str] = []
    try:
        build = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ray_cluster.env
        )
        deadline = time.monotonic() + 240
        before: dict[str, tuple[int, int, str]] = {}
        while not before:  # the first insertion committed
            assert build.poll() is None, build.communicate()
            assert time.monotonic() < deadline
            time.sleep(0.05)
            before = _committed(out)
        while build.poll() is None and time.monotonic() < deadline:
            for name in ray.util.list_named_actors():
                if not name.startswith("collect-LED-") or name in killed:
                    continue
                try:
                    actor = ray.get_actor(name)
                    ray.get(actor.ready.remote(), timeout=60)  # started: the driver has it
                except Exception:  # gone meanwhile
                    continue
                ray.kill(actor)
                killed.append(name)
            time.sleep(0.05)
        stdout, stderr = build.communicate(timeout=60)
    finally:
        ray.shutdown()
    assert build.returncode == 1, (stdout, stderr)
    assert stdout == ""
    assert len(killed) == MAX_RESPAWNS + 1, (killed, stderr)
    assert f"died {MAX_RESPAWNS + 1} times" in stderr
    ids = Dataset.open(out).insertion_ids
    assert 1 <= len(ids) < 12, "the build ended before the kills: make it longer"
    assert f"kept the {len(ids)} insertions committed to {out}" in stderr
    resume = _resume_command(stderr)
    after = _committed(out)
    assert {k: after[k] for k in before} == before  # untouched: same inode, time and bytes
    reference_files = {
        str(p.relative_to(reference["long"])): hashlib.sha256(p.read_bytes()).hexdigest()
        for i in ids
        for p in (reference["long"] / "insertions" / i).iterdir()
    }
    assert {k: v[2] for k, v in after.items()} == reference_files  # the uninterrupted ones
    _passes_verify_and_inspect(out, ray_cluster.env)

    # the resume, interrupted (Ctrl-C) once it has added an insertion
    # (a shell that started this run in the background may have left SIGINT ignored)
    kept = _committed(out)
    build = subprocess.Popen(
        resume,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ray_cluster.env,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.monotonic() + 240
        while len(_committed(out)) == len(kept):
            assert build.poll() is None, build.communicate()
            assert time.monotonic() < deadline
            time.sleep(0.05)
        build.send_signal(signal.SIGINT)
        stdout, stderr = build.communicate(timeout=120)
    finally:
        if build.poll() is None:
            build.kill()
    grown = Dataset.open(out).insertion_ids
    assert build.returncode == 130, (stdout, stderr)
    assert len(ids) < len(grown) < 12, "the resume ended before the interrupt"
    assert f"interrupted; kept the {len(grown)} insertions committed to {out}" in stderr
    assert _resume_command(stderr) == resume
    now = _committed(out)
    assert {k: now[k] for k in kept} == kept
    _passes_verify_and_inspect(out, ray_cluster.env)

    done = subprocess.run(resume, capture_output=True, text=True, env=ray_cluster.env, timeout=300)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["insertions"] == 12 and summary["already_present"] == len(grown)
    assert _same_tree(reference["long"], out) == []
    final = _committed(out)
    assert {k: final[k] for k in kept} == kept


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
