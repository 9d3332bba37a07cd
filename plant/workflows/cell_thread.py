"""A thread that runs the simulated cell at a lower CPU priority than the trainer beside it.

In Fig. 2 the robot inserts while the trainer trains.  In a real cell the two do not
compete: the robot's motion costs the trainer no CPU.  Here both are programs on the same
few cores, and the simulation (physics, llvmpipe's rendering threads) took a good part of
them from a training that ran beside it: DSUB's first training, on 30 insertions, took
~300 s beside the collection (``bench/configure-dsub.json``, 2e8be4e) where it takes
~195 s alone; with the cell at niceness 19, ~215 s (``bench/configure.json``, 259167e).
Run at a high niceness, the cell gets the cores the trainer leaves (a small net's
training keeps about 1.4 of 2 cores busy here) and all of them when no training runs,
and the loop's decisions stay those of Fig. 2: collection goes on during the training.

On Linux the nice value is a thread's own, inherited by the threads it starts (Mesa's
rendering threads, OpenMP's of a servo model's inference), and by the processes forked
from it: the cell's work runs in one thread of its own, so that a trainer started from
the loop's main thread keeps the caller's priority.  Elsewhere the cell runs at the
caller's priority.
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

from plant.errors import ExperimentError

T = TypeVar("T")

CELL_NICENESS = 19
"""The default niceness of the cell's thread: the lowest priority, so that it yields."""


def _lower_own_priority(niceness: int, reached: list[int]) -> None:
    if sys.platform != "linux":  # a process-wide nice value: leave the caller's
        reached.append(os.nice(0) if hasattr(os, "nice") else 0)
        return
    thread = threading.get_native_id()
    now = os.getpriority(os.PRIO_PROCESS, thread)
    if niceness > now:  # raising a nice value needs no privilege; lowering it would
        os.setpriority(os.PRIO_PROCESS, thread, niceness)
    reached.append(os.getpriority(os.PRIO_PROCESS, thread))


class CellThread:
    """Runs callables one at a time in a thread at ``niceness`` (0: the caller's priority)."""

    def __init__(self, niceness: int = CELL_NICENESS) -> None:
        if not 0 <= niceness <= 19:
            raise ExperimentError(f"the cell's niceness must be within 0..19, got {niceness!r}")
        reached: list[int] = []
        self._pool = ThreadPoolExecutor(
            max_workers=1,
            thread_name_prefix="cell",
            initializer=_lower_own_priority,
            initargs=(niceness, reached),
        )
        self._pool.submit(lambda: None).result()
        self.niceness = reached[0]
        """The nice value the thread runs at (the caller's where it was already higher)."""

    def run(self, work: Callable[[], T]) -> T:
        """``work()`` in the cell's thread; its result, or its exception raised here."""
        return self._pool.submit(work).result()

    def close(self) -> None:
        """End the thread (after the work it runs)."""
        self._pool.shutdown(wait=True, cancel_futures=True)
