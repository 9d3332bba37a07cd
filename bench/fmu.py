"""Benchmark: co-simulation steps per second of the plant FMU, and its camera output.

Measured in one run, on the same card, seed and target ramp (a target set and
the outputs read every tick, one MuJoCo step per tick), 1-3 in alternating rounds
(median rates, and the median of the rounds' ratios):

1. the baseline: the Python plant stepped directly (``Plant.set_target``,
   ``Plant.step(1)``, TCP/force/depth read);
2. the FMI 2.0 FMU through fmpy (:class:`plant.fmu.cosim.FmuPlant`);
3. the FMI 2.0 FMU through the plain C host (``plant/fmu/c/host.c``), run
   under an empty environment;
4. camera output (FMI 3.0): milliseconds per image for a crop after a step
   (render inside the FMU + crop + read) through fmpy and through the C host,
   against the baseline of the Python plant's ``crops()`` (render + crop) of
   the same cameras, seed and steps.  fmpy and the Python plant are timed in
   the same process in alternating rounds, so that a change of the machine's
   load hits both; the re-read of an already rendered crop is reported too
   (a copy: it says nothing about rendering).
5. the covered fractions (FMI 3.0, ``camera.camJ.covered``) in the world ``all``, an
   occluder in every view at every capture: per capture of every camera, the crops
   alone, and the extra time of reading the covered fractions after them (a
   segmentation render, mask and crop per camera inside the FMU) through fmpy,
   against the Python plant's ``occlusion`` after ``crops()``, in alternating rounds.
   The worst case: in a world within the card's ranges only the cameras with an
   occluder in view pay it, and without occluders it is a read of zeros.

Figures to reach: C host >= 1x the Python plant's step rate; a camera crop
after a step, rendered and read through fmpy (what ``vsplant cosim``'s servo
pays), in <= 1.5x the time of the Python plant's own render + crop measured in
the same run (1.3x-1.4x measured).  The FMU renders with the same MuJoCo
renderer and GL backend; its crop extraction is OpenCV's warp re-implemented in
plain C, without OpenCV's vector kernels (perf on the C host: about 40 % of the
calling thread's time per crop), hence the allowance.  Prints the figures and
writes ``bench/fmu.json``.

    python bench/fmu.py [--card LED] [--steps 20000] [--images 40] [--rounds 3]
                        [--captures 40]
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
CROP_TARGET = 1.5
"""FMU crop render + read through fmpy, at most this many times the Python plant's."""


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
            "-pthread",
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


