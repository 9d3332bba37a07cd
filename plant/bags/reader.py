"""Reading a pegvs bag back: insertions, successes, sampled poses, calibration and images.

:func:`read_bag` makes one pass over everything but the pixels (events, TCP
poses, ``CameraInfo``, ``/tf_static``, and the stamps of the images read from
their first bytes) and reassembles the insertions: the success of each, its
samples (the window between ``sample_start`` and ``sample_end``), the last
image of every camera in that window and the TCP pose nearest that image
(within the topic map's tolerance).  Everything a dataset needs is checked
there, so a missing topic, a sample without images, an image without a
matching pose or an unknown encoding is found before anything is written.
:func:`iter_sample_images` then makes a second pass that decodes only the
chosen images.  Every problem is a :class:`~plant.errors.BagError` naming what
is missing and where.
"""

from __future__ import annotations

import sqlite3
import struct
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray
from rosbags.highlevel import AnyReader

from plant.bags import _events as ev
from plant.bags import _messages as m
from plant.bags._topics import TopicMap, optical_frame
from plant.errors import BagError
from vsdata.camera import Camera
from vsdata.types import FloatArray

T = TypeVar("T")
K = TypeVar("K")

NS = 1_000_000_000


def seconds(stamp: int) -> str:
    """A stamp (ns) as seconds for messages."""
    return f"{stamp / NS:.6f} s"


@dataclass(frozen=True)
class LoggedSample:
    """One sampled pose after a success: its TCP position and the image chosen from each camera."""

    index: int
    window: tuple[int, int]  # ns, sample_start .. sample_end
    tcp: FloatArray  # measured TCP paired with the first camera's image
    pose_stamp: int
    image_refs: tuple[tuple[int, int], ...]  # per camera: (message ordinal on its topic, stamp)


@dataclass(frozen=True)
class LoggedInsertion:
    """One insertion as the events tell it."""

    insertion_id: str
    start: int
    end: int
    succeeded: bool
    attempts: int
    success_stamp: int | None
    success_tcp: FloatArray | None
    samples: tuple[LoggedSample, ...]
    extras: dict[str, NDArray[Any]]
    source: dict[str, Any]
    events: tuple[ev.Event, ...]


@dataclass(frozen=True)
class CameraStream:
    """Where one camera's images are, and their stamps (in topic order)."""

    name: str
    topic: str
    msgtype: str
    info_topic: str
    frame: str
    stamps: NDArray[np.int64]


@dataclass(frozen=True)
class BagLog:
    """Everything in a bag except the pixels, checked and reassembled (see :func:`read_bag`)."""

    path: Path
    storage: str
    topic_map: TopicMap
    session: dict[str, Any]
    cameras: tuple[Camera, ...]  # nominal calibration from CameraInfo + /tf_static
    streams: tuple[CameraStream, ...]
    hole: FloatArray | None
    pose_stamps: NDArray[np.int64]
    poses: FloatArray
    insertions: tuple[LoggedInsertion, ...]
    topics: dict[str, str] = field(default_factory=dict)  # topic -> msgtype

    @property
    def successful(self) -> tuple[LoggedInsertion, ...]:
        """The insertions that succeeded, in bag order."""
        return tuple(i for i in self.insertions if i.succeeded)

    @property
    def num_samples(self) -> int:
        """Samples of all successful insertions."""
        return sum(len(i.samples) for i in self.successful)

    def pose_near(self, stamp: int) -> tuple[FloatArray, int]:
        """The logged TCP position nearest ``stamp`` and its stamp."""
        k = _nearest(self.pose_stamps, stamp)
        return self.poses[k], int(self.pose_stamps[k])


# --- opening ------------------------------------------------------------------


def storage_of(path: Path) -> str:
    """``ros1``, ``ros2-mcap`` or ``ros2-sqlite3`` (from the path; not validated)."""
    if path.suffix == ".bag":
        return "ros1"
    if path.suffix == ".mcap" or (path.is_dir() and any(path.glob("*.mcap"))):
        return "ros2-mcap"
    return "ros2-sqlite3"


