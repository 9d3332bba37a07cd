"""Probe (issue 12 §3/§6a): the one-image views' black border tells the pose, and the plant
never shows it.

A view of a virtual camera that sees beyond ``I0`` is black there (Bateux Sec. IV-A, and
``vsdata build --source single-image``): the width of that border grows with the
translation, so a net can read the pose off it.  The plant's eye-in-hand camera sees real
board there.  ``vsdata build --source single-image --margin 2`` warps the views from a
render of ``r0`` twice as wide (:func:`plant.sim.eye_in_hand.render_wide`: 768 px, the same
focal length), so that a view reaching beyond ``I0`` shows board as the plant's camera does.

``diagnose`` gives a pose model's error against the truth on the plant's views at starts
of the 4-DOF draw: raw, masked to ``I0``'s footprint by the *true* pose (a diagnostic, never
a method: it uses the answer), and on the plain homography's views of the same poses.

Run (LED, the 4-DOF draw of :mod:`plant.workflows.pbvs_alone`, 5,500 views; compact, 1,500 s
of training each under ``nice`` on 2 loaded cores)::

    nice -n 19 python -m plant.workflows.pbvs_alone poses --views 5500 --out P.npy
    vsdata build --source single-image --card LED --poses P.npy [--margin 2] --out D
    vszoo train --data D --card LED --registry R --dof 4 --epochs 1000 --patience 1000 \
        --max-seconds 1500
    nice -n 19 python bench/pose_border.py diagnose --registry R --ref LED-pose/1 [--ref ...]

Prints the figures and writes ``bench/pose_border.json`` (per model, the RMSE of each kind
of view; the starts, the commit and the load beside them).  Measured with ``--ref
LED-pose/1 --ref LED-pose/2`` (LED-pose/1 from the tool's dataset, LED-pose/2 from
``--margin 2``): see the JSON.  PBVS alone in the plant with each: ``python -m
plant.workflows.pbvs_alone run``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
from pathlib import Path

import numpy as np


def diagnose(registry: Path, ref: str, starts: int = 40) -> dict[str, dict[str, float]]:
    """The model's RMSE against the truth on raw, truth-masked and homography views."""
    from models.registry import Registry
    from plant.cell.pbvs_loop import camera_truth
    from plant.sim.eye_in_hand import render_reference
    from plant.sim.eye_plant import EyePlant
    from plant.workflows.pbvs_alone import draw_starts, four_dof_sigma
    from vsdata.cards import load_card
    from vsdata.pose import pose_from_vector, pose_vector
    from vsdata.single_image import ViewSynth

    card = load_card("LED")
    model = Registry(registry).load_pose(ref)
    reference = render_reference(card)
    r = card.eye_in_hand.resolution  # type: ignore[union-attr]
    args = (reference.camera.K, reference.n, reference.d, r)
    synth = ViewSynth(reference.image, *args)
    white = ViewSynth(np.full_like(reference.image, 255), *args)
    plant = EyePlant(card)
    wTc0 = camera_truth(plant)
    errors: dict[str, list[list[float]]] = {"plant": [], "masked by the truth": [], "synth": []}
    for v in draw_starts(four_dof_sigma(0.2), starts, seed=0):
        T = pose_from_vector(v)
        tcp = plant.tcp_pose_of_camera(wTc0 @ T)
        plant.reset(tcp[:3, 3], tcp[:3, :3])
        raw = plant.eye_view()
        masked = np.round(raw * (white.view(T) / 255.0)).astype(np.uint8)
        for name, view in zip(errors, (raw, masked, synth.view(T)), strict=True):
            e = pose_vector(model.pose(view)) - v
            errors[name].append([math.hypot(e[0], e[1]) * 1e3, abs(e[2]) * 1e3, math.degrees(e[5])])
    plant.close()
    out: dict[str, dict[str, float]] = {}
    for name, rows in errors.items():
        lat, depth, rz = np.sqrt(np.mean(np.square(rows), axis=0))
        out[name] = {"lateral_rmse_mm": lat, "depth_rmse_mm": depth, "rz_rmse_deg": rz}
        print(f"{ref} {name:>20}: RMSE lateral {lat:.2f} mm, depth {depth:.2f} mm, rz {rz:.2f} deg")
    return {k: {m: round(float(x), 4) for m, x in v.items()} for k, v in out.items()}


def main() -> int:
    """The command line (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("diagnose")
    d.add_argument("--registry", type=Path, required=True)
    d.add_argument("--ref", action="append", required=True, help="repeatable")
    d.add_argument("--starts", type=int, default=40)
    d.add_argument("--out", type=Path, default=Path(__file__).with_suffix(".json"))
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    load_before = os.getloadavg()
    models = {ref: diagnose(args.registry, ref, args.starts) for ref in args.ref}
    git = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
    ).stdout.strip()
    result = {
        "card": "LED",
        "starts": args.starts,
        "draw": "4-DOF (plant.workflows.pbvs_alone.four_dof_sigma at 0.2 m), seed 0",
        "views": {
            "plant": "the eye-in-hand camera's render at the start",
            "masked by the truth": "the same, black beyond I0's footprint (uses the true pose)",
            "synth": "the homography view of I0 (vsdata build --source single-image)",
        },
        "models": models,
        "git": git,
        "cpus": os.cpu_count(),
        "load_average_before": [round(x, 2) for x in load_before],
        "load_average_after": [round(x, 2) for x in os.getloadavg()],
    }
    tmp = args.out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=2) + "\n")
    os.replace(tmp, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