def bench_images(card: Any, fmu: Path, images: int, rounds: int = 4) -> dict[str, float]:
    """Per image: the FMU's crops through fmpy and the Python plant's, in alternating rounds."""
    plant = Plant(card, sample_variation(card, SEED))
    fresh: list[float] = []
    reread: list[float] = []
    python: list[float] = []
    try:
        with FmuPlant(fmu, seed=SEED) as p:
            p.crops()  # the first reads create the GL contexts: not timed
            plant.crops()
            per_round = max(1, images // rounds)
            for _ in range(rounds):
                for _ in range(per_round):
                    p.step(1)
                    t0 = time.perf_counter()
                    p.crops()
                    fresh.append(time.perf_counter() - t0)
                    t0 = time.perf_counter()
                    p.crops()  # the same state again: the rendered crops are returned
                    reread.append(time.perf_counter() - t0)
                for _ in range(per_round):
                    plant.step(1)
                    t0 = time.perf_counter()
                    plant.crops()
                    python.append(time.perf_counter() - t0)
    finally:
        plant.close()
    ms = 1e3 / card.cameras.count  # seconds per call of every camera -> ms per image
    return {
        "fmpy_render_and_read_ms": ms * float(np.mean(fresh)),
        "fmpy_render_and_read_median_ms": ms * float(np.median(fresh)),
        "fmpy_reread_ms": ms * float(np.mean(reread)),
        "python_render_and_crop_ms": ms * float(np.mean(python)),
        "python_render_and_crop_median_ms": ms * float(np.median(python)),
        "images": float(len(fresh) * card.cameras.count),
    }


def bench_covered(card: Any, fmu: Path, captures: int, rounds: int = 4) -> dict[str, float]:
    """Per capture (every camera): the crops, then the covered fractions read after them,
    through fmpy on the FMU of the world ``all`` and on the Python plant of that world."""
    plant = Plant(card, sample_variation(card, SEED, "all"), seed=SEED)
    f_crops: list[float] = []
    f_cov: list[float] = []
    p_crops: list[float] = []
    p_cov: list[float] = []
    try:
        with FmuPlant(fmu, seed=SEED) as p:
            p.crops(), p.occlusion  # the first reads create the GL contexts: not timed
            plant.crops(), plant.occlusion
            per_round = max(1, captures // rounds)
            for _ in range(rounds):
                for who, crops_t, cov_t in ((p, f_crops, f_cov), (plant, p_crops, p_cov)):
                    for _ in range(per_round):
                        who.step(1)
                        t0 = time.perf_counter()
                        who.crops()
                        t1 = time.perf_counter()
                        covered = who.occlusion
                        t2 = time.perf_counter()
                        assert (covered > 0).all()  # 'all': an occluder in every view
                        crops_t.append(t1 - t0)
                        cov_t.append(t2 - t1)
    finally:
        plant.close()
    ms = 1e3
    return {
        "captures": float(len(f_cov)),
        "fmpy_crops_ms": ms * float(np.mean(f_crops)),
        "fmpy_covered_ms": ms * float(np.mean(f_cov)),
        "fmpy_covered_median_ms": ms * float(np.median(f_cov)),
        "python_crops_ms": ms * float(np.mean(p_crops)),
        "python_covered_ms": ms * float(np.mean(p_cov)),
        "python_covered_median_ms": ms * float(np.median(p_cov)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--card", default="LED")
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--images", type=int, default=40)
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds of the steps")
    parser.add_argument(
        "--captures", type=int, default=40, help="captures of the covered-fraction figure"
    )
    args = parser.parse_args()
    card = load_card(args.card)
    load_before = os.getloadavg()
    work = Path(tempfile.mkdtemp(prefix="bench-fmu-"))
    try:
        fmu2 = export_fmu(card, 2, work / f"{card.name}2.fmu")
        fmu3 = export_fmu(card, 3, work / f"{card.name}3.fmu")
        fmu3_all = export_fmu(card, 3, work / f"{card.name}3-all.fmu", n_seeds=8, world="all")
        host = build_host(work)
        d2 = unpack(fmu2, work / "u2")
        d3 = unpack(fmu3, work / "u3")
        ramp = [str(v) for v in RAMP]
        pys, fps, chs = [], [], []
        for _ in range(args.rounds):  # alternating, so that a change of load hits all three
            pys.append(bench_python(card, args.steps))
            fps.append(bench_fmpy(fmu2, args.steps))
            chs.append(
                run_host(host, d2, "--steps", str(args.steps), "--seed", str(SEED), "--ramp", *ramp)
            )
        ch3 = run_host(host, d3, "--steps", "10", "--crops", str(args.images))
        img = bench_images(card, fmu3, args.images)
        cov = bench_covered(card, fmu3_all, args.captures)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    same = all(
        c["tcp"][2] == p["final_tcp_z"] == f["final_tcp_z"]
        for p, f, c in zip(pys, fps, chs, strict=True)
    )
    py = {"steps_per_s": float(np.median([r["steps_per_s"] for r in pys]))}
    fp = {"steps_per_s": float(np.median([r["steps_per_s"] for r in fps]))}
    ch = {"steps_per_s": float(np.median([r["steps_per_s"] for r in chs]))}
    per_round = [
        (c["steps_per_s"] / p["steps_per_s"], f["steps_per_s"] / p["steps_per_s"])
        for p, f, c in zip(pys, fps, chs, strict=True)
    ]
    result = {
        "card": card.name,
        "steps": args.steps,
        "rounds": args.rounds,
        "python_plant_steps_per_s": py["steps_per_s"],
        "fmu_fmpy_steps_per_s": fp["steps_per_s"],
        "fmu_c_host_steps_per_s": ch["steps_per_s"],
        "c_host_vs_python": float(np.median([r[0] for r in per_round])),
        "fmpy_vs_python": float(np.median([r[1] for r in per_round])),
        "c_host_vs_python_per_round": [r[0] for r in per_round],
        "same_final_state": bool(same),
        "images": int(img["images"]),
        "crop_render_and_read_ms_fmpy": img["fmpy_render_and_read_ms"],
        "crop_render_and_read_median_ms_fmpy": img["fmpy_render_and_read_median_ms"],
        "crop_render_and_read_ms_c_host": ch3["crop_ms"],
        "python_plant_render_and_crop_ms": img["python_render_and_crop_ms"],
        "python_plant_render_and_crop_median_ms": img["python_render_and_crop_median_ms"],
        "crop_reread_ms_fmpy": img["fmpy_reread_ms"],
        "crop_fmpy_vs_python": img["fmpy_render_and_read_ms"] / img["python_render_and_crop_ms"],
        "crop_c_host_vs_python": ch3["crop_ms"] / img["python_render_and_crop_ms"],
        "covered": {
            "world": "all",
            "cameras": card.cameras.count,
            "captures": int(cov["captures"]),
            "fmpy_crops_ms_per_capture": cov["fmpy_crops_ms"],
            "fmpy_covered_extra_ms_per_capture": cov["fmpy_covered_ms"],
            "fmpy_covered_extra_median_ms_per_capture": cov["fmpy_covered_median_ms"],
            "fmpy_covered_vs_crops": cov["fmpy_covered_ms"] / cov["fmpy_crops_ms"],
            "python_crops_ms_per_capture": cov["python_crops_ms"],
            "python_covered_extra_ms_per_capture": cov["python_covered_ms"],
            "python_covered_extra_median_ms_per_capture": cov["python_covered_median_ms"],
            "fmpy_covered_vs_python": cov["fmpy_covered_ms"] / cov["python_covered_ms"],
        },
        "targets": {
            "c_host_vs_python": ">= 1",
            "crop_fmpy_vs_python": f"<= {CROP_TARGET}",
        },
    }
    result["load_average_1min"] = {"before": load_before[0], "after": os.getloadavg()[0]}
    result["cpus"] = os.cpu_count()
    result["targets_met"] = {
        "c_host_vs_python": bool(result["c_host_vs_python"] >= 1.0),
        "crop_fmpy_vs_python": bool(result["crop_fmpy_vs_python"] <= CROP_TARGET),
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
    print("camera crop after a step, ms per image (mean; median):")
    print(
        f"  Python plant crops(), render + crop:    {img['python_render_and_crop_ms']:.3f}; "
        f"{img['python_render_and_crop_median_ms']:.3f}  (the baseline)"
    )
    print(
        f"  FMU (FMI 3.0) / fmpy, render + read:    {img['fmpy_render_and_read_ms']:.3f}; "
        f"{img['fmpy_render_and_read_median_ms']:.3f}  "
        f"({result['crop_fmpy_vs_python']:.2f}x; target <= {CROP_TARGET}x)"
    )
    print(
        f"  FMU (FMI 3.0) / C host, render + read:  {ch3['crop_ms']:.3f}  "
        f"({result['crop_c_host_vs_python']:.2f}x, own process)"
    )
    print(f"  FMU / fmpy, re-read of a rendered crop: {img['fmpy_reread_ms']:.4f}  (a copy)")
    c = result["covered"]
    print(
        f"covered fractions, world 'all' (an occluder in every view), ms per capture of"
        f" {c['cameras']} cameras (mean; median), {c['captures']} captures:"
    )
    print(
        f"  FMU (FMI 3.0) / fmpy: crops {c['fmpy_crops_ms_per_capture']:.3f}, covered after"
        f" them +{c['fmpy_covered_extra_ms_per_capture']:.3f};"
        f" {c['fmpy_covered_extra_median_ms_per_capture']:.3f}"
        f"  (x{c['fmpy_covered_vs_crops']:.2f} of the crops)"
    )
    print(
        f"  Python plant:         crops {c['python_crops_ms_per_capture']:.3f}, occlusion after"
        f" them +{c['python_covered_extra_ms_per_capture']:.3f};"
        f" {c['python_covered_extra_median_ms_per_capture']:.3f}"
        f"  (FMU x{c['fmpy_covered_vs_python']:.2f} of it)"
    )
    out = Path(__file__).with_suffix(".json")
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
