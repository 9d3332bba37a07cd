"""The simulated cell's thread: lower priority for itself and what it starts, not for its caller."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from plant.errors import ExperimentError
from plant.workflows.cell_thread import CellThread

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="per-thread nice is Linux's")

CHILD = [sys.executable, "-c", "import os; print(os.nice(0))"]


def _own() -> int:
    return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())


def test_work_runs_at_the_cells_niceness_and_so_does_a_process_it_starts() -> None:
    caller = _own()
    cell = CellThread(7)
    try:
        assert cell.niceness == max(caller, 7)
        assert cell.run(_own) == cell.niceness
        started_in_cell = cell.run(lambda: subprocess.run(CHILD, capture_output=True, text=True))
        assert int(started_in_cell.stdout) == cell.niceness
    finally:
        cell.close()
    assert _own() == caller
    beside = subprocess.run(CHILD, capture_output=True, text=True)
    assert int(beside.stdout) == caller  # a trainer started by the caller keeps its priority


def test_an_exception_of_the_work_reaches_the_caller() -> None:
    cell = CellThread(0)
    try:
        assert cell.niceness == _own()

        def fails() -> None:
            raise KeyError("inside the cell")

        with pytest.raises(KeyError, match="inside the cell"):
            cell.run(fails)
        assert cell.run(lambda: 3) == 3  # the thread survives it
    finally:
        cell.close()


@pytest.mark.parametrize("niceness", [-1, 20])
def test_a_niceness_out_of_range_is_refused(niceness: int) -> None:
    with pytest.raises(ExperimentError, match=r"within 0\.\.19"):
        CellThread(niceness)


@pytest.mark.parametrize("value", ["-1", "20"])
def test_vsplant_configure_refuses_a_niceness_out_of_range(tmp_path: Path, value: str) -> None:
    where = ["--registry", str(tmp_path / "reg"), "--data", str(tmp_path / "data")]
    cmd = [sys.executable, "-m", "plant.cli", "configure", "--card", "LED", *where]
    proc = subprocess.run([*cmd, "--cell-niceness", value], capture_output=True, text=True)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert "--cell-niceness must be within 0..19" in lines[0]
    assert not any(tmp_path.iterdir())  # nothing written
