"""The ``single-image`` source: a pose dataset from one eye-in-hand image (Bateux Sec. IV).

``vsdata build --source single-image --card LED --views 11000 --out D`` renders ``I0``
with the card's ``[eye_in_hand]`` camera at the reference pose ``r0``
(:mod:`plant.sim.eye_in_hand`), or takes a real cell's (``--reference PNG``, the card's
image size, 8-bit RGB), draws the paper's poses scaled to the card's working distance
(:func:`vsdata.single_image.paper_draws`; ``--poses NPY`` gives them instead), warps
``I0`` into each view by the board plane's homography, perturbs the views
(``--perturb SPEC``: :mod:`vsdata.perturb`, the same code training uses) and writes them
in shards with labels ``(c0tc, θu)``.  Every view is its own group: the splits hold out
views, within each draw (so the fine draw's held-out views decide the gate).

Bad input — no ``[eye_in_hand]``, a reference image of the wrong size or format, NaN
poses, a plane that does not lie in front of a camera, a bad perturbation — is found
before anything is written: one line, exit 2.

``--margin M`` warps the views from a render of ``r0`` ``M`` times as wide (the same focal
length; :func:`plant.sim.eye_in_hand.render_wide`) instead of from ``I0``: a view that
reaches beyond ``I0`` then shows board, as the plant's camera does, not the black border
whose width tells the pose (``bench/pose_border.py``: a model trained on the black borders
reads the pose off them and fails on the plant's images).  The stored reference is still
``I0``; ``info.extra.margin`` records ``M`` (absent at 1, the build of before).

``--render-views`` renders every view with the plant's eye-in-hand camera at its pose
(:class:`plant.sim.eye_plant.EyePlant`, the clean world) instead of warping one image: not
the paper's method (a real cell has one image), the simulation's check of what the planar
assumption costs (issue 12 §6b): the pins and parts that stand off the board move with
parallax in these views, and not in a homography's.  ``info.extra.views`` records it.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from plant.errors import PlantError
from vsdata._pose_info import PoseInfo, reference_camera
from vsdata._pose_store import PoseDatasetWriter, view_id
from vsdata.cards import Card, load_card
from vsdata.errors import PoseError, SourceError
from vsdata.perturb import Perturber, PerturbSettings
from vsdata.pose import check_plane, pose_vector
from vsdata.progress import Progress
from vsdata.single_image import Draw, ViewSynth, draw_poses, paper_draws, poses_from_vectors
from vsdata.splits import split_by_insertion


def read_reference(path: Path, size: tuple[int, int]) -> NDArray[np.uint8]:
    """An 8-bit RGB PNG of exactly ``size`` (width, height), as ``uint8 [H, W, 3]`` RGB."""
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise SourceError(f"--reference {path}: not a readable image")
    if raw.dtype != np.uint8 or raw.ndim != 3 or raw.shape[2] != 3:
        kind = f"{raw.dtype}, {1 if raw.ndim == 2 else raw.shape[2]} channel(s)"
        raise SourceError(f"--reference {path}: expected 8-bit RGB, got {kind}")
    h, w = raw.shape[:2]
    if (w, h) != tuple(size):
        raise SourceError(
            f"--reference {path}: {w}x{h} px, the card's eye-in-hand camera gives"
            f" {size[0]}x{size[1]}"
        )
    out: NDArray[np.uint8] = np.ascontiguousarray(raw[..., ::-1])
    return out


def parse_plane(text: str) -> tuple[NDArray[np.float64], float]:
    """``nx,ny,nz,d`` (the plane in the reference camera, metres)."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise SourceError(f"--plane {text!r}: expected four numbers nx,ny,nz,d") from None
    if len(values) != 4:
        raise SourceError(f"--plane {text!r}: expected four numbers nx,ny,nz,d")
    return check_plane(values[:3], values[3])


