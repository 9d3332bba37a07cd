"""The topic layout and frame ids of a pegvs bag, and the TOML map a real cell uses to rename them.

Topics (``<cam>`` is a camera name, e.g. ``cam0``; their order is fixed by the
``session`` event, or by the ``[cameras]`` table of a topic map):

- ``/pegvs/<cam>/image_raw`` — ``sensor_msgs/msg/Image``, ``rgb8``; frame ``<cam>_optical_frame``.
  Or ``/pegvs/<cam>/image_raw/compressed`` — ``sensor_msgs/msg/CompressedImage``,
  ``format = "rgb8; png compressed bgr8"`` (lossless); one of the two per camera.
- ``/pegvs/<cam>/camera_info`` — ``sensor_msgs/msg/CameraInfo`` with every image (same stamp);
  frame ``<cam>_optical_frame``.
- ``/tf_static`` — ``tf2_msgs/msg/TFMessage``: ``world -> <cam>_optical_frame``.
- ``/pegvs/tcp/pose`` — ``geometry_msgs/msg/PoseStamped``, frame ``world``: the measured TCP.
- ``/pegvs/tcp/target`` — ``geometry_msgs/msg/PoseStamped``, frame ``world``: the commanded TCP.
- ``/pegvs/tcp/wrench`` — ``geometry_msgs/msg/WrenchStamped``, frame ``world``.
- ``/pegvs/hole`` — ``geometry_msgs/msg/PointStamped``, frame ``world``: the nominal hole ``h``.
- ``/pegvs/events`` — ``std_msgs/msg/String``, one JSON object each (:mod:`plant.bags._events`).
- ``/pegvs/eye/image_raw`` (or ``.../compressed``) and ``/pegvs/eye/camera_info`` — the
  eye-in-hand camera of a PBVS recording (:mod:`plant.bags.pbvs`), frame ``eye_optical_frame``,
  whose ``/tf_static`` parent is ``tcp`` (the hand-eye transform); the TCP pose then carries
  the TCP's rotation.

Frames: ``world`` is the cell frame (z up, the board in the x-y plane, so
``l = (0, 0, -1)`` for a flat board).  ``<cam>_optical_frame`` has the OpenCV
axes (x right, y down, z forward), so the ``/tf_static`` transform
``world -> <cam>_optical_frame`` *is* the calibration of :class:`vsdata.camera.Camera`
(rotation = world-from-camera, translation = camera centre).  The extrinsics
and ``CameraInfo`` are the *nominal* calibration, the one the servo uses; a
chain of static transforms from ``world`` to the optical frame is composed.

Each camera publishes either raw or compressed images, one of the two.
``/pegvs/tcp/wrench`` carries the force the environment exerts on the part in
``world``; ``force along l = -(wrench.force . l)`` (positive when pressing).
The events are documented in :mod:`plant.bags._events`.  Stamps are
nanoseconds of the cell's clock; the bag's receive time equals the stamp.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from plant.errors import BagError
from vsdata._units import LENGTH, TIME, UnitError, parse_quantity

WORLD_FRAME = "world"
TCP_FRAME = "tcp"

EVENTS_TOPIC = "/pegvs/events"
TCP_POSE_TOPIC = "/pegvs/tcp/pose"
TCP_TARGET_TOPIC = "/pegvs/tcp/target"
WRENCH_TOPIC = "/pegvs/tcp/wrench"
HOLE_TOPIC = "/pegvs/hole"
TF_STATIC_TOPIC = "/tf_static"
EYE = "eye"
"""The eye-in-hand camera's name: topics ``/pegvs/eye/image_raw`` and ``/pegvs/eye/camera_info``,
frame ``eye_optical_frame`` (a child of ``tcp`` on ``/tf_static``)."""

DEFAULT_TOLERANCE = 0.005
"""Largest gap (s) between an image's stamp and the TCP pose paired with it."""


def image_topic(camera: str, compressed: bool = False) -> str:
    """The image topic of camera ``camera`` (raw ``Image`` or ``CompressedImage``)."""
    base = f"/pegvs/{camera}/image_raw"
    return base + "/compressed" if compressed else base


def camera_info_topic(camera: str) -> str:
    """The ``CameraInfo`` topic of camera ``camera``."""
    return f"/pegvs/{camera}/camera_info"


def optical_frame(camera: str) -> str:
    """The optical frame id of camera ``camera``."""
    return f"{camera}_optical_frame"


@dataclass(frozen=True)
class CameraTopics:
    """Where one camera's images and calibration are found in a bag."""

    name: str
    image: str | None = None  # None: /pegvs/<cam>/image_raw or .../compressed, whichever exists
    camera_info: str | None = None
    frame: str | None = None  # None: CameraInfo.header.frame_id

    def image_candidates(self) -> tuple[str, ...]:
        """Topics to look for the camera's images on, in order."""
        if self.image is not None:
            return (self.image,)
        return (image_topic(self.name), image_topic(self.name, compressed=True))

    def info_topic(self) -> str:
        """The ``CameraInfo`` topic."""
        return self.camera_info if self.camera_info is not None else camera_info_topic(self.name)