_READ_ERRORS: tuple[type[BaseException], ...] = (
    struct.error,
    sqlite3.Error,
    IndexError,
    ValueError,
    KeyError,
    UnicodeDecodeError,
    AssertionError,
    EOFError,
    OSError,
)


def _is_rosbags_error(exc: BaseException) -> bool:
    return type(exc).__module__.startswith("rosbags")


@contextmanager
def open_bag(path: str | Path) -> Iterator[AnyReader]:
    """An open ``AnyReader``; unreadable, truncated or corrupted bags raise :class:`BagError`."""
    p = Path(path)
    if not p.exists():
        raise BagError(f"bag {p}: no such file or directory")
    if p.is_dir() and not (p / "metadata.yaml").exists():
        raise BagError(f"bag {p}: a ROS 2 bag directory needs metadata.yaml, which is missing")
    try:
        reader = AnyReader([p])
        reader.open()
    except BagError:
        raise
    except Exception as exc:
        if isinstance(exc, _READ_ERRORS) or _is_rosbags_error(exc):
            raise BagError(f"bag {p} cannot be opened (truncated or corrupted?): {exc}") from None
        raise
    try:
        yield reader
    except BagError:
        raise
    except Exception as exc:
        if isinstance(exc, _READ_ERRORS) or _is_rosbags_error(exc):
            raise BagError(f"bag {p} is corrupted: reading it failed: {exc!r}") from None
        raise
    finally:
        with suppress(Exception):  # closing a broken reader must not mask the error
            reader.close()


def _nearest(stamps: NDArray[np.int64], stamp: int) -> int:
    """Index of the stamp nearest ``stamp`` in sorted ``stamps`` (non-empty)."""
    k = int(np.searchsorted(stamps, stamp))
    if k == 0:
        return 0
    if k == len(stamps):
        return len(stamps) - 1
    return k if stamps[k] - stamp < stamp - stamps[k - 1] else k - 1


def _deserialize(reader: AnyReader, raw: bytes, conn: Any, stamp: int) -> Any:
    try:
        return reader.deserialize(raw, conn.msgtype)
    except Exception as exc:  # rosbags raises several types for garbage bytes
        raise BagError(
            f"{conn.topic} at {seconds(stamp)}: message does not decode (corrupted bag?): {exc!r}"
        ) from None


def _messages(reader: AnyReader, topic: str, parse: Callable[[Any, int], T]) -> list[T]:
    conns = [c for c in reader.connections if c.topic == topic]
    out = []
    for conn, stamp, raw in reader.messages(connections=conns):
        out.append(parse(_deserialize(reader, raw, conn, stamp), stamp))
    return out


# --- the first pass ---------------------------------------------------------------


def _require(topics: dict[str, str], topic: str, types: tuple[str, ...], what: str, p: Path) -> str:
    if topic not in topics:
        have = ", ".join(sorted(topics)) or "none"
        raise BagError(f"bag {p} has no topic {topic} ({what}); its topics: {have}")
    if topics[topic] not in types:
        raise BagError(
            f"bag {p}: topic {topic} ({what}) has type {topics[topic]}, "
            f"expected {' or '.join(types)}"
        )
    return topics[topic]


def _camera_names(
    topic_map: TopicMap, session: dict[str, Any], topics: dict[str, str]
) -> list[str]:
    if topic_map.cameras:
        return [c.name for c in topic_map.cameras]
    names = session.get("cameras")
    if isinstance(names, list) and names and all(isinstance(n, str) for n in names):
        return list(names)
    found = sorted(
        t.split("/")[2]
        for t, kind in topics.items()
        if kind == m.CAMERA_INFO and t.startswith("/pegvs/") and t.count("/") == 3
    )
    return found


