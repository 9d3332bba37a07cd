"""The deployable regressor: uint8 crops of all cameras -> ``y`` in one batched forward pass.

What the servo loop holds.  ``regressor(crops)`` takes the crops of one
iteration ``[cams, r, r, 3]`` (or a batch ``[B, cams, r, r, 3]``), as
:func:`vsdata.crop.extract_crop` makes them, and returns ``y`` ``[cams]``
(or ``[B, cams]``).  :meth:`Regressor.in_plane_error` goes on to the in-plane
correction ``e`` with the calibration the model was trained with (or one the
caller passes), by least squares over the cameras.

The module is the registry's deployed form — an ONNX model under ONNX Runtime
(:class:`models.export.OnnxModel`) — or a torch module (TorchScript of a version
published before ONNX deployment, or the eager network).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from models.errors import InputError
from models.export import OnnxModel
from models.preprocess import Preprocessing
from vsdata.labels import error_from_labels

INFERENCE_THREADS = 1
"""torch intra-op threads of a forward pass by default.  A servo iteration is one batch of a
few small crops: more threads gain nothing and stall whenever another process holds the
cores — as the trainer beside the servo in ``vsplant configure`` does.  ``bench/inference.py``
on this 2-core machine, compact model, fresh process beside a running ``vszoo train``:
with 1 thread a median of 1.2-1.6 ms (p90 <= 5.8 ms) in every run; with 2 the stall comes
and goes: medians of 5.6, 96, 1.6 and 94 ms in four runs.  Quiet, both take ~1 ms.
The ONNX form runs its session with the same count of intra-op threads (and one
inter-op thread)."""


class Regressor:
    """A loaded model with its preprocessing and metadata (component, version, metrics, ...).

    ``threads`` is the intra-op thread count of a :meth:`predict`: for the ONNX
    form, its ONNX Runtime session's (inter-op: 1); for a torch module, torch's
    (process-wide: switched for the pass and restored after).  None leaves the
    runtime's own setting, e.g. for large offline batches.  ``form`` names what
    runs: ``onnx``, ``torchscript`` or ``eager``.
    """

    def __init__(
        self,
        module: torch.nn.Module | OnnxModel,
        preprocessing: Preprocessing,
        metadata: dict[str, Any],
        *,
        threads: int | None = INFERENCE_THREADS,
        form: str | None = None,
    ) -> None:
        if threads is not None and threads < 1:
            raise InputError(f"threads must be at least 1 (or None), got {threads}")
        self.module = module if isinstance(module, OnnxModel) else module.eval()
        self.form = form or ("onnx" if isinstance(module, OnnxModel) else "eager")
        self.preprocessing = preprocessing
        self.metadata = metadata
        self.threads = threads

    # --- identity and figures -------------------------------------------------
    @property
    def component(self) -> str:
        """The component (card name) the model regresses."""
        return str(self.metadata.get("component", ""))

    @property
    def version(self) -> int | None:
        """Registry version, or None for a model that was never published."""
        v = self.metadata.get("version")
        return int(v) if v is not None else None

    @property
    def ref(self) -> str:
        """``COMPONENT/VERSION`` (or the component alone before publishing)."""
        return f"{self.component}/{self.version}" if self.version is not None else self.component

    @property
    def metrics(self) -> dict[str, Any]:
        """Metrics recorded at training (``test_rmse_mm`` is the deploy-gate figure)."""
        return dict(self.metadata.get("metrics", {}))

    @property
    def n_cameras(self) -> int:
        """Cameras per sample the model expects."""
        return self.preprocessing.n_cameras

    @property
    def resolution(self) -> int:
        """Crop side in pixels the model expects."""
        return self.preprocessing.resolution

    # --- inference --------------------------------------------------------------
    def _check(self, crops: ArrayLike) -> tuple[NDArray[np.uint8], bool]:
        arr = np.asarray(crops)
        if arr.dtype != np.uint8:
            raise InputError(f"crops must be uint8 (as extracted), got {arr.dtype}")
        single = arr.ndim == 4
        if single:
            arr = arr[None]
        p = self.preprocessing
        want = (p.n_cameras, p.resolution, p.resolution, 3)
        if arr.ndim != 5 or arr.shape[1:] != want:
            raise InputError(
                "crops must have shape [cams, r, r, 3] or [B, cams, r, r, 3]"
                f" = [B, {', '.join(map(str, want))}], got {list(np.shape(crops))}"
            )
        if not arr.flags.c_contiguous or not arr.flags.writeable:
            arr = np.array(
                arr, order="C"
            )  # torch wants writable memory (crops may be memory-mapped)
        return arr, single

    def predict(self, crops: ArrayLike) -> NDArray[np.float32]:
        """Labels ``y`` of every camera's crop, all in one forward pass."""
        arr, single = self._check(crops)
        if isinstance(self.module, OnnxModel):
            y_onnx = self.module(arr, self.threads)
            return y_onnx[0] if single else y_onnx
        previous = torch.get_num_threads()
        switch = self.threads is not None and self.threads != previous
        if switch:
            torch.set_num_threads(self.threads)  # type: ignore[arg-type]
        try:
            with torch.inference_mode():
                y = self.module(torch.from_numpy(arr))
        finally:
            if switch:
                torch.set_num_threads(previous)
        out: NDArray[np.float32] = y.numpy().astype(np.float32, copy=False)
        return out[0] if single else out

    __call__ = predict

    def in_plane_error(
        self,
        crops: ArrayLike,
        *,
        U: ArrayLike | None = None,
        f: ArrayLike | None = None,
        z: ArrayLike | None = None,
    ) -> NDArray[np.float64]:
        """The in-plane correction ``e`` ``[3]`` (or ``[B, 3]``, metres) the servo should apply.

        ``U``, ``f``, ``z`` default to the training dataset's nominal geometry.
        """
        geometry = self.metadata.get("geometry", {})
        try:
            U_ = np.asarray(U if U is not None else geometry["U"], dtype=np.float64)
            f_ = np.asarray(f if f is not None else geometry["f"], dtype=np.float64)
            z_ = np.asarray(z if z is not None else geometry["z"], dtype=np.float64)
        except KeyError:
            raise InputError("this model records no camera geometry; pass U, f and z") from None
        if U_.shape != (self.n_cameras, 3) or f_.shape != (self.n_cameras,) or z_.shape != f_.shape:
            raise InputError(
                f"geometry must be U [{self.n_cameras}, 3], f and z [{self.n_cameras}];"
                f" got {U_.shape}, {f_.shape}, {z_.shape}"
            )
        return error_from_labels(self.predict(crops), U_, f_, z_, self.resolution)

    def __repr__(self) -> str:
        m = self.metrics
        figure = "".join(
            f", {name} {m[key]:.3f} mm"
            for name, key in (("val", "val_rmse_mm"), ("test", "test_rmse_mm"))
            if isinstance(m.get(key), float)
        )
        return f"Regressor({self.ref}, {self.metadata.get('arch', '?')}, {self.form}{figure})"


def geometry_record(
    U: ArrayLike,
    f: ArrayLike,
    z: ArrayLike,
    l: ArrayLike,  # noqa: E741
    h: ArrayLike,
) -> dict[str, Any]:
    """The camera geometry a regressor was trained with, JSON-ready."""
    return {
        "U": np.asarray(U, dtype=np.float64).tolist(),
        "f": np.asarray(f, dtype=np.float64).tolist(),
        "z": np.asarray(z, dtype=np.float64).tolist(),
        "l": np.asarray(l, dtype=np.float64).tolist(),
        "h": np.asarray(h, dtype=np.float64).tolist(),
    }
