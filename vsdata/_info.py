"""The dataset-level metadata (``info.json``): component, nominal calibration, ``l``, ``h``, crop.

:class:`DatasetInfo` is what every insertion of a dataset shares.  Its derived
geometry (error directions ``U``, crop focal lengths ``f``, depths ``z``) comes
from :func:`vsdata.crop.crop_geometry` with the nominal calibration, so labels
written by the collector and reconstructed by the servo use the same numbers.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vsdata.camera import Camera
from vsdata.crop import CropGeometry, crop_geometry
from vsdata.errors import CalibrationError, DatasetError, SchemaError
from vsdata.labels import error_from_offsets, labels_from_error
from vsdata.types import FloatArray

FORMAT_NAME = "pegvs-dataset"
FORMAT_VERSION = "1.1.0"
"""Semantic version of the on-disk format; readers accept any 1.x.y.  1.1.0 added the pose
task (``"task": "pose"`` in ``info.json`` and the manifest, :mod:`vsdata._pose_store`);
a dataset without ``task`` is an in-plane one, as every 1.0.0 dataset is."""

LABEL_DEFINITION = (
    "y_j = (e . u_j) f_j / (r z_j); u_j = (l x v_j)/|l x v_j|, v_j = h - c_j; "
    "e = -(offset - (offset . l) l), offset = TCP - success TCP (metres, world); "
    "f_j = r z_j / crop_side (crop pixels), z_j = depth of h in camera j"
)


def _vector3(name: str, value: ArrayLike) -> FloatArray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise SchemaError(f"info.{name}: expected 3 numbers, got {value!r}") from None
    if arr.shape != (3,):
        raise SchemaError(f"info.{name}: expected shape (3,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise SchemaError(f"info.{name}: contains NaN or inf")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class DatasetInfo:
    """What all insertions of a dataset share; validated on construction (:class:`SchemaError`)."""

    component: str
    cameras: tuple[Camera, ...]  # NOMINAL calibration (what the cell believes)
    l: FloatArray  # noqa: E741 - insertion direction, unit, world
    h: FloatArray  # approximate (nominal) hole position, world, metres
    resolution: int  # r, crop pixels
    crop_side: float  # metres at the hole
    source: str  # "sim", "bag", "pngdir", ...
    card_fingerprint: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    _geometry: tuple[CropGeometry, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.component, str) or not self.component.strip():
            raise SchemaError(
                f"info.component: expected a non-empty string, got {self.component!r}"
            )
        if not isinstance(self.source, str) or not self.source.strip():
            raise SchemaError(f"info.source: expected a non-empty string, got {self.source!r}")
        cameras = tuple(self.cameras)
        if not cameras or not all(isinstance(c, Camera) for c in cameras):
            raise SchemaError("info.cameras: expected one or more vsdata.camera.Camera")
        names = [c.name for c in cameras]
        if len(set(names)) != len(names):
            raise SchemaError(f"info.cameras: camera names must be unique, got {names}")
        object.__setattr__(self, "cameras", cameras)
        lv = _vector3("l", self.l)
        if abs(float(np.linalg.norm(lv)) - 1.0) > 1e-6:
            raise SchemaError(f"info.l: must be a unit vector, |l| = {np.linalg.norm(lv):.6g}")
        object.__setattr__(self, "l", lv)
        object.__setattr__(self, "h", _vector3("h", self.h))
        if isinstance(self.resolution, bool) or not isinstance(self.resolution, int | np.integer):
            raise SchemaError(f"info.resolution: expected an integer, got {self.resolution!r}")
        if self.resolution < 1:
            raise SchemaError(f"info.resolution: must be positive, got {self.resolution}")
        object.__setattr__(self, "resolution", int(self.resolution))
        side = self.crop_side
        if isinstance(side, bool) or not isinstance(side, int | float | np.floating):
            raise SchemaError(f"info.crop_side: expected metres as a number, got {side!r}")
        if not math.isfinite(side) or side <= 0:
            raise SchemaError(f"info.crop_side: must be positive and finite, got {side!r}")
        object.__setattr__(self, "crop_side", float(side))
        if self.card_fingerprint is not None and not isinstance(self.card_fingerprint, str):
            raise SchemaError("info.card_fingerprint: expected a string or None")
        try:
            json.dumps(self.extra, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise SchemaError(f"info.extra: not JSON-serialisable: {exc}") from None
        try:
            geometry = tuple(
                crop_geometry(c, self.h, self.l, self.crop_side, self.resolution) for c in cameras
            )
        except (CalibrationError, ValueError) as exc:
            raise SchemaError(f"info.cameras: no crop geometry at h: {exc}") from None
        object.__setattr__(self, "_geometry", geometry)

    # --- derived geometry -------------------------------------------------
    @property
    def n_cameras(self) -> int:
        """Number of cameras (the second axis of crops and labels)."""
        return len(self.cameras)

    @property
    def geometry(self) -> tuple[CropGeometry, ...]:
        """Per-camera crop geometry (``u``, ``z``, ``f``, corners) with the nominal calibration."""
        return self._geometry

    @property
    def U(self) -> FloatArray:
        """Error directions ``[n_cams, 3]``, row j is ``u_j``."""
        return np.stack([g.u for g in self._geometry])

    @property
    def f(self) -> FloatArray:
        """Focal lengths in crop pixels ``[n_cams]``."""
        return np.array([g.f for g in self._geometry])

    @property
    def z(self) -> FloatArray:
        """Depths of ``h`` in each camera ``[n_cams]``, metres."""
        return np.array([g.z for g in self._geometry])

    def labels_from_offsets(self, offsets: ArrayLike) -> NDArray[np.float32]:
        """Labels ``y [N, n_cams]`` (float32) of TCP offsets ``[N, 3]`` from the success TCP."""
        e = error_from_offsets(offsets, self.l)
        return labels_from_error(e, self.U, self.f, self.z, self.resolution).astype(np.float32)

    # --- (de)serialisation -------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The JSON form stored in ``info.json`` (derived geometry included for other readers)."""
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "component": self.component,
            "source": self.source,
            "card_fingerprint": self.card_fingerprint,
            "cameras": [c.to_dict() for c in self.cameras],
            "l": self.l.tolist(),
            "h": self.h.tolist(),
            "resolution": self.resolution,
            "crop_side": self.crop_side,
            "label_definition": LABEL_DEFINITION,
            "derived": {
                "U": self.U.tolist(),
                "f": self.f.tolist(),
                "z": self.z.tolist(),
            },
            "arrays": array_schemas(self.n_cameras, self.resolution),
            "extra": self.extra,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "info.json") -> DatasetInfo:
        """Inverse of :meth:`to_dict`; refuses another format or an unsupported major version."""
        if not isinstance(data, dict):
            raise DatasetError(f"{where}: expected a JSON object")
        if data.get("format") != FORMAT_NAME:
            raise DatasetError(
                f"{where}: format is {data.get('format')!r}, expected {FORMAT_NAME!r}"
            )
        check_version(str(data.get("version")), where)
        if data.get("task", "in-plane") != "in-plane":
            raise DatasetError(
                f"{where}: a {data.get('task')!r} dataset, not an in-plane one"
                " (open a pose dataset with vsdata.PoseDataset)"
            )
        try:
            cameras = tuple(Camera.from_dict(c) for c in data["cameras"])
            return cls(
                component=data["component"],
                cameras=cameras,
                l=np.asarray(data["l"], dtype=np.float64),
                h=np.asarray(data["h"], dtype=np.float64),
                resolution=data["resolution"],
                crop_side=data["crop_side"],
                source=data["source"],
                card_fingerprint=data.get("card_fingerprint"),
                extra=data.get("extra", {}),
            )
        except KeyError as exc:
            raise DatasetError(f"{where}: missing field {exc.args[0]!r}") from None
        except (CalibrationError, SchemaError) as exc:
            raise DatasetError(f"{where}: {exc}") from None
        except (TypeError, ValueError) as exc:
            raise DatasetError(f"{where}: malformed: {exc}") from None

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, DatasetInfo):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]


def check_version(version: str, where: str) -> None:
    """Refuse a format version whose major number differs from this reader's."""
    parts = version.split(".")
    if len(parts) != 3 or not all(p.isdigit() for p in parts):
        raise DatasetError(f"{where}: version {version!r} is not a semantic version")
    if parts[0] != FORMAT_VERSION.split(".")[0]:
        raise DatasetError(
            f"{where}: format version {version} is not readable by this reader ({FORMAT_VERSION})"
        )


def array_schemas(n_cams: int, r: int) -> dict[str, dict[str, Any]]:
    """Shapes (``N`` = samples of the insertion) and dtypes of each insertion's arrays."""
    return {
        "crops": {"dtype": "uint8", "shape": ["N", n_cams, r, r, 3], "layout": "RGB, u along +x"},
        "offsets": {"dtype": "float64", "shape": ["N", 3], "unit": "m, TCP - success TCP, world"},
        "labels": {"dtype": "float32", "shape": ["N", n_cams], "unit": "y (see label_definition)"},
        "success_tcp": {"dtype": "float64", "shape": [3], "unit": "m, world"},
    }