@dataclass(frozen=True)
class TopicMap:
    """The topic names a bag uses for pegvs's layout; the default is the layout itself."""

    events: str = EVENTS_TOPIC
    tcp_pose: str = TCP_POSE_TOPIC
    wrench: str = WRENCH_TOPIC
    hole: str = HOLE_TOPIC
    tf_static: str = TF_STATIC_TOPIC
    tcp_target: str = TCP_TARGET_TOPIC
    world_frame: str = WORLD_FRAME
    cameras: tuple[CameraTopics, ...] = field(default_factory=tuple)  # () = from the bag
    tolerance: float = DEFAULT_TOLERANCE
    hole_value: tuple[float, float, float] | None = None  # nominal h if the bag has no hole topic
    l_value: tuple[float, float, float] | None = None  # l if the bag has no session event
    source: str = "default layout"

    def camera(self, name: str) -> CameraTopics:
        """The topics of camera ``name`` (a mapped one, or the default layout)."""
        for cam in self.cameras:
            if cam.name == name:
                return cam
        return CameraTopics(name)


_TOPIC_KEYS = ("events", "tcp_pose", "wrench", "hole", "tf_static", "tcp_target")
_CAMERA_KEYS = ("image", "camera_info", "frame")


def _string(where: str, value: Any) -> str:
    if not isinstance(value, str) or not value.strip():
        raise BagError(f"{where}: expected a non-empty string, got {value!r}")
    return value


def _triple(where: str, value: Any, lengths: bool) -> tuple[float, float, float]:
    """Three lengths with units (``["12 mm", "0 mm", "1.6 mm"]``) or three plain numbers."""
    if not isinstance(value, list) or len(value) != 3:
        raise BagError(f"{where}: expected a list of 3 {'lengths' if lengths else 'numbers'}")
    out = []
    for item in value:
        if lengths:
            try:
                out.append(parse_quantity(item, LENGTH))
            except UnitError as exc:
                raise BagError(f"{where}: {exc}") from None
        elif isinstance(item, int | float) and not isinstance(item, bool):
            out.append(float(item))
        else:
            raise BagError(f"{where}: expected a number, got {item!r}")
    return (out[0], out[1], out[2])


def _check_keys(where: str, table: Any, allowed: tuple[str, ...]) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise BagError(f"{where}: expected a table")
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise BagError(f"{where}: unknown key(s) {', '.join(unknown)}; known: {', '.join(allowed)}")
    return table


def parse_topic_map(data: dict[str, Any], where: str) -> TopicMap:
    """A :class:`TopicMap` from parsed TOML ``data``; each problem names ``where`` and the key."""
    _check_keys(where, data, ("topics", "cameras", "frames", "pairing", "cell"))
    kwargs: dict[str, Any] = {"source": where}
    topics = _check_keys(f"{where}: [topics]", data.get("topics", {}), _TOPIC_KEYS)
    for key, value in topics.items():
        kwargs[key] = _string(f"{where}: topics.{key}", value)
    frames = _check_keys(f"{where}: [frames]", data.get("frames", {}), ("world",))
    if "world" in frames:
        kwargs["world_frame"] = _string(f"{where}: frames.world", frames["world"])
    pairing = _check_keys(f"{where}: [pairing]", data.get("pairing", {}), ("tolerance",))
    if "tolerance" in pairing:
        try:
            tolerance = parse_quantity(pairing["tolerance"], TIME)
        except UnitError as exc:
            raise BagError(f"{where}: pairing.tolerance: {exc}") from None
        if not tolerance > 0:
            raise BagError(f"{where}: pairing.tolerance: must be positive")
        kwargs["tolerance"] = tolerance
    cell = _check_keys(f"{where}: [cell]", data.get("cell", {}), ("hole", "l"))
    if "hole" in cell:
        kwargs["hole_value"] = _triple(f"{where}: cell.hole", cell["hole"], lengths=True)
    if "l" in cell:
        kwargs["l_value"] = _triple(f"{where}: cell.l", cell["l"], lengths=False)
    cameras_table = data.get("cameras", {})
    if not isinstance(cameras_table, dict):
        raise BagError(f"{where}: [cameras]: expected a table of camera tables")
    cameras = []
    for name, table in cameras_table.items():
        entry = _check_keys(f"{where}: [cameras.{name}]", table, _CAMERA_KEYS)
        cameras.append(
            CameraTopics(
                name=str(name),
                **{k: _string(f"{where}: cameras.{name}.{k}", v) for k, v in entry.items()},
            )
        )
    kwargs["cameras"] = tuple(cameras)
    return TopicMap(**kwargs)


def load_topic_map(path: str | Path | None) -> TopicMap:
    """Read a topic-map TOML file (``None``: the default layout); see ``plant/bags/TOPICS.md``."""
    if path is None:
        return TopicMap()
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise BagError(f"topic map {p}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise BagError(f"topic map {p}: cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise BagError(f"topic map {p}: not valid TOML: {exc}") from None
    return parse_topic_map(data, f"topic map {p}")
