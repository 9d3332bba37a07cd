"""Fixtures of every test package.

A real Ray cluster for the fleet's tests (``ray_cluster``): ``ray start --head --num-cpus 2``
in a temporary directory, bound to the loopback address, with its own authentication token;
the tests reach it through its address (their commands get ``--ray ADDRESS`` and this
environment), and the fixture stops it afterwards (its process group: the processes it
started).

OpenMP's passive wait (``OMP_WAIT_POLICY=PASSIVE``, unless the caller chose) is set here,
before any test module imports torch: libgomp reads it once, when torch loads, and its
threads that spin while they wait take the cores of whatever else the machine runs."""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

if "torch" in sys.modules:  # pragma: no cover - a plugin imported torch first
    raise RuntimeError("torch was imported before tests/conftest.py set OMP_WAIT_POLICY")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

RAY = str(Path(sys.executable).with_name("ray"))
START_TIMEOUT_S = 120.0


@dataclass(frozen=True)
class RayCluster:
    """A running head node: its address and the environment that reaches it."""

    address: str
    env: dict[str, str]
    temp: Path
    cards: Path  # PEGVS_CARDS of the cluster's nodes (and of the drivers the tests start)


def cluster_env(token: Path, cards: Path) -> dict[str, str]:
    """This process's environment for the cluster, its drivers and its workers; ``cards``
    (``PEGVS_CARDS``) holds the cards every node of the cluster has."""
    return {
        **os.environ,
        "PEGVS_CARDS": str(cards),
        "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
        "RAY_AUTH_TOKEN_PATH": str(token),
        "RAY_USAGE_STATS_ENABLED": "0",
        # a one-machine cluster: Ray binds to the loopback address only under this switch
        "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",
    }


@pytest.fixture(scope="session")
def ray_cluster() -> Iterator[RayCluster]:
    """``ray start --head --num-cpus 2`` for the session; stopped (SIGTERM, then SIGKILL to
    its process group) afterwards."""
    # a short path: Ray's unix sockets live under it (at most ~107 characters)
    temp = Path(tempfile.mkdtemp(prefix="pegvs-ray-", dir="/tmp"))
    token = temp / "token"
    token.write_text(secrets.token_hex(32))
    cards = temp / "cards"
    cards.mkdir()
    env = cluster_env(token, cards)
    log = open(temp / "head.log", "w")  # noqa: SIM115 - closed at teardown
    head = subprocess.Popen(
        [
            RAY, "start", "--head", "--block", "--num-cpus", "2", "--port", "0",
            "--temp-dir", str(temp / "t"), "--include-dashboard=false", "--disable-usage-stats",
        ],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )  # fmt: skip
    current = temp / "t" / "ray_current_cluster"
    deadline = time.monotonic() + START_TIMEOUT_S
    try:
        while not (current.exists() and current.read_text().strip()):
            if head.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"ray start failed: {(temp / 'head.log').read_text()[-2000:]}")
            time.sleep(0.2)
        yield RayCluster(current.read_text().strip(), env, temp, cards)
    finally:
        for sig, wait in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 10.0)):
            try:
                os.killpg(head.pid, sig)
            except ProcessLookupError:
                break
            try:
                head.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                continue
            # the head has gone; its daemons may linger a moment in the group
            time.sleep(1.0)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(head.pid, signal.SIGKILL)
        log.close()
        shutil.rmtree(temp, ignore_errors=True)
