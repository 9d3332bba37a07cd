"""The metadata of a pose dataset (``info.json`` with ``"task": "pose"``).

A pose dataset (Bateux et al. Sec. IV) holds views synthesised from one reference image
``I0``, each labelled with the pose ``c0Tc`` of its (virtual) camera in the reference
camera ``c0``: the label is ``(c0tc, θu)`` (metres, radians; :mod:`vsdata.pose`).  What
all views share: the reference camera's calibration (``I0``'s size and ``K0``; its pose
in the world at ``r0``), the board plane ``nᵀ X0 = d`` in ``c0``, the views' side ``r``
(their intrinsics ``K0`` rescaled to ``r``), and the draws the poses came from.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from vsdata._info import FORMAT_NAME, FORMAT_VERSION, check_version
from vsdata.camera import Camera
from vsdata.errors import CalibrationError, DatasetError, PoseError, SchemaError
from vsdata.pose import check_plane, rescale_intrinsics
from vsdata.types import FloatArray

TASK = "pose"
LABEL_DEFINITION = (
    "label = (c0tc, thetau) of c0Tc, the view's camera c in the reference camera c0"
    " (ViSP naming: X_c0 = c0Rc X_c + c0tc); metres and radians; thetau the angle-axis of c0Rc"
)


def pose_schemas(r: int) -> dict[str, dict[str, Any]]:
    """Shapes and dtypes of a shard's arrays (``n`` views)."""
    return {
        "images": {"dtype": "uint8", "shape": ["n", r, r, 3], "layout": "RGB"},
        "labels": {"dtype": "float32", "shape": ["n", 6], "unit": "m (c0tc), rad (thetau)"},
        "poses": {"dtype": "float64", "shape": ["n", 4, 4], "unit": "c0Tc, metres"},
        "draw": {"dtype": "uint8", "shape": ["n"], "unit": "index into info.draws"},
    }


@dataclass(frozen=True, eq=False)
class PoseInfo:
    """What every view of a pose dataset shares; validated on construction."""

    component: str
    camera: Camera  # the reference camera c0: I0's size, K0, world-from-camera at r0
    n: FloatArray  # board plane normal in c0 (unit, away from the camera)
    d: float  # board plane distance in c0, metres
    resolution: int  # r: views are r x r
    source: str
    draws: tuple[dict[str, Any], ...]  # [{"name", "count", "sigma": [6]}] in view order
    card_fingerprint: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.component, str) or not self.component.strip():
            raise SchemaError(
                f"info.component: expected a non-empty string, got {self.component!r}"
            )
        if not isinstance(self.camera, Camera):
            raise SchemaError("info.camera: expected a vsdata.camera.Camera")
        if self.camera.width != self.camera.height:
            raise SchemaError(
                f"info.camera: the reference image must be square, got"
                f" {self.camera.width}x{self.camera.height}"
            )
        n, d = check_plane(self.n, self.d)
        object.__setattr__(self, "n", n)
        object.__setattr__(self, "d", d)
        r = self.resolution
        if (
            isinstance(r, bool)
            or not isinstance(r, int | np.integer)
            or not 8 <= r <= self.camera.width
        ):
            raise SchemaError(
                f"info.resolution: expected an integer in [8, {self.camera.width}], got {r!r}"
            )
        object.__setattr__(self, "resolution", int(r))
        draws = tuple(dict(x) for x in self.draws)
        for k, draw in enumerate(draws):
            sigma = draw.get("sigma")
            if (
                not isinstance(draw.get("name"), str)
                or not isinstance(draw.get("count"), int)
                or not isinstance(sigma, list | tuple)
                or len(sigma) != 6
            ):
                raise SchemaError(f"info.draws[{k}]: expected name, count and 6 sigmas")
        object.__setattr__(self, "draws", draws)
        try:
            json.dumps(self.extra, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise SchemaError(f"info.extra: not JSON-serialisable: {exc}") from None

    @property
    def K0(self) -> FloatArray:
        """Intrinsics of the reference image."""
        return self.camera.K

    @property
    def K_view(self) -> FloatArray:
        """Intrinsics of the ``r x r`` views."""
        return rescale_intrinsics(self.camera.K, self.resolution / self.camera.width)

    @property
    def n_views(self) -> int:
        """Views the draws hold."""
        return sum(int(d["count"]) for d in self.draws)

    def to_dict(self) -> dict[str, Any]:
        """The JSON form stored in ``info.json``."""
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "task": TASK,
            "component": self.component,
            "source": self.source,
            "card_fingerprint": self.card_fingerprint,
            "camera": self.camera.to_dict(),
            "plane": {"n": self.n.tolist(), "d": self.d, "frame": "c0"},
            "resolution": self.resolution,
            "K_view": self.K_view.tolist(),
            "draws": [dict(d) for d in self.draws],
            "label_definition": LABEL_DEFINITION,
            "arrays": pose_schemas(self.resolution),
            "extra": self.extra,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "info.json") -> PoseInfo:
        """Inverse of :meth:`to_dict`."""
        if not isinstance(data, dict) or data.get("format") != FORMAT_NAME:
            raise DatasetError(f"{where}: not a {FORMAT_NAME} info")
        check_version(str(data.get("version")), where)
        if data.get("task") != TASK:
            raise DatasetError(f"{where}: task is {data.get('task', 'in-plane')!r}, not {TASK!r}")
        try:
            plane = data["plane"]
            return cls(
                component=data["component"],
                camera=Camera.from_dict(data["camera"]),
                n=np.asarray(plane["n"], dtype=np.float64),
                d=float(plane["d"]),
                resolution=data["resolution"],
                source=data["source"],
                draws=tuple(data["draws"]),
                card_fingerprint=data.get("card_fingerprint"),
                extra=data.get("extra", {}),
            )
        except KeyError as exc:
            raise DatasetError(f"{where}: missing field {exc.args[0]!r}") from None
        except (CalibrationError, SchemaError, PoseError) as exc:
            raise DatasetError(f"{where}: {exc}") from None
        except (TypeError, ValueError) as exc:
            raise DatasetError(f"{where}: malformed: {exc}") from None


def reference_camera(
    K: ArrayLike, width: int, height: int, rotation: ArrayLike, position: ArrayLike
) -> Camera:
    """The reference camera ``c0`` from ``K`` and its world pose."""
    k = np.asarray(K, dtype=np.float64)
    rot, pos = np.asarray(rotation, dtype=np.float64), np.asarray(position, dtype=np.float64)
    return Camera("c0", width, height, k[0, 0], k[1, 1], k[0, 2], k[1, 2], rot, pos)
