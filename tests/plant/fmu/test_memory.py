"""Robustness: 1,000 instantiate/free cycles and 10^5 steps without memory growth.

Measured in the plain C host (no Python in the process), three ways:

- heap in use (glibc ``mallinfo2``, every arena) with the per-thread cache off, so that
  it counts exactly the bytes allocated and not freed: its slope over the cycles is the
  leak rate of everything that goes through malloc, ours and MuJoCo's and Mesa's;
- the resident set size after ``malloc_trim(0)``: memory that is not malloc's (GL
  buffers and JIT code mapped by Mesa, thread stacks), without the freed heap glibc keeps
  (that high-water mark is what an RSS read without trimming sees: it rose by 1-4 MB
  over 100-1,000 cycles without rendering and by 28 MB over 50 rendering cycles, while
  the heap in use stayed flat);
- valgrind's leak check, where valgrind is installed.

Rendering is measured with both GL backends: OSMesa (Mesa 22) loses ~200 bytes in every
context it destroys, so the FMU keeps freed instances' OSMesa contexts for the next ones
(pegvs_render.c) and the OSMesa cycles are held to the same bounds.

The bounds: the smallest block an instantiation allocates is the FMI wrapper (280-304
bytes); leaking the FMI 3.0 one measured 291 bytes/cycle of heap, so the heap bound of 16
bytes/cycle fails on any leak of ours, while the slopes measured here are within +-1
byte/cycle (single readings scatter by a few hundred bytes: MuJoCo's, Mesa's and glibc's
own bookkeeping).  The RSS bounds (0.5 KiB/cycle, 1 KiB/cycle with rendering) are several
times the largest fitted slopes seen here (|slope| <= 0.03 KiB/cycle without rendering,
<= 0.12 with) and far below what a lost model, scene or GL context costs (hundreds of KiB
to MBs each).
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.plant.fmu.conftest import run_host, unpack

RAMP = (2e-4, -1e-4, -1.2e-3)
EXACT_HEAP = ("GLIBC_TUNABLES=glibc.malloc.tcache_count=0",)
"""Without the per-thread cache, mallinfo2's allocated bytes are the bytes not freed."""
HEAP_SLOPE_MAX = 16.0
"""bytes per cycle; the smallest block an instantiation allocates, the FMI wrapper, is 280
bytes (FMI 3.0) or 304 (FMI 2.0)."""


def _slope(every: int, readings: list[int], skip: int) -> float:
    """Least-squares growth per cycle of ``readings`` (one every ``every`` cycles), after
    the first ``skip`` readings (warm-up: lazily made caches, allocator layout)."""
    y = np.asarray(readings[skip:], dtype=float)
    x = every * (skip + np.arange(len(y)))
    return float(np.polyfit(x, y, 1)[0])


def _cycles(
    host: Path, fmu_dir: Path, cycles: int, every: int, *extra: str, env: tuple[str, ...] = ()
) -> dict[str, Any]:
    out = run_host(
        host,
        fmu_dir,
        "--cycles",
        str(cycles),
        "--rss-every",
        str(every),
        *extra,
        env=(*EXACT_HEAP, *env),
    )
    assert out["cycles"] == cycles and out["rss_every"] == every
    for key in ("rss_kib", "heap_bytes", "fds"):
        assert len(out[key]) == cycles // every + 1, out
    assert min(out["heap_bytes"]) > 0, "mallinfo2 unavailable (glibc < 2.33)"
    return out


@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
def test_no_memory_growth_over_1000_cycles(
    host: Path, fmu2: Path, fmu3: Path, tmp_path: Path, version: int
) -> None:
    d = unpack(fmu2 if version == 2 else fmu3, tmp_path / "fmu")
    out = _cycles(host, d, 1100, 100)  # 100 cycles of warm-up, then 1,000 measured
    heap = _slope(100, out["heap_bytes"], 1)
    rss = _slope(100, out["rss_kib"], 1)
    assert heap < HEAP_SLOPE_MAX, (heap, out)
    assert rss < 0.5, (rss, out)
    assert len(set(out["fds"])) == 1, out


def _osmesa_available() -> bool:
    import ctypes.util

    return ctypes.util.find_library("OSMesa") is not None


BACKENDS = [
    "egl",
    pytest.param(
        "osmesa",
        marks=pytest.mark.skipif(not _osmesa_available(), reason="libOSMesa not installed"),
    ),
]


