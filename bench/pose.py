"""Benchmark: building the one-image pose dataset (issue 12 §7: 11,000 views in <= 2 min)
and training the pose regressor to its gate (<= 10 min).

Runs ``vsdata build --source single-image --card LED --views 11000`` in-process (the
command's own code path), once plain and once with perturbations
(``glow,patch:0.1,noise:5``, share 0.5), and times the parts: rendering ``I0`` (the
eye-in-hand model compiled, its texture made, one frame), the pose draws, the
homography warps alone (the same poses, no writing), and the whole build (warps,
perturbations, sha256 and atomic writes of the shards, splits).  Then trains the card's
pose regressor (:func:`models.pose.train_pose`, the card's architecture and settings) on
the plain dataset for at most ``--train-seconds`` (the cosine schedule spans them) and
records when the fine draw's val views first met the card's pose gate
(``seconds_to_gate``; None: not within the budget) and the gate's figures on the fine
draw's test views.  Prints the figures and writes ``bench/pose.json`` with the machine's
load average.  ``--train-only DIR`` trains on an existing pose dataset and replaces only
the ``training`` entry of the JSON.  ``--margin M`` builds as ``vsdata build --margin M``
does (the views warped from a render of ``r0`` ``M`` times as wide; the warp timing then
warps from it too), ``--dof 4`` gates the training on x, y, z and rz, ``--lr`` sets its
learning rate (default the card's: its ``[eye_in_hand] learning_rate``, with its
``warmup_epochs`` and its ``keypoints`` for the compact backbone).

    nice -n 19 python bench/pose.py [--views 11000] [--keep DIR] [--train-seconds 600]
        [--margin 2] [--dof 4] [--lr 0.003]
    nice -n 19 python bench/pose.py --train-only data/LED-pose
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
TRAIN_TARGET_S = 600.0


def _train(data: Path, seconds: float, dof: int, lr: float | None) -> dict[str, object]:
    """Train the pose regressor on ``data`` for at most ``seconds`` (the card's learning
    rate, or ``lr``); its figures."""
    from models.pose import train_pose

    load_before = list(os.getloadavg())
    start = time.perf_counter()
    extra = {} if lr is None else {"learning_rate": lr}
    result = train_pose(
        data, max_seconds=seconds, max_epochs=1000, progress=False, dof=dof, **extra
    )
    wall = time.perf_counter() - start
    m = result.metrics
    to_gate = m.get("seconds_to_gate")
    keys = ("lateral_rmse_mm", "depth_rmse_mm", "rz_rmse_deg", "tilt_rmse_deg",
            "rotation_rmse_deg", "lateral_zero_rmse_mm", "rotation_zero_rmse_deg")  # fmt: skip
    return {
        "data": str(data),
        "arch": result.config.arch,
        "arch_options": result.model_config["options"],
        "budget_s": seconds,
        "wall_s": round(wall, 1),
        "train_s": round(float(m["train_seconds"]), 1),
        "epochs": m["epochs"],
        "best_epoch": m["best_epoch"],
        "stop_reason": m["stop_reason"],
        "train_images_per_s": round(float(m["train_images_per_second"]), 1),
        "threads": m.get("threads"),
        "learning_rate": result.config.learning_rate,
        "beta_mm_per_deg": result.beta,
        "gate_translation_mm": m["gate_translation_mm"],
        "gate_rotation_deg": m["gate_rotation_deg"],
        "gate_dof": m["gate_dof"],
        "seconds_to_gate": None if to_gate is None else round(float(to_gate), 1),
        "test_fine": {k: round(float(m[f"test_{k}"]), 4) for k in keys},
        "val_fine": {k: round(float(m[f"val_{k}"]), 4) for k in keys},
        "test_views": m["gate_views"],
        "passes_gate": m["passes_gate"],
        "passes_gate_4dof": m["passes_gate_4dof"],
        "passes_gate_6dof": m["passes_gate_6dof"],
        "history": [
            {k: round(float(v), 4) for k, v in h.items() if k != "train_insertions"}
            for h in result.history
        ],
        "target_s": TRAIN_TARGET_S,
        "met": bool(m["passes_gate"] and to_gate is not None and to_gate <= TRAIN_TARGET_S),
        "load_average_before": [round(x, 2) for x in load_before],
        "load_average_after": [round(x, 2) for x in os.getloadavg()],
    }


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
    parser.add_argument("--train-seconds", type=float, default=TRAIN_TARGET_S, help="0: skip")
    parser.add_argument("--train-only", type=Path, metavar="DIR", help="an existing dataset")
    parser.add_argument("--margin", type=float, default=1.0, help="vsdata build --margin")
    parser.add_argument("--dof", type=int, choices=(4, 6), default=6, help="the gate's DOF")
    parser.add_argument("--lr", type=float, help="learning rate (default: the card's)")
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    if args.train_only is not None:
        previous = json.loads(args.out.read_text()) if args.out.is_file() else {}
        previous["training"] = _train(args.train_only, args.train_seconds, args.dof, args.lr)
        for key, value in previous["training"].items():
            if key != "history":
                print(f"{key:>22}: {value}")
        args.out.write_text(json.dumps(previous, indent=2) + "\n", encoding="utf-8")
        print(f"wrote {args.out}", file=sys.stderr)
        return 0
    from plant.sim.eye_in_hand import render_reference, render_wide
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
    wide = render_wide(card, args.margin) if args.margin != 1.0 else None
    synth = ViewSynth(ref.image, ref.camera.K, ref.n, ref.d, eye.resolution, wide)
    t = time.perf_counter()
    synth.views(poses)
    warp_s = time.perf_counter() - t
    root = args.keep or Path(tempfile.mkdtemp(prefix="pegvs-pose-"))
    try:
        margin = ["--margin", f"{args.margin:g}"]
        plain_s = _build(root / "plain", args.views, margin)
        perturbed_s = _build(
            root / "perturbed", args.views, [*margin, "--perturb", "glow,patch:0.1,noise:5"]
        )
        size = sum(p.stat().st_size for p in (root / "plain").rglob("*") if p.is_file())
        training = (
            _train(root / "plain", args.train_seconds, args.dof, args.lr)
            if args.train_seconds > 0
            else None
        )
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)
    result = {
        "views": args.views,
        "card": "LED",
        "reference": f"{eye.image_size[0]}x{eye.image_size[1]}",
        "margin": args.margin,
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
        "training": training,
    }
    for key, value in result.items():
        if key != "training":
            print(f"{key:>22}: {value}")
    for key, value in (training or {}).items():
        if key != "history":
            print(f"{'training.' + key:>22}: {value}")
    args.out.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
