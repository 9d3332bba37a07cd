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
    nice -n 19 python bench/pose_border.py diagnose --registry R --ref LED-pose/1

Measured: the tool's dataset (``LED-pose/1``): held-out views lateral 2.48 mm, depth
1.44 mm, rz 4.0 deg (spread 13.5 mm, 19.7 deg); on the plant's views at 40 starts lateral
12.2 mm, depth 21.9 mm, rz 6.1 deg RMSE, masked by the truth 2.43 / 1.67 mm / 0.61 deg, on
the homography's views 2.42 / 1.68 mm / 0.60 deg.  ``--margin 2`` (``LED-pose/2``):
held-out views lateral 4.33 mm, depth 1.43 mm, rz 3.5 deg — worse on its own views (the
border no longer helps); on the plant's views at the same 40 starts 6.04 / 1.48 mm /
0.99 deg, on the tool's black-bordered views 8.36 / 23.1 mm / 4.9 deg (the reverse of
``LED-pose/1``).  PBVS alone in the plant (``python -m plant.workflows.pbvs_alone
run``, 50 starts of the draw) converged in 48 of 50, all 48 within the 4-DOF figures;
``LED-pose/1`` converged in 3 of 50, 2 within them (the 4-DOF estimate, tilt dropped).
``LED-pose/2`` was trained on a probe's dataset that ``--margin 2`` rebuilds bit for bit.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np


def diagnose(registry: Path, ref: str, starts: int = 40) -> None:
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
    for name, rows in errors.items():
        lat, depth, rz = np.sqrt(np.mean(np.square(rows), axis=0))
        print(f"{name:>20}: RMSE lateral {lat:.2f} mm, depth {depth:.2f} mm, rz {rz:.2f} deg")


def main() -> int:
    """The command line (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("diagnose")
    d.add_argument("--registry", type=Path, required=True)
    d.add_argument("--ref", required=True)
    d.add_argument("--starts", type=int, default=40)
    args = parser.parse_args()
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    diagnose(args.registry, args.ref, args.starts)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
