"""Building and parsing the standard messages of a pegvs bag, for ROS 1 and ROS 2 alike.

:class:`Codec` hides the differences between the two typestores: ROS 1
headers carry ``seq`` where ROS 2's have none, ROS 1 ``CameraInfo`` spells its
matrices ``D K R P`` where ROS 2 writes ``d k r p``, and ROS 1 has no
``tf2_msgs/msg/TFMessage`` in rosbags's Noetic store (it is registered here from
its standard definition).  The parsing functions read either spelling.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from plant.errors import BagError
from vsdata.camera import Camera
from vsdata.types import FloatArray

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POINT_STAMPED = "geometry_msgs/msg/PointStamped"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
STRING = "std_msgs/msg/String"

PNG_FORMAT = "rgb8; png compressed bgr8"
"""``CompressedImage.format`` as ``image_transport``'s png plugin writes it for an rgb8 image."""

RAW_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
COMPRESSED_KINDS = ("png", "jpeg", "jpg")

_TF_MESSAGE_MSG = "geometry_msgs/TransformStamped[] transforms\n"


def quaternion_from_matrix(rotation: ArrayLike) -> FloatArray:
    """The unit quaternion ``(x, y, z, w)`` of a rotation matrix (Shepperd's method, w >= 0)."""
    m = np.asarray(rotation, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    quat = np.asarray(q, dtype=np.float64)
    quat /= np.linalg.norm(quat)
    out: FloatArray = quat if quat[3] >= 0 else -quat
    return out


def matrix_from_quaternion(quat: ArrayLike) -> FloatArray:
    """The rotation matrix of a quaternion ``(x, y, z, w)`` (normalised first)."""
    q = np.asarray(quat, dtype=np.float64)
    norm = float(np.linalg.norm(q))
    if not np.isfinite(norm) or norm < 1e-9:
        raise BagError(f"transform has a degenerate quaternion {q.tolist()}")
    x, y, z, w = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def stamp_of(header: Any) -> int:
    """Nanoseconds of a message header's stamp."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def header_stamp_from_raw(raw: bytes | memoryview, ros1: bool) -> int:
    """The header stamp (ns) of a serialised message whose first field is a ``Header``.

    Reads only the first bytes, so the images' stamps come without decoding their pixels.
    """
    if ros1:  # uint32 seq, uint32 sec, uint32 nsec, little-endian
        sec, nsec = struct.unpack_from("<II", raw, 4)
    else:  # CDR: 4-byte encapsulation header (byte 1: 1 = little-endian), int32 sec, uint32 nsec
        order = "<" if raw[1] == 1 else ">"
        sec, nsec = struct.unpack_from(order + "iI", raw, 4)
    return int(sec) * 1_000_000_000 + int(nsec)


class Codec:
    """Message construction and serialisation for one ROS version (``ros1=True``: Noetic)."""

    def __init__(self, ros1: bool) -> None:
        self.ros1 = ros1
        self.typestore = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        if TF_MESSAGE not in self.typestore.fielddefs:
            self.typestore.register(get_types_from_msg(_TF_MESSAGE_MSG, TF_MESSAGE))
        self._types = self.typestore.types
        self._seq: dict[str, int] = {}

    def serialize(self, message: object, msgtype: str) -> bytes | memoryview:
        """The message in the bag's wire format (ROS 1 or CDR)."""
        if self.ros1:
            return self.typestore.serialize_ros1(message, msgtype)
        return self.typestore.serialize_cdr(message, msgtype)

    def _header(self, stamp: int, frame: str, kind: str = "") -> Any:
        time = self._types["builtin_interfaces/msg/Time"](
            sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000
        )
        if self.ros1:  # ROS 1 numbers each publisher's messages: one per (type, frame id)
            key = f"{kind}:{frame}"
            seq = self._seq.get(key, 0)
            self._seq[key] = seq + 1
            return self._types["std_msgs/msg/Header"](seq=seq, stamp=time, frame_id=frame)
        return self._types["std_msgs/msg/Header"](stamp=time, frame_id=frame)

    def _vector(self, kind: str, v: ArrayLike) -> Any:
        x, y, z = (float(c) for c in np.asarray(v, dtype=np.float64))
        return self._types[kind](x=x, y=y, z=z)

    def image(self, stamp: int, frame: str, rgb: NDArray[np.uint8]) -> Any:
        """A raw ``rgb8`` ``Image``."""
        h, w = rgb.shape[:2]
        return self._types[IMAGE](
            header=self._header(stamp, frame, IMAGE),
            height=h,
            width=w,
            encoding="rgb8",
            is_bigendian=0,
            step=3 * w,
            data=np.ascontiguousarray(rgb, dtype=np.uint8).reshape(-1),
        )

    def compressed_image(self, stamp: int, frame: str, rgb: NDArray[np.uint8]) -> Any:
        """A lossless PNG ``CompressedImage`` (``image_transport`` png convention)."""
        ok, buf = cv2.imencode(
            ".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 1]
        )
        if not ok:
            raise BagError("PNG encoding of an image failed")
        return self._types[COMPRESSED_IMAGE](
            header=self._header(stamp, frame, COMPRESSED_IMAGE),
            format=PNG_FORMAT,
            data=buf.reshape(-1),
        )

    def camera_info(self, stamp: int, frame: str, camera: Camera) -> Any:
        """``CameraInfo`` of a distortion-free pinhole (``K``, ``R = I``, ``P = [K | 0]``)."""
        k = camera.K.reshape(-1)
        p = np.hstack([camera.K, np.zeros((3, 1))]).reshape(-1)
        roi = self._types["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        mats = {"d": np.zeros(5), "k": k, "r": np.eye(3).reshape(-1), "p": p}
        if self.ros1:
            mats = {key.upper(): value for key, value in mats.items()}
        return self._types[CAMERA_INFO](
            header=self._header(stamp, frame, CAMERA_INFO),
            height=camera.height,
            width=camera.width,
            distortion_model="plumb_bob",
            binning_x=0,
            binning_y=0,
            roi=roi,
            **mats,
        )

    def transforms(self, stamp: int, parent: str, children: Sequence[tuple[str, Camera]]) -> Any:
        """A ``TFMessage`` with ``parent -> child`` for each ``(child frame, camera)``."""
        return self.tf_message(
            stamp, parent, [(child, c.rotation, c.position) for child, c in children]
        )

    def tf_message(
        self, stamp: int, parent: str, children: Sequence[tuple[str, ArrayLike, ArrayLike]]
    ) -> Any:
        """A ``TFMessage`` with ``parent -> child`` for each ``(child frame, rotation,
        translation)`` (the child's axes and origin in the parent's frame)."""
        out = []
        for child, rotation, translation in children:
            qx, qy, qz, qw = quaternion_from_matrix(rotation)
            transform = self._types["geometry_msgs/msg/Transform"](
                translation=self._vector("geometry_msgs/msg/Vector3", translation),
                rotation=self._types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
            )
            out.append(
                self._types["geometry_msgs/msg/TransformStamped"](
                    header=self._header(stamp, parent, TF_MESSAGE),
                    child_frame_id=child,
                    transform=transform,
                )
            )
        return self._types[TF_MESSAGE](transforms=out)

    def pose(
        self,
        stamp: int,
        frame: str,
        position: ArrayLike,
        publisher: str = "",
        orientation: ArrayLike | None = None,
    ) -> Any:
        """A ``PoseStamped`` at ``position`` turned by ``orientation`` (a unit quaternion
        ``(x, y, z, w)``, written as given; default the identity).

        ``publisher`` tells apart two pose streams in one frame (ROS 1 ``seq``).
        """
        qx, qy, qz, qw = (
            (0.0, 0.0, 0.0, 1.0)
            if orientation is None
            else (float(v) for v in np.asarray(orientation, dtype=np.float64).reshape(4))
        )
        pose = self._types["geometry_msgs/msg/Pose"](
            position=self._vector("geometry_msgs/msg/Point", position),
            orientation=self._types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        )
        return self._types[POSE_STAMPED](
            header=self._header(stamp, frame, POSE_STAMPED + publisher), pose=pose
        )

    def point(self, stamp: int, frame: str, position: ArrayLike) -> Any:
        """A ``PointStamped``."""
        return self._types[POINT_STAMPED](
            header=self._header(stamp, frame, POINT_STAMPED),
            point=self._vector("geometry_msgs/msg/Point", position),
        )

    def wrench(self, stamp: int, frame: str, force: ArrayLike) -> Any:
        """A ``WrenchStamped`` with force ``force`` (N) and zero torque."""
        wrench = self._types["geometry_msgs/msg/Wrench"](
            force=self._vector("geometry_msgs/msg/Vector3", force),
            torque=self._vector("geometry_msgs/msg/Vector3", np.zeros(3)),
        )
        return self._types[WRENCH_STAMPED](
            header=self._header(stamp, frame, WRENCH_STAMPED), wrench=wrench
        )

    def string(self, text: str) -> Any:
        """A ``std_msgs/msg/String``."""
        return self._types[STRING](data=text)


# --- parsing (either ROS version) -------------------------------------------------


def _field(msg: Any, name: str) -> Any:
    """ROS 2 lower-case field of CameraInfo, or the ROS 1 upper-case one."""
    return getattr(msg, name) if hasattr(msg, name) else getattr(msg, name.upper())


def camera_from_info(
    name: str, info: Any, rotation: FloatArray, position: FloatArray, where: str
) -> Camera:
    """A :class:`Camera` from a ``CameraInfo`` and the extrinsics of its optical frame.

    Distortion must be zero (images rectified): the crops are pinhole warps.
    """
    k = np.asarray(_field(info, "k"), dtype=np.float64).reshape(3, 3)
    d = np.asarray(_field(info, "d"), dtype=np.float64)
    if d.size and np.any(d != 0):
        raise BagError(
            f"{where}: camera {name!r} has non-zero distortion {d.tolist()}; "
            "pegvs needs rectified images (e.g. image_proc's image_rect) with D = 0"
        )
    if k[0, 1] != 0 or np.any(k[2] != (0, 0, 1)):
        raise BagError(f"{where}: camera {name!r} has a skewed or malformed K {k.tolist()}")
    try:
        return Camera(
            name=name,
            width=int(info.width),
            height=int(info.height),
            fx=float(k[0, 0]),
            fy=float(k[1, 1]),
            cx=float(k[0, 2]),
            cy=float(k[1, 2]),
            rotation=rotation,
            position=position,
        )
    except Exception as exc:  # CalibrationError: zero focal length, bad size
        raise BagError(f"{where}: camera {name!r}: {exc}") from None


def decode_image(msg: Any, msgtype: str, where: str) -> NDArray[np.uint8]:
    """The RGB pixels ``uint8 [H, W, 3]`` of an ``Image`` or ``CompressedImage``.

    Raw encodings: rgb8, bgr8, rgba8, bgra8, mono8; compressed: png, jpeg.
    Anything else raises :class:`BagError` naming the encoding and ``where``.
    """
    if msgtype == COMPRESSED_IMAGE:
        fmt = str(msg.format).lower()
        if not any(kind in fmt for kind in COMPRESSED_KINDS):
            raise BagError(
                f"{where}: unknown compressed image format {msg.format!r}; "
                f"pegvs reads {', '.join(COMPRESSED_KINDS)}"
            )
        bgr = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise BagError(f"{where}: compressed image ({msg.format!r}) does not decode")
        return np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    if msgtype != IMAGE:
        raise BagError(f"{where}: message type {msgtype} is not an image")
    encoding = str(msg.encoding)
    if encoding not in RAW_ENCODINGS:
        raise BagError(
            f"{where}: unknown image encoding {encoding!r}; pegvs reads {', '.join(RAW_ENCODINGS)}"
        )
    channels = 1 if encoding == "mono8" else (4 if encoding.endswith("a8") else 3)
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if step < w * channels or data.size != h * step:
        raise BagError(
            f"{where}: {encoding} image of {w}x{h} has step {step} and {data.size} bytes; "
            "the message is truncated or malformed"
        )
    pixels = data.reshape(h, step)[:, : w * channels].reshape(h, w, channels)
    if encoding == "rgb8":
        return np.ascontiguousarray(pixels)
    conversion = {
        "bgr8": cv2.COLOR_BGR2RGB,
        "rgba8": cv2.COLOR_RGBA2RGB,
        "bgra8": cv2.COLOR_BGRA2RGB,
        "mono8": cv2.COLOR_GRAY2RGB,
    }[encoding]
    return np.ascontiguousarray(cv2.cvtColor(pixels, conversion))


def vector_of(v: Any) -> FloatArray:
    """``[x, y, z]`` of a ``Point`` or ``Vector3``."""
    return np.array([v.x, v.y, v.z], dtype=np.float64)


def transform_of(msg: Any) -> tuple[FloatArray, FloatArray]:
    """``(rotation parent-from-child, translation)`` of a ``TransformStamped``."""
    r = msg.transform.rotation
    return matrix_from_quaternion([r.x, r.y, r.z, r.w]), vector_of(msg.transform.translation)
