"""Writing a pegvs bag (the layout of :mod:`plant.bags._topics`) in ROS 2 mcap/sqlite3 or ROS 1.

A :class:`BagWriter` writes into a hidden temporary path next to the target
and moves the finished bag into place on a clean exit, so a failed or
interrupted recording never leaves a half-written bag; it refuses a target
that exists (as rosbags does).  The same calls give the same logical content
in all three formats.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2

from plant.bags import _messages as m
from plant.bags._events import make_event
from plant.bags._topics import (
    EVENTS_TOPIC,
    HOLE_TOPIC,
    TCP_FRAME,
    TCP_POSE_TOPIC,
    TCP_TARGET_TOPIC,
    TF_STATIC_TOPIC,
    WORLD_FRAME,
    WRENCH_TOPIC,
    camera_info_topic,
    image_topic,
    optical_frame,
)
from plant.errors import BagError
from vsdata.camera import Camera

BAG_FORMATS = ("ros2-mcap", "ros2-sqlite3", "ros1")
"""Storage formats :class:`BagWriter` writes (``ros1`` bags are single ``.bag`` files)."""

ROSBAG2_VERSION: Literal[9] = 9
"""rosbag2 metadata version written (rosbags 0.11 needs it stated)."""


def _check_target(path: Path, fmt: str) -> None:
    if fmt not in BAG_FORMATS:
        raise BagError(f"unknown bag format {fmt!r}; choose one of {', '.join(BAG_FORMATS)}")
    if os.path.lexists(path):
        raise BagError(f"{path} exists already; bags are never overwritten")
    if fmt == "ros1" and path.suffix != ".bag":
        raise BagError(f"{path}: a ros1 bag is a file whose name ends in .bag")
    if fmt != "ros1" and path.suffix == ".bag":
        raise BagError(f"{path}: a {fmt} bag is a directory; a name ending in .bag means ros1")
    if not path.parent.is_dir():
        raise BagError(f"{path.parent}: no such directory")


class BagWriter:
    """``with BagWriter(path, "ros2-mcap") as bag: bag.set_cameras(...); bag.write_images(...)``."""

    def __init__(self, path: str | Path, fmt: str, *, compressed_images: bool = False) -> None:
        self.path = Path(path)
        _check_target(self.path, fmt)
        self.format = fmt
        self.compressed_images = compressed_images
        self.codec = m.Codec(ros1=fmt == "ros1")
        self._tmpdir = Path(
            tempfile.mkdtemp(prefix=f".{self.path.name}.partial-", dir=self.path.parent)
        )
        tmp = self._tmpdir / self.path.name
        self._writer: Any
        if fmt == "ros1":
            self._writer = Writer1(tmp)
        else:
            plugin = StoragePlugin.MCAP if fmt == "ros2-mcap" else StoragePlugin.SQLITE3
            self._writer = Writer2(tmp, version=ROSBAG2_VERSION, storage_plugin=plugin)
        self._writer.open()
        self._connections: dict[str, Any] = {}
        self._cameras: tuple[Camera, ...] = ()
        self.images_written = 0
        self.messages_written = 0

    # --- plumbing -------------------------------------------------------------
    def _write(self, topic: str, msgtype: str, stamp: int, message: object) -> None:
        conn = self._connections.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=self.codec.typestore)
            self._connections[topic] = conn
        self._writer.write(conn, int(stamp), self.codec.serialize(message, msgtype))
        self.messages_written += 1

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def close(self) -> Path:
        """Finish the bag and move it into place; returns its path."""
        self._writer.close()
        os.replace(self._tmpdir / self.path.name, self.path)
        shutil.rmtree(self._tmpdir, ignore_errors=True)
        return self.path

    def abort(self) -> None:
        """Discard everything written."""
        with contextlib.suppress(Exception):  # the temporary bag is thrown away regardless
            self._writer.close()
        shutil.rmtree(self._tmpdir, ignore_errors=True)

    # --- content --------------------------------------------------------------
    @property
    def cameras(self) -> tuple[Camera, ...]:
        """The cameras declared with :meth:`set_cameras`."""
        return self._cameras

    def set_cameras(self, stamp: int, cameras: Sequence[Camera]) -> None:
        """Declare the cameras (nominal calibration); publish their extrinsics on ``/tf_static``."""
        self._cameras = tuple(cameras)
        children = [(optical_frame(c.name), c) for c in self._cameras]
        msg = self.codec.transforms(stamp, WORLD_FRAME, children)
        self._write(TF_STATIC_TOPIC, m.TF_MESSAGE, stamp, msg)

    def write_images(self, stamp: int, images: Mapping[str, NDArray[np.uint8]]) -> None:
        """One image per camera taken at ``stamp``, each with its ``CameraInfo``."""
        by_name = {c.name: c for c in self._cameras}
        for name, rgb in images.items():
            if name not in by_name:
                raise BagError(f"image of undeclared camera {name!r}; call set_cameras first")
            frame = optical_frame(name)
            if self.compressed_images:
                msg = self.codec.compressed_image(stamp, frame, rgb)
                self._write(image_topic(name, compressed=True), m.COMPRESSED_IMAGE, stamp, msg)
            else:
                self._write(image_topic(name), m.IMAGE, stamp, self.codec.image(stamp, frame, rgb))
            info = self.codec.camera_info(stamp, frame, by_name[name])
            self._write(camera_info_topic(name), m.CAMERA_INFO, stamp, info)
            self.images_written += 1

    def write_pose(
        self, stamp: int, position: ArrayLike, orientation: ArrayLike | None = None
    ) -> None:
        """The measured TCP pose (world): its position, and its rotation as a unit quaternion
        ``(x, y, z, w)`` (default the identity: a TCP that does not turn)."""
        msg = self.codec.pose(stamp, WORLD_FRAME, position, orientation=orientation)
        self._write(TCP_POSE_TOPIC, m.POSE_STAMPED, stamp, msg)

    def write_target(
        self, stamp: int, position: ArrayLike, orientation: ArrayLike | None = None
    ) -> None:
        """The commanded TCP target (world; ``orientation`` as :meth:`write_pose`)."""
        msg = self.codec.pose(
            stamp, WORLD_FRAME, position, publisher=TCP_TARGET_TOPIC, orientation=orientation
        )
        self._write(TCP_TARGET_TOPIC, m.POSE_STAMPED, stamp, msg)

    def write_hand_eye(self, stamp: int, camera: str, tcp_T_camera: ArrayLike) -> None:
        """``/tf_static``: ``tcp -> <camera>_optical_frame``, a camera on the TCP (the
        hand-eye transform ``tcpTc``, OpenCV axes)."""
        T = np.asarray(tcp_T_camera, dtype=np.float64)
        msg = self.codec.tf_message(
            stamp, TCP_FRAME, [(optical_frame(camera), T[:3, :3], T[:3, 3])]
        )
        self._write(TF_STATIC_TOPIC, m.TF_MESSAGE, stamp, msg)

    def write_camera_image(self, stamp: int, camera: Camera, rgb: NDArray[np.uint8]) -> None:
        """One image of a camera that is not one of :meth:`set_cameras`' (the eye-in-hand
        camera, which moves with the TCP), with its ``CameraInfo`` (``camera``'s
        intrinsics), in frame ``<name>_optical_frame``."""
        name, frame = camera.name, optical_frame(camera.name)
        if self.compressed_images:
            msg = self.codec.compressed_image(stamp, frame, rgb)
            self._write(image_topic(name, compressed=True), m.COMPRESSED_IMAGE, stamp, msg)
        else:
            self._write(image_topic(name), m.IMAGE, stamp, self.codec.image(stamp, frame, rgb))
        info = self.codec.camera_info(stamp, frame, camera)
        self._write(camera_info_topic(name), m.CAMERA_INFO, stamp, info)
        self.images_written += 1

    def write_wrench(self, stamp: int, force_along_l: float, l: ArrayLike) -> None:  # noqa: E741
        """The contact force ``force_along_l`` (N, positive pressing) as world vector ``-f l``."""
        force = -float(force_along_l) * np.asarray(l, dtype=np.float64)
        self._write(
            WRENCH_TOPIC, m.WRENCH_STAMPED, stamp, self.codec.wrench(stamp, WORLD_FRAME, force)
        )

    def write_hole(self, stamp: int, h: ArrayLike) -> None:
        """The nominal hole position ``h`` the cell believes (world)."""
        self._write(HOLE_TOPIC, m.POINT_STAMPED, stamp, self.codec.point(stamp, WORLD_FRAME, h))

    def write_event(
        self, stamp: int, kind: str, insertion: str | None = None, **fields: Any
    ) -> None:
        """One insertion event (see :mod:`plant.bags._events`)."""
        event = make_event(kind, stamp, insertion, **fields)
        self._write(EVENTS_TOPIC, m.STRING, stamp, self.codec.string(event.to_json()))