@pytest.mark.slow
@pytest.mark.parametrize("gl", BACKENDS)
def test_no_memory_growth_over_rendering_cycles(
    host: Path, fmu3: Path, tmp_path: Path, gl: str
) -> None:
    """Each cycle reads every camera crop: GL context (EGL, or OSMesa's kept idle between
    instances), MuJoCo scene and GL objects made and freed 250 times."""
    d = unpack(fmu3, tmp_path / "fmu")
    out = _cycles(host, d, 250, 25, "--crops", "1", env=(f"PEGVS_FMU_GL={gl}",))
    heap = _slope(25, out["heap_bytes"], 2)  # 50 cycles of warm-up, 200 measured
    rss = _slope(25, out["rss_kib"], 2)
    assert heap < HEAP_SLOPE_MAX, (heap, out)
    assert rss < 1.0, (rss, out)
    assert len(set(out["fds"])) == 1, out


@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
def test_no_memory_growth_over_1e5_steps(
    host: Path, fmu2: Path, fmu3: Path, tmp_path: Path, version: int
) -> None:
    d = unpack(fmu2 if version == 2 else fmu3, tmp_path / "fmu")
    run = run_host(host, d, "--steps", "100000", "--ramp", *map(str, RAMP), env=EXACT_HEAP)
    assert int(run["mujoco_steps"]) == 100000
    # stepping allocates nothing: MuJoCo works in mjData's arena
    assert run["heap_end_bytes"] == run["heap_start_bytes"], run
    assert int(run["rss_end_kib"]) - int(run["rss_start_kib"]) < 1024


def _valgrind(host: Path, fmu_dir: Path, log: Path, gl: str, *args: str) -> dict[str, int]:
    valgrind = shutil.which("valgrind")
    assert valgrind
    # llvmpipe without worker threads: valgrind runs threads one at a time anyway
    env = ["LP_NUM_THREADS=0", f"PEGVS_FMU_GL={gl}"]
    cmd = ["env", "-i", *env, valgrind, "--leak-check=full", f"--log-file={log}"]
    res = subprocess.run(
        [*cmd, str(host), str(fmu_dir), *args],
        capture_output=True,
        text=True,
        timeout=600,
    )
    text = log.read_text()
    assert res.returncode == 0, res.stderr + text[-4000:]
    figures: dict[str, int] = {}
    for key in ("in use at exit", "definitely lost", "indirectly lost"):
        m = re.search(key + r": ([\d,]+) bytes", text)
        if m is None and "All heap blocks were freed" in text:
            figures[key] = 0
            continue
        assert m, text[-4000:]
        figures[key] = int(m.group(1).replace(",", ""))
    return figures


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
@pytest.mark.parametrize(("version", "gl"), [(2, "egl"), (3, "egl"), (3, "osmesa")])
def test_valgrind_finds_no_leak(
    host: Path, fmu2: Path, fmu3: Path, tmp_path: Path, version: int, gl: str
) -> None:
    """Nothing lost that grows with the cycles, and what is still in use at exit (Mesa's,
    EGL's and MuJoCo's one-time state, OSMesa's idle contexts) does not grow either.  The
    FMI 3.0 runs render every crop in each cycle.  OSMesa itself loses 320 bytes once
    and 160 more per context it destroys at exit: allowed, as long as it does not grow."""
    if gl == "osmesa" and not _osmesa_available():
        pytest.skip("libOSMesa not installed")
    d = unpack(fmu2 if version == 2 else fmu3, tmp_path / "fmu")
    extra = ("--crops", "1") if version == 3 else ()
    few_n, many_n = (1, 3) if version == 3 else (2, 8)
    few = _valgrind(host, d, tmp_path / "few.log", gl, "--cycles", str(few_n), *extra)
    many = _valgrind(host, d, tmp_path / "many.log", gl, "--cycles", str(many_n), *extra)
    once = 1024 if gl == "osmesa" else 0
    # the sum: which lost block valgrind calls direct and which indirect depends on the
    # order Mesa's threads freed things in
    lost_few = few["definitely lost"] + few["indirectly lost"]
    lost_many = many["definitely lost"] + many["indirectly lost"]
    assert lost_few <= once and lost_many == lost_few, (few, many)
    growth = (many["in use at exit"] - few["in use at exit"]) / (many_n - few_n)
    assert growth < HEAP_SLOPE_MAX, (few, many)