def load_poses(path: Path) -> tuple[NDArray[np.float64], NDArray[np.uint8], tuple[str, ...]]:
    """Given poses, their draw of each and the draws' names: an ``.npy`` of ``(c0tc, θu)``
    rows ``[n, 6]`` (metres, radians; one draw, ``given``), or an ``.npz`` with ``poses``
    ``[n, 6]``, ``draw`` ``[n]`` (an index into ``names``) and ``names`` (e.g. ``coarse``,
    ``fine``: the gate reads the held-out views of ``fine``)."""
    try:
        arr = np.load(path, allow_pickle=False)
        if isinstance(arr, np.lib.npyio.NpzFile):
            with arr:
                vectors, draw, names = arr["poses"], arr["draw"], arr["names"]
        else:
            vectors, draw, names = arr, np.zeros(len(arr), np.int64), np.array(["given"])
    except (OSError, ValueError, KeyError) as exc:
        raise SourceError(f"--poses {path}: not a readable .npy or .npz of poses: {exc}") from None
    try:
        poses = poses_from_vectors(vectors)
    except PoseError as exc:
        raise SourceError(f"--poses {path}: {exc}") from None
    draw = np.asarray(draw)
    if draw.shape != (len(poses),) or draw.dtype.kind not in "iu":
        raise SourceError(f"--poses {path}: draw must be {len(poses)} integer indices")
    if len(names) > 255 or (len(draw) and not 0 <= draw.min() <= draw.max() < len(names)):
        raise SourceError(f"--poses {path}: draw indices beyond the {len(names)} names (<= 255)")
    return poses, draw.astype(np.uint8), tuple(str(n) for n in names)


class SingleImageSource:
    """``vsdata build --source single-image``: the one-image pose dataset."""

    name = "single-image"
    help = "a pose dataset from one eye-in-hand image (Bateux et al.): views by homography"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        """The source's options."""
        parser.add_argument("--card", required=True, help="component card with [eye_in_hand]")
        parser.add_argument("--views", type=int, default=11000, help="views (default 11000)")
        parser.add_argument("--seed", type=int, default=0, help="seed of the draws (default 0)")
        parser.add_argument("--shard", type=int, default=1000, help="views per shard (1000)")
        parser.add_argument("--reference", type=Path, metavar="PNG", help="I0 of a real cell")
        parser.add_argument(
            "--poses",
            type=Path,
            metavar="NPY|NPZ",
            help="[n, 6] poses instead (.npz: poses, draw, names: the draws kept apart)",
        )
        parser.add_argument("--plane", metavar="NX,NY,NZ,D", help="the plane in c0 instead")
        parser.add_argument(
            "--margin",
            type=float,
            default=1.0,
            metavar="M",
            help="warp the views from a render of r0 M times as wide as I0 (1 to 3; default"
            " 1: from I0, black beyond it)",
        )
        parser.add_argument(
            "--render-views",
            action="store_true",
            help="render each view with the plant's eye-in-hand camera at its pose instead of"
            " warping I0 (the planar assumption's check; not with --reference or --margin)",
        )
        parser.add_argument("--perturb", metavar="SPEC", help="perturb views, e.g. glow,patch:0.1")
        parser.add_argument("--perturb-share", type=float, default=0.5, metavar="P")
        parser.add_argument("--photos", default="train", metavar="SET|DIR")
        parser.add_argument("--val", type=float, default=0.1, help="val share of each draw")
        parser.add_argument("--test", type=float, default=0.1, help="test share of each draw")

    def build(self, args: argparse.Namespace, out: Path, progress: bool) -> dict[str, Any]:
        """Check everything, render ``I0``, synthesise and write the views."""
        start = time.perf_counter()
        card = load_card(args.card)
        eye = card.eye_in_hand
        if eye is None:
            raise SourceError(f"card {card.name!r} has no [eye_in_hand] section")
        if args.shard < 1:
            raise SourceError(f"--shard must be >= 1, got {args.shard}")
        given = None if args.reference is None else read_reference(args.reference, eye.image_size)
        if not (1.0 <= args.margin <= 3.0):
            raise SourceError(f"--margin must be in [1, 3], got {args.margin:g}")
        if given is not None and args.margin != 1.0:
            raise SourceError("--margin renders the wider reference: not with --reference")
        if args.render_views and (given is not None or args.margin != 1.0):
            raise SourceError("--render-views renders every view: not with --reference or --margin")
        perturber = None
        if args.perturb:
            perturber = Perturber(
                PerturbSettings.parse(args.perturb, args.perturb_share, args.photos)
            )
        rng = np.random.default_rng(np.random.SeedSequence([args.seed, 0x51]))
        if args.poses is not None:
            poses, draw_index, names = load_poses(args.poses)
            vectors = np.array([pose_vector(T) for T in poses]).reshape(-1, 6)
            draws: tuple[Draw, ...] = tuple(
                Draw(name, int(np.sum(draw_index == k)), _spread(vectors[draw_index == k]))
                for k, name in enumerate(names)
            )
        else:
            try:
                draws = paper_draws(args.views, eye.height)
            except PoseError as exc:
                raise SourceError(f"--views: {exc}") from None
            poses = np.concatenate([draw_poses(d, rng) for d in draws])
            draw_index = np.repeat(np.arange(len(draws), dtype=np.uint8), [d.count for d in draws])
        if len(poses) == 0:
            raise SourceError("no poses to build views of")
        plane = None if args.plane is None else parse_plane(args.plane)
        ref = _render(card)
        image = ref.image if given is None else given
        n, d = (ref.n, ref.d) if plane is None else plane
        camera = reference_camera(
            ref.camera.K,
            ref.camera.width,
            ref.camera.height,
            ref.camera.rotation,
            ref.camera.position,
        )
        info = PoseInfo(
            component=card.name,
            camera=camera,
            n=n,
            d=d,
            resolution=eye.resolution,
            source="single-image",
            draws=tuple(dr.to_dict() for dr in draws),
            card_fingerprint=card.fingerprint(),
            extra={
                "seed": args.seed,
                "reference": "given" if given is not None else "rendered",
                "perturb": None if perturber is None else perturber.describe(),
                **({} if args.margin == 1.0 else {"margin": args.margin}),
                **({"views": "rendered by the plant"} if args.render_views else {}),
            },
        )
        source = None if args.margin == 1.0 else _render_wide(card, args.margin)
        synth = ViewSynth(image, info.K0, info.n, info.d, info.resolution, source)
        for k, T in enumerate(poses):  # every pose checked before anything is written
            try:
                synth.homography(T)
            except PoseError as exc:
                raise SourceError(f"pose {k}: {exc}") from None
        maker: ViewSynth | PlantViews = PlantViews(card) if args.render_views else synth
        prng = np.random.default_rng(np.random.SeedSequence([args.seed, 0x9E7]))
        with (
            PoseDatasetWriter.create(out, info, image) as writer,
            Progress(len(poses), "views", enabled=progress, unit="views") as bar,
        ):
            for lo in range(0, len(poses), args.shard):
                hi = min(lo + args.shard, len(poses))
                views = maker.views(poses[lo:hi])
                if perturber is not None:
                    views = perturber(views, prng)
                writer.add_shard(views, poses[lo:hi], draw_index[lo:hi])
                bar.update(hi - lo)
            splits: dict[str, list[str]] = {}
            for k in range(len(draws)):
                ids = [view_id(int(i)) for i in np.flatnonzero(draw_index == k)]
                if len(ids) < 3:
                    part = {"train": ids}
                else:
                    part = split_by_insertion(ids, val=args.val, test=args.test, seed=args.seed)
                for name, members in part.items():
                    splits.setdefault(name, []).extend(members)
            writer.set_splits(splits)
        return {
            "path": str(out),
            "insertions": len(poses),
            "samples": len(poses),
            "views": len(poses),
            "draws": [dr.to_dict() for dr in draws],
            "splits": {k: len(v) for k, v in splits.items()},
            "seconds": round(time.perf_counter() - start, 2),
        }