def _world_from(
    frame: str, edges: dict[str, tuple[str, FloatArray, FloatArray]], world: str, where: str
) -> tuple[FloatArray, FloatArray]:
    rotation, translation = np.eye(3), np.zeros(3)
    seen = {frame}
    current = frame
    while current != world:
        if current not in edges:
            raise BagError(
                f"{where}: no transform from {world!r} to {frame!r} (chain stops at {current!r})"
            )
        parent, r, t = edges[current]
        rotation, translation = r @ rotation, r @ translation + t
        if parent in seen:
            raise BagError(f"{where}: transforms to {frame!r} form a loop")
        seen.add(parent)
        current = parent
    return rotation, translation


def _float_list(where: str, value: Any, n: int) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64) if isinstance(value, list) else None
    if arr is None or arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise BagError(f"{where}: expected {n} finite numbers, got {value!r}")
    return arr


def _assemble_insertion(
    iid: str,
    events: list[ev.Event],
    streams: tuple[CameraStream, ...],
    pose_stamps: NDArray[np.int64],
    poses: FloatArray,
    tolerance: int,
    topic_map: TopicMap,
    p: Path,
) -> LoggedInsertion:
    where = f"bag {p}: insertion {iid!r}"
    tol_ms = f"{tolerance / 1e6:g} ms"
    successes = [e for e in events if e.kind == ev.SUCCESS]
    if len(successes) > 1:
        raise BagError(f"{where} has {len(successes)} success events")
    success = successes[0] if successes else None
    failed = any(e.kind == ev.FAILURE for e in events)
    if failed:  # the search gave up, or the sampling after a success did: no samples to use
        success = None
    attempts = sum(1 for e in events if e.kind == ev.ATTEMPT_START)
    source: dict[str, Any] = {}
    for e in events:
        if e.kind == ev.INSERTION_START and isinstance(e.fields.get("source"), dict):
            source = dict(e.fields["source"])
    extras: dict[str, NDArray[Any]] = {}
    success_tcp = None
    if success is not None:
        if isinstance(success.fields.get("attempts"), int):
            attempts = success.fields["attempts"]
        if "tcp" in success.fields:
            success_tcp = _float_list(
                f"{where}: success event field 'tcp'", success.fields["tcp"], 3
            )
        else:
            if pose_stamps.size == 0:
                raise BagError(f"{where}: no TCP pose on {topic_map.tcp_pose} for the success")
            k = _nearest(pose_stamps, success.stamp)
            if abs(int(pose_stamps[k]) - success.stamp) > tolerance:
                raise BagError(
                    f"{where}: the success at {seconds(success.stamp)} has no TCP pose on "
                    f"{topic_map.tcp_pose} within {tol_ms}"
                )
            success_tcp = poses[k].copy()
        raw_extras = success.fields.get("extras", {})
        if isinstance(raw_extras, dict):
            for key, value in raw_extras.items():
                arr = np.asarray(value, dtype=np.float64)
                if not np.all(np.isfinite(arr)):
                    raise BagError(f"{where}: success extras {key!r} is not finite")
                extras[str(key)] = arr
    starts: dict[int, ev.Event] = {}
    windows: list[tuple[int, int, int]] = []
    occlusion: list[Any] = []  # sample_end's covered fractions (recorded in a world of conditions)
    for e in events:
        if failed or e.kind not in (ev.SAMPLE_START, ev.SAMPLE_END):
            continue
        index = e.fields.get("sample")
        if not isinstance(index, int):
            raise BagError(f"{where}: {e.kind} at {seconds(e.stamp)} has no integer 'sample'")
        if e.kind == ev.SAMPLE_START:
            if success is None or e.stamp < success.stamp:
                raise BagError(
                    f"{where}: sample {index} starts at {seconds(e.stamp)} before any success event"
                )
            if index in starts or any(w[0] == index for w in windows):
                raise BagError(f"{where}: sample {index} starts twice")
            starts[index] = e
        else:
            if index not in starts:
                raise BagError(f"{where}: sample_end of sample {index} without its sample_start")
            windows.append((index, starts.pop(index).stamp, e.stamp))
            occlusion.append(e.fields.get("occlusion"))
    if starts:
        missing = ", ".join(str(k) for k in sorted(starts))
        raise BagError(f"{where}: sample(s) {missing} have no sample_end (bag cut short?)")
    samples = []
    for index, t0, t1 in windows:
        refs = []
        for stream in streams:
            lo = int(np.searchsorted(stream.stamps, t0, side="left"))
            hi = int(np.searchsorted(stream.stamps, t1, side="right"))
            if hi <= lo:
                raise BagError(
                    f"{where}: sample {index} ({seconds(t0)} .. {seconds(t1)}) has no image "
                    f"from camera {stream.name!r} on {stream.topic}"
                )
            refs.append((hi - 1, int(stream.stamps[hi - 1])))
        image_stamp = refs[0][1]
        if pose_stamps.size == 0:
            raise BagError(f"{where}: no TCP pose on {topic_map.tcp_pose}")
        k = _nearest(pose_stamps, image_stamp)
        gap = abs(int(pose_stamps[k]) - image_stamp)
        if gap > tolerance:
            raise BagError(
                f"{where}: sample {index}: the image of camera {streams[0].name!r} at "
                f"{seconds(image_stamp)} has no matching TCP pose on {topic_map.tcp_pose} within "
                f"{tol_ms} (nearest is {gap / 1e6:.3f} ms away)"
            )
        samples.append(
            LoggedSample(index, (t0, t1), poses[k].copy(), int(pose_stamps[k]), tuple(refs))
        )
    if samples and all(isinstance(o, list) and len(o) == len(streams) for o in occlusion):
        covered = np.asarray(occlusion, dtype=np.float32)
        if not np.all(np.isfinite(covered)):
            raise BagError(f"{where}: sample_end occlusion is not finite")
        extras["occlusion"] = covered
    return LoggedInsertion(
        insertion_id=iid,
        start=events[0].stamp,
        end=events[-1].stamp,
        succeeded=success is not None,
        attempts=attempts,
        success_stamp=None if success is None else success.stamp,
        success_tcp=success_tcp,
        samples=tuple(samples),
        extras=extras,
        source=source,
        events=tuple(events),
    )


