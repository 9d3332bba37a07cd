"""The registry's lock: POSIX record locks on ``.lock`` (see :mod:`models.registry` for the
filesystems where it holds across machines), tested with processes and threads of this
machine: mutual exclusion, no lost update, release when a holder is killed, and a
registry that cannot be written refused in one line."""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from models import Registry
from models.errors import RegistryError

REPO = Path(__file__).resolve().parents[2]

# A child: N times, take the lock, read a counter, sleep, write it + 1, log the interval.
CHILD = textwrap.dedent(
    """
    import sys, time, pathlib
    from models.registry import Registry
    root, n, go = pathlib.Path(sys.argv[1]), int(sys.argv[2]), pathlib.Path(sys.argv[3])
    registry = Registry(root)
    while not go.exists():
        time.sleep(0.005)
    counter = root / "counter"
    for _ in range(n):
        with registry._locked():
            t0 = time.monotonic()
            value = int(counter.read_text()) if counter.exists() else 0
            time.sleep(0.004)
            counter.write_text(str(value + 1))
            t1 = time.monotonic()
        with open(root / f"log.{__import__('os').getpid()}", "a") as fh:
            fh.write(f"{t0} {t1}\\n")
    """
)

HOLDER = textwrap.dedent(
    """
    import sys, time, pathlib
    from models.registry import Registry
    registry = Registry(pathlib.Path(sys.argv[1]))
    with registry._locked():
        (pathlib.Path(sys.argv[1]) / "held").write_text("1")
        time.sleep(600)
    """
)


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO)}


def test_processes_exclude_each_other_and_lose_no_update(tmp_path: Path) -> None:
    root = tmp_path / "zoo"
    root.mkdir()
    go = tmp_path / "go"
    procs, per = 4, 25
    children = [
        subprocess.Popen([sys.executable, "-c", CHILD, str(root), str(per), str(go)], env=_env())
        for _ in range(procs)
    ]
    time.sleep(1.0)
    go.touch()
    for child in children:
        assert child.wait(timeout=120) == 0
    assert int((root / "counter").read_text()) == procs * per
    intervals = sorted(
        tuple(map(float, line.split()))
        for log in root.glob("log.*")
        for line in log.read_text().splitlines()
    )
    assert len(intervals) == procs * per
    overlaps = [(a, b) for a, b in itertools.pairwise(intervals) if b[0] < a[1]]
    assert overlaps == []


def test_threads_of_one_process_exclude_each_other(tmp_path: Path) -> None:
    registry = Registry(tmp_path / "zoo")
    inside: list[int] = []
    most = [0]

    def work() -> None:
        for _ in range(20):
            with registry._locked():
                inside.append(1)
                most[0] = max(most[0], len(inside))
                time.sleep(0.001)
                inside.pop()

    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert most[0] == 1


def test_a_killed_holder_releases_the_lock(tmp_path: Path) -> None:
    root = tmp_path / "zoo"
    root.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(root)], env=_env())
    try:
        deadline = time.monotonic() + 60
        while not (root / "held").exists():
            assert holder.poll() is None and time.monotonic() < deadline
            time.sleep(0.02)
        got = threading.Event()

        def take() -> None:
            with Registry(root)._locked():
                got.set()

        waiter = threading.Thread(target=take, daemon=True)
        waiter.start()
        assert not got.wait(0.5)  # held by the other process: the lock can fail to be had
        os.kill(holder.pid, signal.SIGKILL)
        assert got.wait(10)
    finally:
        holder.kill()
        holder.wait()


def test_a_registry_that_cannot_be_written_is_refused_in_one_line(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(RegistryError, match="not writable here") as info:
        Registry(blocker / "zoo").check_writable()
    assert "\n" not in str(info.value)
    Registry(tmp_path / "fine").check_writable()  # and a good one passes
