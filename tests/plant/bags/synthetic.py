"""A synthetic logged run (no physics): cameras placed as the card says, seeded random images.

It writes bags through the real :class:`plant.bags.BagWriter` and, for the
robustness tests, variants with a topic left out, poses shifted away from the
images, an unknown image encoding or a sample cut short.  The expected dataset
content is computed directly with :mod:`vsdata.crop`, so the bag path can be
compared bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from plant.bags import BagWriter
from plant.bags import _messages as m
from plant.bags._topics import image_topic, optical_frame
from vsdata import Camera, DatasetInfo, extract_crop, look_at
from vsdata.cards import Card

MS = 1_000_000


@dataclass
class SyntheticRun:
    """What a cell would log: calibration, hole, and per insertion a success and its samples."""

    card: Card
    cameras: tuple[Camera, ...]
    h: NDArray[np.float64]
    l: NDArray[np.float64]  # noqa: E741
    success: list[NDArray[np.float64]]
    attempts: list[int]
    tcps: list[NDArray[np.float64]]  # [samples, 3] per insertion
    images: list[NDArray[np.uint8]]  # [samples, cams, H, W, 3] per insertion
    ids: list[str] = field(default_factory=list)

    def info(self) -> DatasetInfo:
        """The dataset info a build from this run's bag must produce."""
        return DatasetInfo(
            component=self.card.name,
            cameras=self.cameras,
            l=self.l,
            h=self.h,
            resolution=self.card.cameras.resolution,
            crop_side=self.card.cameras.crop_side,
            source="bag",
        )

    def expected_crops(self, k: int) -> NDArray[np.uint8]:
        """Crops of insertion ``k``, cut directly from the images."""
        info = self.info()
        r, over = info.resolution, self.card.cameras.oversample
        imgs = self.images[k]
        return np.stack(
            [
                np.stack(
                    [
                        extract_crop(imgs[s, c], info.geometry[c], r, over)
                        for c in range(len(self.cameras))
                    ]
                )
                for s in range(imgs.shape[0])
            ]
        )


def cameras_of(card: Card, h: NDArray[np.float64], image_size: int = 96) -> tuple[Camera, ...]:
    """Cameras placed at the card's azimuths/elevation/distance around ``h``."""
    cams = []
    el = card.cameras.elevation
    for j, az in enumerate(card.cameras.azimuths):
        pos = h + card.cameras.distance * np.array(
            [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]
        )
        cams.append(look_at(f"cam{j}", pos, h, image_size, image_size, card.cameras.fovy))
    return tuple(cams)


def synthetic_run(
    card: Card, insertions: int = 2, samples: int = 3, seed: int = 0, image_size: int = 96
) -> SyntheticRun:
    """A run of ``insertions`` successes with ``samples`` sampled poses each."""
    rng = np.random.default_rng(seed)
    h = np.array([0.01, -0.02, 0.0016])
    cams = cameras_of(card, h, image_size)
    run = SyntheticRun(card, cams, h, np.array([0.0, 0.0, -1.0]), [], [], [], [])
    for k in range(insertions):
        success = h + np.array([*rng.uniform(-2e-4, 2e-4, 2), 0.005])
        offs = np.column_stack(
            [rng.uniform(-1e-3, 1e-3, (samples, 2)), rng.uniform(0, 1e-3, samples)]
        )
        run.success.append(success)
        run.attempts.append(int(rng.integers(1, 9)))
        run.tcps.append(success + offs)
        run.images.append(
            rng.integers(0, 256, (samples, len(cams), image_size, image_size, 3), dtype=np.uint8)
        )
        run.ids.append(f"ins-{k:03d}")
    return run