def read_bag(path: str | Path, topic_map: TopicMap | None = None) -> BagLog:
    """Read and check everything but the pixels of a pegvs bag (see the module docstring)."""
    p = Path(path)
    tmap = topic_map if topic_map is not None else TopicMap()
    tolerance = round(tmap.tolerance * NS)
    with open_bag(p) as reader:
        ros1 = not reader.is2
        topics = {name: info.msgtype or "" for name, info in reader.topics.items()}
        _require(topics, tmap.events, (m.STRING,), "insertion events", p)
        _require(topics, tmap.tcp_pose, (m.POSE_STAMPED,), "TCP poses", p)

        def parse_event(msg: Any, stamp: int) -> ev.Event | None:
            return ev.parse_event(
                str(msg.data), stamp, f"bag {p}: {tmap.events} at {seconds(stamp)}"
            )

        events = [e for e in _messages(reader, tmap.events, parse_event) if e is not None]
        sessions = [e for e in events if e.kind == ev.SESSION]
        session = dict(sessions[0].fields) if sessions else {}

        pose_list = _messages(
            reader,
            tmap.tcp_pose,
            lambda msg, _s: (m.stamp_of(msg.header), m.vector_of(msg.pose.position)),
        )
        pose_list.sort(key=lambda x: x[0])
        pose_stamps = np.array([s for s, _ in pose_list], dtype=np.int64)
        poses = np.array([q for _, q in pose_list], dtype=np.float64).reshape(-1, 3)

        names = _camera_names(tmap, session, topics)
        if not names:
            raise BagError(
                f"bag {p} names no cameras: no session event lists them, there is no "
                "/pegvs/<cam>/camera_info topic, and the topic map has no [cameras] table"
            )

        # extrinsics: /tf_static, composed to the world frame
        _require(topics, tmap.tf_static, (m.TF_MESSAGE,), "camera extrinsics", p)
        edges: dict[str, tuple[str, FloatArray, FloatArray]] = {}
        for tf in _messages(reader, tmap.tf_static, lambda msg, _s: msg):
            for t in tf.transforms:
                r, tr = m.transform_of(t)
                edges[str(t.child_frame_id)] = (str(t.header.frame_id), r, tr)

        cameras: list[Camera] = []
        pending: list[tuple[str, str, str, str]] = []
        for name in names:
            cam_topics = tmap.camera(name)
            info_topic = cam_topics.info_topic()
            _require(topics, info_topic, (m.CAMERA_INFO,), f"calibration of camera {name!r}", p)
            infos = _messages(reader, info_topic, lambda msg, _s: msg)
            if not infos:
                raise BagError(f"bag {p}: topic {info_topic} has no CameraInfo message")
            first = infos[0]
            key = (
                int(first.width),
                int(first.height),
                tuple(np.asarray(m._field(first, "k")).tolist()),
            )
            for info in infos[1:]:
                other = (
                    int(info.width),
                    int(info.height),
                    tuple(np.asarray(m._field(info, "k")).tolist()),
                )
                if other != key:
                    raise BagError(
                        f"bag {p}: the calibration on {info_topic} changes at "
                        f"{seconds(m.stamp_of(info.header))}; a dataset has one nominal calibration"
                    )
            frame = cam_topics.frame or str(first.header.frame_id) or optical_frame(name)
            rotation, position = _world_from(
                frame, edges, tmap.world_frame, f"bag {p}: {tmap.tf_static}"
            )
            cameras.append(
                m.camera_from_info(name, first, rotation, position, f"bag {p}: {info_topic}")
            )
            candidates = [t for t in cam_topics.image_candidates() if t in topics]
            if not candidates:
                raise BagError(
                    f"bag {p} has no image topic for camera {name!r} "
                    f"(looked for {' or '.join(cam_topics.image_candidates())})"
                )
            image = candidates[0]
            _require(topics, image, (m.IMAGE, m.COMPRESSED_IMAGE), f"images of camera {name!r}", p)
            pending.append((name, image, topics[image], info_topic))

        # image stamps from the first bytes of each message; the first image fully decoded
        streams = []
        for name, image, msgtype, info_topic in pending:
            conns = [c for c in reader.connections if c.topic == image]
            stamps: list[int] = []
            for conn, stamp, raw in reader.messages(connections=conns):
                if not stamps:
                    msg = _deserialize(reader, raw, conn, stamp)
                    m.decode_image(msg, msgtype, f"bag {p}: {image} at {seconds(stamp)}")
                try:
                    stamps.append(m.header_stamp_from_raw(raw, ros1))
                except (struct.error, IndexError):
                    raise BagError(
                        f"bag {p}: {image} at {seconds(stamp)}: message is truncated"
                    ) from None
            if stamps != sorted(stamps):
                raise BagError(f"bag {p}: image stamps on {image} are not in order")
            frame = tmap.camera(name).frame or optical_frame(name)
            streams.append(
                CameraStream(
                    name, image, msgtype, info_topic, frame, np.array(stamps, dtype=np.int64)
                )
            )

        hole = None
        if tmap.hole in topics:
            _require(topics, tmap.hole, (m.POINT_STAMPED,), "nominal hole", p)
            holes = _messages(reader, tmap.hole, lambda msg, _s: m.vector_of(msg.point))
            if holes:
                hole = holes[0]
                if any(not np.array_equal(h, hole) for h in holes[1:]):
                    raise BagError(
                        f"bag {p}: the nominal hole on {tmap.hole} changes within the bag"
                    )
        if hole is None and tmap.hole_value is not None:
            hole = np.asarray(tmap.hole_value, dtype=np.float64)

    by_insertion: dict[str, list[ev.Event]] = {}
    for e in events:
        if e.insertion is not None:
            by_insertion.setdefault(e.insertion, []).append(e)
    insertions = tuple(
        _assemble_insertion(iid, evs, tuple(streams), pose_stamps, poses, tolerance, tmap, p)
        for iid, evs in by_insertion.items()
    )
    return BagLog(
        path=p,
        storage=storage_of(p),
        topic_map=tmap,
        session=session,
        cameras=tuple(cameras),
        streams=tuple(streams),
        hole=hole,
        pose_stamps=pose_stamps,
        poses=poses,
        insertions=insertions,
        topics=topics,
    )