class PlantViews:
    """Views ``uint8 [n, r, r, 3]`` of poses ``c0Tc`` rendered by the plant's eye-in-hand
    camera (the TCP placed so that the camera is there), each area-averaged to the card's
    resolution as :meth:`plant.sim.eye_plant.EyePlant.eye_view` gives the servo."""

    def __init__(self, card: Card) -> None:
        from plant.cell.pbvs_loop import camera_truth
        from plant.sim.eye_plant import EyePlant

        self._plant = EyePlant(card)
        self._wTc0 = camera_truth(self._plant)

    def views(self, poses: NDArray[np.float64]) -> NDArray[np.uint8]:
        """The rendered views of ``poses`` (``[n, 4, 4]``)."""
        out = []
        for T in poses:
            tcp = self._plant.tcp_pose_of_camera(self._wTc0 @ T)
            try:
                self._plant.place_pose(tcp[:3, 3], tcp[:3, :3])
            except PlantError as exc:
                raise SourceError(f"--render-views: {exc}") from None
            out.append(self._plant.eye_view())
        return np.stack(out)


def _spread(vectors: NDArray[np.float64]) -> tuple[float, float, float, float, float, float]:
    """The standard deviations of a draw's ``(c0tc, θu)`` rows (zeros for none)."""
    sd = np.std(vectors, axis=0) if len(vectors) else np.zeros(6)
    a, b, c, d, e, f = (float(v) for v in sd)
    return (a, b, c, d, e, f)


def _render_wide(card: Card, margin: float) -> Any:
    from plant.sim.eye_in_hand import render_wide

    try:
        return render_wide(card, margin)
    except PlantError as exc:
        raise SourceError(f"card {card.name!r}: cannot render the wide reference: {exc}") from None


def _render(card: Card) -> Any:
    from plant.sim.eye_in_hand import render_reference

    try:
        return render_reference(card)
    except PlantError as exc:
        raise SourceError(
            f"card {card.name!r}: cannot render the eye-in-hand image: {exc}"
        ) from None