def write_bag(
    run: SyntheticRun,
    path: Path,
    fmt: str,
    *,
    compressed: bool = False,
    drop: tuple[str, ...] = (),
    pose_shift_ns: int = 0,
    encoding: str | None = None,
    cut_last_sample: bool = False,
    success_tcp_in_event: bool = True,
    tf_chain: bool = False,
) -> Path:
    """Write the run as a bag; the keyword arguments make the broken variants."""
    t = 1_000 * MS
    with BagWriter(path, fmt, compressed_images=compressed) as bag:
        if "session" not in drop:
            bag.write_event(
                t,
                "session",
                component=run.card.name,
                cameras=[c.name for c in run.cameras],
                l=run.l.tolist(),
            )
        if "tf" in drop:
            bag._cameras = run.cameras
        elif tf_chain:
            _write_tf_chain(bag, t, run.cameras)
        else:
            bag.set_cameras(t, run.cameras)
        if "hole" not in drop:
            bag.write_hole(t, run.h)
        for k, iid in enumerate(run.ids):
            t += 100 * MS
            bag.write_event(t, "insertion_start", iid, source={"synthetic": k})
            for a in range(1, run.attempts[k] + 1):
                t += 10 * MS
                bag.write_event(t, "attempt_start", iid, attempt=a, target=run.success[k].tolist())
                if "pose" not in drop:
                    bag.write_pose(t, run.success[k] + 1e-4 * a)
                if a < run.attempts[k]:
                    bag.write_event(t + MS, "attempt_failure", iid, attempt=a)
            t += 10 * MS
            if "pose" not in drop:
                bag.write_pose(t, run.success[k])
            fields = {"attempt": run.attempts[k], "attempts": run.attempts[k]}
            if success_tcp_in_event:
                fields["tcp"] = run.success[k].tolist()
            bag.write_event(t, "success", iid, **fields)
            n = len(run.tcps[k])
            for s in range(n):
                t += 50 * MS
                bag.write_event(t, "sample_start", iid, sample=s, target=run.tcps[k][s].tolist())
                t += 20 * MS
                if "pose" not in drop:
                    bag.write_pose(t + pose_shift_ns, run.tcps[k][s])
                if "images" not in drop:
                    imgs = {c.name: run.images[k][s, j] for j, c in enumerate(run.cameras)}
                    if encoding is None:
                        bag.write_images(t, imgs)
                    else:
                        _write_odd_images(bag, t, imgs, encoding)
                t += 5 * MS
                if not (cut_last_sample and k == len(run.ids) - 1 and s == n - 1):
                    bag.write_event(t, "sample_end", iid, sample=s)
            bag.write_event(t + MS, "insertion_end", iid, success=True)
    return path


def _write_tf_chain(bag: BagWriter, t: int, cameras: tuple[Camera, ...]) -> None:
    """``world -> base -> <cam>_link -> <cam>_optical_frame``, composing to each camera's pose."""
    from plant.bags._topics import TF_STATIC_TOPIC

    a = 0.4
    rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    base = Camera("base", 1, 1, 1.0, 1.0, 0.0, 0.0, rz, np.array([0.3, -0.1, 0.05]))
    pairs: list[tuple[str, str, Camera]] = [("world", "base", base)]
    for cam in cameras:
        # the link sits 2 cm along the base's x from the optical centre, rotated about x
        b = 0.3
        rx = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(b), -np.sin(b)], [0.0, np.sin(b), np.cos(b)]])
        link_in_world = Camera(
            "l", 1, 1, 1.0, 1.0, 0.0, 0.0, rz @ rx, cam.position + rz @ [0.02, 0, 0]
        )
        # base-from-link and link-from-optical
        r_bl = rz.T @ link_in_world.rotation
        t_bl = rz.T @ (link_in_world.position - base.position)
        r_lo = link_in_world.rotation.T @ cam.rotation
        t_lo = link_in_world.rotation.T @ (cam.position - link_in_world.position)
        pairs.append(
            ("base", f"{cam.name}_link", Camera("x", 1, 1, 1.0, 1.0, 0.0, 0.0, r_bl, t_bl))
        )
        pairs.append(
            (
                f"{cam.name}_link",
                optical_frame(cam.name),
                Camera("y", 1, 1, 1.0, 1.0, 0.0, 0.0, r_lo, t_lo),
            )
        )
    transforms = []
    for parent, child, pose in pairs:
        transforms += bag.codec.transforms(t, parent, [(child, pose)]).transforms
    msg = bag.codec._types[m.TF_MESSAGE](transforms=transforms)
    bag._write(TF_STATIC_TOPIC, m.TF_MESSAGE, t, msg)
    bag._cameras = cameras


def _write_odd_images(
    bag: BagWriter, t: int, imgs: dict[str, NDArray[np.uint8]], encoding: str
) -> None:
    """Images whose ``encoding`` field is ``encoding`` (pixels unchanged)."""
    for name, rgb in imgs.items():
        msg = bag.codec.image(t, optical_frame(name), rgb)
        msg.encoding = encoding
        bag._write(image_topic(name), m.IMAGE, t, msg)
        cam = next(c for c in bag.cameras if c.name == name)
        bag._write(
            f"/pegvs/{name}/camera_info",
            m.CAMERA_INFO,
            t,
            bag.codec.camera_info(t, optical_frame(name), cam),
        )


def rename_topics(src: Path, dst: Path, mapping: dict[str, str]) -> Path:
    """Copy a ROS 2 bag, renaming topics as a cell with its own names would have logged them."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer

    with (
        AnyReader([src]) as reader,
        Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP) as writer,
    ):
        conns = {}
        for conn in reader.connections:
            conns[conn.id] = writer.add_connection(
                mapping.get(conn.topic, conn.topic), conn.msgtype, typestore=reader.typestore
            )
        for conn, stamp, raw in reader.messages():
            writer.write(conns[conn.id], stamp, raw)
    return dst