# --- the second pass --------------------------------------------------------------


def image_near(log: BagLog, camera: int, stamp: int, where: str) -> tuple[int, int]:
    """``(ordinal, stamp)`` of camera ``camera``'s image nearest ``stamp``, within the tolerance."""
    stream = log.streams[camera]
    if stream.stamps.size:
        k = _nearest(stream.stamps, stamp)
        gap = abs(int(stream.stamps[k]) - stamp)
        if gap <= round(log.topic_map.tolerance * NS):
            return k, int(stream.stamps[k])
    raise BagError(
        f"{where}: no image of camera {stream.name!r} on {stream.topic} within "
        f"{log.topic_map.tolerance * 1e3:g} ms of {seconds(stamp)}"
    )


def iter_images(
    log: BagLog, wanted: dict[tuple[int, int], list[K]]
) -> Iterator[tuple[K, int, NDArray[np.uint8]]]:
    """Decode the images ``wanted`` names by ``(camera, ordinal)``; yields ``(key, camera, rgb)``.

    One pass over the image topics in bag order; each wanted image is decoded
    once and yielded for every key that asked for it.
    """
    if not wanted:
        return
    index = {s.topic: c for c, s in enumerate(log.streams)}
    with open_bag(log.path) as reader:
        conns = [c for c in reader.connections if c.topic in index]
        ordinals = dict.fromkeys(index, -1)
        for conn, stamp, raw in reader.messages(connections=conns):
            ordinals[conn.topic] += 1
            c = index[conn.topic]
            keys = wanted.get((c, ordinals[conn.topic]))
            if keys is None:
                continue
            where = f"bag {log.path}: {conn.topic} at {seconds(stamp)}"
            rgb = m.decode_image(
                _deserialize(reader, raw, conn, stamp), log.streams[c].msgtype, where
            )
            cam = log.cameras[c]
            if rgb.shape[:2] != (cam.height, cam.width):
                raise BagError(
                    f"{where}: image is {rgb.shape[1]}x{rgb.shape[0]}, its CameraInfo says "
                    f"{cam.width}x{cam.height}"
                )
            for key in keys:
                yield key, c, rgb


def iter_sample_images(
    log: BagLog, insertions: tuple[LoggedInsertion, ...] | None = None
) -> Iterator[tuple[int, int, int, NDArray[np.uint8]]]:
    """Decode the samples' images: yields ``(insertion index, sample index, camera index, rgb)``.

    Indices refer to ``insertions`` (default: the successful ones) and their
    ``samples``; the images come in bag order.
    """
    chosen = log.successful if insertions is None else insertions
    wanted: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for i, ins in enumerate(chosen):
        for s, sample in enumerate(ins.samples):
            for c, (ordinal, _stamp) in enumerate(sample.image_refs):
                wanted.setdefault((c, ordinal), []).append((i, s))
    for (i, s), c, rgb in iter_images(log, wanted):
        yield i, s, c, rgb
