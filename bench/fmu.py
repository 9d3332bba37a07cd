"""Benchmark: co-simulation steps per second of the plant FMU, and its camera output.

Measured in one run, on the same card, seed and target ramp (a target set and
the outputs read every tick, one MuJoCo step per tick):

1. the baseline: the Python plant stepped directly (``Plant.set_target``,
   ``Plant.step(1)``, TCP/force/depth read);
2. the FMI 2.0 FMU through fmpy (:class:`plant.fmu.cosim.FmuPlant`);
3. the FMI 2.0 FMU through the plain C host (``plant/fmu/c/host.c``), run
   under an empty environment;
4. camera output (FMI 3.0): milliseconds per image for a crop after a step
   (render inside the FMU + crop) through the C host and through fmpy, the
   re-read of an already rendered crop through fmpy, and the Python plant's
   ``crops()`` per image.

Figures to reach: C host >= 1x the Python plant's step rate; the camera
output read in <= 1 ms per image.  Prints the figures and writes
``bench/fmu.json``.

    python bench/fmu.py [--card LED] [--steps 20000] [--images 40]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import tempfile
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from plant import Plant
from plant.fmu import export_fmu
from plant.fmu._build import C_DIR, find_toolchain
from plant.fmu.cosim import FmuPlant
from plant.sim.variation import sample_variation
from vsdata.cards import load_card

RAMP = np.array([2e-4, -1e-4, -1.2e-3])
SEED = 3


def _ramp(start: np.ndarray, i: int, n: int) -> np.ndarray:
    a = (i + 1) / n
    out: np.ndarray = start + a * (RAMP - start)
    return out


def bench_python(card: Any, steps: int) -> dict[str, float]:
    plant = Plant(card, sample_variation(card, SEED))
    start = plant.start_position
    t0 = time.perf_counter()
    for i in range(steps):
        plant.set_target(_ramp(start, i, steps))
        plant.step(1)
        _ = (plant.tcp_position, plant.force_along_l, plant.insertion_depth)
    wall = time.perf_counter() - t0
    return {
        "steps_per_s": steps / wall,
        "seconds": wall,
        "final_tcp_z": float(plant.tcp_position[2]),
    }


def bench_fmpy(fmu: Path, steps: int) -> dict[str, float]:
    with FmuPlant(fmu, seed=SEED) as p:
        start = p.start_position
        t0 = time.perf_counter()
        for i in range(steps):
            p.set_target(_ramp(start, i, steps))
            p.step(1)
            _ = (p.tcp_position, p.force_along_l, p.insertion_depth)
        wall = time.perf_counter() - t0
        z = float(p.tcp_position[2])
    return {"steps_per_s": steps / wall, "seconds": wall, "final_tcp_z": z}


def build_host(work: Path) -> Path:
    out = work / "host"
    subprocess.run(
        [
            find_toolchain().compiler,
            "-std=gnu11",
            "-O2",
            str(C_DIR / "host.c"),
            "-o",
            str(out),
            "-ldl",
        ],
        check=True,
    )
    return out


def unpack(fmu: Path, dest: Path) -> Path:
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(dest)
    for so in dest.glob("binaries/*/*.so*"):
        so.chmod(0o755)
    return dest


def run_host(host: Path, fmu_dir: Path, *args: str) -> dict[str, Any]:
    res = subprocess.run(
        ["env", "-i", str(host), str(fmu_dir), *args], capture_output=True, text=True, check=True
    )
    out: dict[str, Any] = json.loads(res.stdout.strip().splitlines()[-1])
    return out


def bench_images_fmpy(fmu: Path, images: int) -> dict[str, float]:
    with FmuPlant(fmu, seed=SEED) as p:
        p.crops()  # the first read creates the GL context: not timed
        cams = p.card.cameras.count
        fresh = reread = 0.0
        for _ in range(images):
            p.step(1)
            t0 = time.perf_counter()
            p.crops()
            fresh += time.perf_counter() - t0
            t0 = time.perf_counter()
            p.crops()  # the same state again: the rendered crops are returned
            reread += time.perf_counter() - t0
    n = images * cams
    return {"render_and_read_ms": 1e3 * fresh / n, "reread_ms": 1e3 * reread / n}


def bench_images_python(card: Any, images: int) -> dict[str, float]:
    plant = Plant(card, sample_variation(card, SEED))
    plant.crops()
    t0 = time.perf_counter()
    for _ in range(images):
        plant.step(1)
        plant.crops()
    wall = time.perf_counter() - t0
    plant.close()
    return {"render_and_crop_ms": 1e3 * wall / (images * card.cameras.count)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--card", default="LED")
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--images", type=int, default=40)
    args = parser.parse_args()
    card = load_card(args.card)
    work = Path(tempfile.mkdtemp(prefix="bench-fmu-"))
    try:
        fmu2 = export_fmu(card, 2, work / f"{card.name}2.fmu")
        fmu3 = export_fmu(card, 3, work / f"{card.name}3.fmu")
        host = build_host(work)
        d2 = unpack(fmu2, work / "u2")
        d3 = unpack(fmu3, work / "u3")
        py = bench_python(card, args.steps)
        fp = bench_fmpy(fmu2, args.steps)
        ramp = [str(v) for v in RAMP]
        ch = run_host(host, d2, "--steps", str(args.steps), "--seed", str(SEED), "--ramp", *ramp)
        ch3 = run_host(host, d3, "--steps", "10", "--crops", str(args.images))
        img_fmpy = bench_images_fmpy(fmu3, args.images)
        img_py = bench_images_python(card, args.images)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    same = ch["tcp"][2] == py["final_tcp_z"] == fp["final_tcp_z"]
    result = {
        "card": card.name,
        "steps": args.steps,
        "python_plant_steps_per_s": py["steps_per_s"],
        "fmu_fmpy_steps_per_s": fp["steps_per_s"],
        "fmu_c_host_steps_per_s": ch["steps_per_s"],
        "c_host_vs_python": ch["steps_per_s"] / py["steps_per_s"],
        "fmpy_vs_python": fp["steps_per_s"] / py["steps_per_s"],
        "same_final_state": bool(same),
        "images": args.images,
        "crop_render_ms_c_host": ch3["crop_ms"],
        "crop_render_ms_fmpy": img_fmpy["render_and_read_ms"],
        "crop_reread_ms_fmpy": img_fmpy["reread_ms"],
        "python_plant_crop_ms": img_py["render_and_crop_ms"],
        "targets": {"c_host_vs_python": ">= 1", "camera_read_ms": "<= 1"},
    }
    print(f"Python plant, direct:   {py['steps_per_s']:10.0f} steps/s")
    print(
        f"FMU (FMI 2.0) / fmpy:   {fp['steps_per_s']:10.0f} steps/s "
        f"({result['fmpy_vs_python']:.2f}x)"
    )
    print(
        f"FMU (FMI 2.0) / C host: {ch['steps_per_s']:10.0f} steps/s "
        f"({result['c_host_vs_python']:.2f}x; target >= 1x)"
    )
    print(f"same final state in all three: {same}")
    print(f"camera crop after a step (render + crop), C host: {ch3['crop_ms']:.3f} ms/image")
    print(
        f"camera crop after a step (render + crop), fmpy:   "
        f"{img_fmpy['render_and_read_ms']:.3f} ms/image"
    )
    print(
        f"camera crop re-read (already rendered), fmpy:     {img_fmpy['reread_ms']:.4f} ms/image"
        " (target <= 1 ms)"
    )
    print(
        f"Python plant crops() (render + crop):             "
        f"{img_py['render_and_crop_ms']:.3f} ms/image"
    )
    out = Path(__file__).with_suffix(".json")
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
