"""Probe (issue 12 §3/§6a): the one-image views' black border tells the pose, and the plant
never shows it.

A view of a virtual camera that sees beyond ``I0`` is black there (Bateux Sec. IV-A, and
``vsdata build --source single-image``): the width of that border grows with the
translation, so a net can read the pose off it.  The plant's eye-in-hand camera sees real
board there.  Two parts:

* ``diagnose``: a pose model's error against the truth on the plant's views at starts of
  the 4-DOF draw, raw, with the plant's view masked to ``I0``'s footprint by the *true* pose
  (a diagnostic, never a method: it uses the answer) and on the homography's views of the
  same poses.
* ``build``: the 4-DOF dataset from a reference twice as wide as the view (the eye camera
  at ``r0`` rendered at 768 px with ``fovy = 2 atan(2 tan 30°)``, the same focal length in
  pixels), so that no view of the draw reaches beyond it: the views' intrinsics are the eye
  camera's, the stored reference image the card's 384 px ``I0`` (so its ``K_view`` and
  verification hold), views warped at ``2r`` and area-averaged as the tool's.

Run (LED, the 4-DOF draw of :mod:`plant.workflows.pbvs_alone`, 5,500 views; compact, 1,500 s
of training each under ``nice`` on 2 loaded cores)::

    nice -n 19 python -m plant.workflows.pbvs_alone poses --views 5500 --out P.npy
    nice -n 19 python bench/pose_border.py build --poses P.npy --out D
    nice -n 19 python bench/pose_border.py diagnose --registry R --ref LED-pose/1

Measured: the tool's dataset (``LED-pose/1``): held-out views lateral 2.48 mm, depth
1.44 mm, rz 4.0 deg (spread 13.5 mm, 19.7 deg); on the plant's views at 40 starts lateral
12.2 mm, depth 21.9 mm, rz 6.1 deg RMSE, masked by the truth 2.43 / 1.67 mm / 0.61 deg, on
the homography's views 2.42 / 1.68 mm / 0.60 deg.  The wide reference (``LED-pose/2``):
held-out views lateral 4.33 mm, depth 1.43 mm, rz 3.5 deg — worse on its own views (the
border no longer helps); on the plant's views at the same 40 starts 6.04 / 1.48 mm /
0.99 deg, on the tool's black-bordered views 8.36 / 23.1 mm / 4.9 deg (the reverse of
``LED-pose/1``).  PBVS alone in the plant (``python -m plant.workflows.pbvs_alone
run``, 50 starts of the draw) converged in 48 of 50, all 48 within the 4-DOF figures;
``LED-pose/1`` converged in 3 of 50, none within them.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import cv2
import mujoco
import numpy as np
from numpy.typing import NDArray

MARGIN = 2


def _wide_reference(card, margin: int) -> tuple[NDArray[np.uint8], NDArray[np.float64]]:  # type: ignore[no-untyped-def]
    """The eye camera's image at ``r0`` ``margin`` times as wide (same focal length), its K."""
    from plant.sim.eye_in_hand import CAMERA, eye_spec, reference_tcp
    from plant.sim.render import SceneRenderer, camera_from_mujoco

    eye = card.eye_in_hand
    spec = eye_spec(card)
    cam = spec.camera(CAMERA)
    width = margin * eye.image_size[0]
    cam.fovy = math.degrees(2 * math.atan(margin * math.tan(eye.fovy / 2)))
    cam.resolution = [width, width]
    model = spec.compile()
    data = mujoco.MjData(model)
    data.qpos[:3] = reference_tcp(card)
    mujoco.mj_forward(model, data)
    renderer = SceneRenderer(model, width, width)
    try:
        image = renderer.render(model, data, CAMERA).copy()
    finally:
        renderer.close()
    return image, camera_from_mujoco(model, data, CAMERA, width, width).K


def build(poses_path: Path, out: Path, margin: int = MARGIN) -> None:
    """The dataset of the poses in ``poses_path`` from the wide reference."""
    from plant.sim.eye_in_hand import render_reference
    from vsdata._pose_info import PoseInfo, reference_camera
    from vsdata._pose_store import PoseDatasetWriter, view_id
    from vsdata.cards import load_card
    from vsdata.pose import plane_homography, rescale_intrinsics
    from vsdata.single_image import poses_from_vectors
    from vsdata.splits import split_by_insertion

    card = load_card("LED")
    eye = card.eye_in_hand
    assert eye is not None
    w, r = eye.image_size[0], eye.resolution
    ref = render_reference(card)
    wide, K_wide = _wide_reference(card, margin)
    K_big = rescale_intrinsics(ref.camera.K, 2 * r / w)
    vectors = np.load(poses_path)
    poses = poses_from_vectors(vectors)
    camera = reference_camera(ref.camera.K, w, w, ref.camera.rotation, ref.camera.position)
    draw = {"name": "given", "count": len(poses), "sigma": vectors.std(axis=0).tolist()}
    extra = {"probe": f"wide reference, margin {margin}"}
    info = PoseInfo(card.name, camera, ref.n, ref.d, r, "single-image", (draw,),
                    card.fingerprint(), extra=extra)  # fmt: skip
    start, beyond = time.perf_counter(), 0
    ones = np.full(wide.shape[:2], 255, np.uint8)
    with PoseDatasetWriter.create(out, info, ref.image) as writer:
        for lo in range(0, len(poses), 1000):
            hi = min(lo + 1000, len(poses))
            views = np.empty((hi - lo, r, r, 3), np.uint8)
            for k, T in enumerate(poses[lo:hi]):
                H = plane_homography(K_wide, T, ref.n, ref.d, K_big)
                big = cv2.warpPerspective(wide, H, (2 * r, 2 * r), flags=cv2.INTER_LINEAR)
                beyond += int((cv2.warpPerspective(ones, H, (2 * r, 2 * r)) < 128).any())
                views[k] = cv2.resize(big, (r, r), interpolation=cv2.INTER_AREA)
            writer.add_shard(views, poses[lo:hi], np.zeros(hi - lo, np.uint8))
        ids = [view_id(i) for i in range(len(poses))]
        writer.set_splits(split_by_insertion(ids, val=0.1, test=0.1, seed=0))
    took = time.perf_counter() - start
    print(f"{len(poses)} views in {took:.1f} s; views reaching beyond the wide I0: {beyond}")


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
    b = sub.add_parser("build")
    b.add_argument("--poses", type=Path, required=True)
    b.add_argument("--out", type=Path, required=True)
    b.add_argument("--margin", type=int, default=MARGIN)
    d = sub.add_parser("diagnose")
    d.add_argument("--registry", type=Path, required=True)
    d.add_argument("--ref", required=True)
    d.add_argument("--starts", type=int, default=40)
    args = parser.parse_args()
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    if args.cmd == "build":
        build(args.poses, args.out, args.margin)
    else:
        diagnose(args.registry, args.ref, args.starts)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
