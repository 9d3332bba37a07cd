"""Benchmark: building the one-image pose dataset (issue 12 §7: 11,000 views in <= 2 min).

Runs ``vsdata build --source single-image --card LED --views 11000`` in-process (the
command's own code path), once plain and once with perturbations
(``glow,patch:0.1,noise:5``, share 0.5), and times the parts: rendering ``I0`` (the
eye-in-hand model compiled, its texture made, one frame), the pose draws, the
homography warps alone (the same poses, no writing), and the whole build (warps,
perturbations, sha256 and atomic writes of the shards, splits).  Prints the figures and
writes ``bench/pose.json`` with the machine's load average.

    python bench/pose.py [--views 11000] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
TARGET_S = 120.0


def _build(out: Path, views: int, extra: list[str]) -> float:
    from vsdata.cli import main

    start = time.perf_counter()
    argv = ["build", "--source", "single-image", "--card", "LED", "--views", str(views)]
    rc = main([*argv, "--out", str(out), "--quiet", *extra])
    if rc != 0:
        raise SystemExit(f"vsdata build failed with exit code {rc}")
    return time.perf_counter() - start


def main() -> int:
    """Run the benchmark and write bench/pose.json."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=11000)
    parser.add_argument("--keep", type=Path, help="leave the datasets here")
    parser.add_argument("--out", type=Path, default=HERE / "pose.json")
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    from plant.sim.eye_in_hand import render_reference
    from vsdata.cards import load_card
    from vsdata.single_image import ViewSynth, draw_poses, paper_draws

    load_before = list(os.getloadavg())
    card = load_card("LED")
    eye = card.eye_in_hand
    assert eye is not None
    t = time.perf_counter()
    ref = render_reference(card)
    render_s = time.perf_counter() - t
    t = time.perf_counter()
    rng = np.random.default_rng(0)
    poses = np.concatenate([draw_poses(d, rng) for d in paper_draws(args.views, eye.height)])
    draw_s = time.perf_counter() - t
    synth = ViewSynth(ref.image, ref.camera.K, ref.n, ref.d, eye.resolution)
    t = time.perf_counter()
    synth.views(poses)
    warp_s = time.perf_counter() - t
    root = args.keep or Path(tempfile.mkdtemp(prefix="pegvs-pose-"))
    try:
        plain_s = _build(root / "plain", args.views, [])
        perturbed_s = _build(
            root / "perturbed", args.views, ["--perturb", "glow,patch:0.1,noise:5"]
        )
        size = sum(p.stat().st_size for p in (root / "plain").rglob("*") if p.is_file())
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)
    result = {
        "views": args.views,
        "card": "LED",
        "reference": f"{eye.image_size[0]}x{eye.image_size[1]}",
        "resolution": eye.resolution,
        "render_reference_s": round(render_s, 2),
        "draw_poses_s": round(draw_s, 3),
        "warp_views_s": round(warp_s, 2),
        "warp_views_per_s": round(args.views / warp_s, 1),
        "build_s": round(plain_s, 2),
        "build_perturbed_s": round(perturbed_s, 2),
        "perturb": "glow,patch:0.1,noise:5 (share 0.5)",
        "dataset_bytes": size,
        "target_s": TARGET_S,
        "met": bool(plain_s <= TARGET_S and perturbed_s <= TARGET_S),
        "cpus": os.cpu_count(),
        "load_average_before": [round(x, 2) for x in load_before],
        "load_average_after": [round(x, 2) for x in os.getloadavg()],
    }
    for key, value in result.items():
        print(f"{key:>22}: {value}")
    args.out.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
