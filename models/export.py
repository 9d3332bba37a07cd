"""Exported inference forms of a regressor: ONNX (the deployed form) and TorchScript.

Both take the deployment input ``uint8 [B, cams, r, r, 3]`` and return
``y float32 [B, cams]``; normalisation is inside the graph, so neither needs
the zoo's code to run.

ONNX is what the registry deploys and :class:`OnnxModel` runs it under ONNX
Runtime: on this CPU, one servo iteration of the compact model (2 crops of
64 px, one thread) takes a median of 0.26 ms there against 0.85 ms for
TorchScript, 1.1 ms eager and 1.4 ms for a ``torch.export`` program; and
``torch.jit`` is deprecated in torch 2.13.  The graph is made by torch's
``torch.export``-based exporter (``dynamo=True``; it needs ``onnxscript``): the
TorchScript-based one is deprecated too.  It takes 1-5 s per model, once per
publish.

TorchScript stays an export format for users who ask for it (frozen: weights
inlined, BatchNorm folded where possible).
"""

from __future__ import annotations

import contextlib
import copy
import io
import logging
import os
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from models.errors import ExportError
from vsdata import write_atomic

FORMATS = ("torchscript", "onnx")


def _example(n_cameras: int, resolution: int, batch: int = 1) -> torch.Tensor:
    return torch.zeros((batch, n_cameras, resolution, resolution, 3), dtype=torch.uint8)


def to_torchscript(module: torch.nn.Module) -> torch.jit.ScriptModule:
    """A frozen TorchScript copy of ``module`` (eval mode)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        try:
            scripted = torch.jit.script(copy.deepcopy(module).eval())
            frozen: torch.jit.ScriptModule = torch.jit.freeze(scripted)
        except Exception as exc:  # scripting errors come in many types
            raise ExportError(f"cannot script the model: {exc}") from None
    return frozen


def torchscript_bytes(module: torch.nn.Module) -> bytes:
    """The serialised frozen TorchScript form of ``module``."""
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.save(to_torchscript(module), buffer)
    return buffer.getvalue()


def load_torchscript(data: bytes) -> torch.jit.ScriptModule:
    """A TorchScript module from its serialised bytes (checked by the caller)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        try:
            module: torch.jit.ScriptModule = torch.jit.load(io.BytesIO(data), map_location="cpu")
        except Exception as exc:
            raise ExportError(f"not a loadable TorchScript file: {exc}") from None
    return module.eval()


@contextlib.contextmanager
def _quiet_exporter() -> Iterator[None]:
    """Silence the exporter's log lines and warnings (e.g. "torchvision is not installed")."""
    logger = logging.getLogger("torch.onnx")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.setLevel(level)


def onnx_bytes(
    module: torch.nn.Module,
    n_cameras: int,
    resolution: int,
    *,
    sample_shape: tuple[int, ...] | None = None,
    names: tuple[str, str] = ("crops", "y"),
    example_batch: int = 1,
) -> bytes:
    """The ONNX form of ``module`` (dynamic batch axis, input ``crops``, output ``y``).

    ``sample_shape`` (one sample's input shape; default ``(cams, r, r, 3)``) and ``names``
    (input, output) serve other deployment forms, e.g. the pose model's ``images``
    ``[B, r, r, 3]`` -> ``pose``, which traces with an ``example_batch`` of 2 (torch.export
    would specialise its batch axis to an example of 1)."""
    for package in ("onnx", "onnxscript"):
        try:
            __import__(package)
        except ImportError:
            raise ExportError(
                f"ONNX export needs the {package!r} package: pip install {package}"
            ) from None
    model = copy.deepcopy(module).eval()
    shape = sample_shape or (n_cameras, resolution, resolution, 3)
    example = (torch.zeros((example_batch, *shape), dtype=torch.uint8),)
    with _quiet_exporter():
        try:
            program = torch.onnx.export(
                model,
                example,
                dynamo=True,
                input_names=[names[0]],
                output_names=[names[1]],
                dynamic_shapes={names[0]: {0: torch.export.Dim("batch")}},
                verbose=False,
            )
        except Exception as exc:  # the exporter raises many types
            raise ExportError(f"ONNX export failed: {str(exc).splitlines()[0]}") from None
    if program is None:
        raise ExportError("the ONNX exporter returned nothing")
    return bytes(program.model_proto.SerializeToString())


def _onnxruntime() -> Any:
    try:
        import onnxruntime
    except ImportError:
        raise ExportError(
            "the deployed (ONNX) form needs onnxruntime: pip install onnxruntime"
        ) from None
    return onnxruntime


class OnnxModel:
    """An ONNX form under ONNX Runtime: ``uint8 [B, cams, r, r, 3]`` -> ``y float32 [B, cams]``.

    ``threads`` of a call is ONNX Runtime's intra-op thread count (inter-op: 1,
    sequential execution); None leaves both to ONNX Runtime.  Unlike torch's
    setting it belongs to the session, not the process: one session per count,
    made on first use.  The session of ``threads`` given here is made now, so a
    file ONNX Runtime cannot load fails at load, not in the first servo iteration.
    ``input_name`` is the graph's input (``images`` for a pose model).
    """

    def __init__(self, data: bytes, threads: int | None = 1, input_name: str = "crops") -> None:
        self.data = data
        self.input_name = input_name
        self._sessions: dict[int | None, Any] = {}
        self.session(threads)

    def session(self, threads: int | None) -> Any:
        """The ``onnxruntime.InferenceSession`` that runs with ``threads`` intra-op threads."""
        if threads not in self._sessions:
            ort = _onnxruntime()
            options = ort.SessionOptions()
            if threads is not None:
                options.intra_op_num_threads = int(threads)
                options.inter_op_num_threads = 1
                options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
            try:
                session = ort.InferenceSession(
                    self.data, options, providers=["CPUExecutionProvider"]
                )
            except Exception as exc:  # onnxruntime raises its own, unexported types
                raise ExportError(f"not a loadable ONNX model: {exc}") from None
            names = [i.name for i in session.get_inputs()]
            if names != [self.input_name]:
                raise ExportError(f"the ONNX model takes {names}, expected [{self.input_name!r}]")
            self._sessions[threads] = session
        return self._sessions[threads]

    def __call__(self, crops: NDArray[np.uint8], threads: int | None = 1) -> NDArray[np.float32]:
        """``y`` of a batch of crops (C-contiguous uint8)."""
        (y,) = self.session(threads).run(None, {self.input_name: crops})
        out: NDArray[np.float32] = np.asarray(y, dtype=np.float32)
        return out


def check_equal(
    module: torch.nn.Module,
    form: OnnxModel | torch.jit.ScriptModule,
    n_cameras: int,
    resolution: int,
    what: str,
    *,
    sample_shape: tuple[int, ...] | None = None,
) -> None:
    """Refuse an exported form whose ``y`` differs from the eager model's (batches of 1 and 3);
    ``sample_shape`` as in :func:`onnx_bytes`."""
    gen = torch.Generator().manual_seed(0)
    shape = sample_shape or (n_cameras, resolution, resolution, 3)
    for batch in (1, 3):
        crops = torch.randint(0, 256, (batch, *shape), generator=gen)
        crops = crops.to(torch.uint8)
        with torch.inference_mode():
            expected = module(crops)
            if isinstance(form, OnnxModel):
                got = torch.from_numpy(form(crops.numpy()))
            else:
                got = form(crops)
        if got.shape != expected.shape:
            raise ExportError(
                f"the {what} form gives y of shape {list(got.shape)},"
                f" the eager model {list(expected.shape)}"
            )
        if not torch.allclose(expected, got, atol=1e-5, rtol=1e-4):
            err = float((expected - got).abs().max())
            raise ExportError(f"the {what} form differs from the eager model by {err:.3g}")


def write_export(data: bytes, out: str | os.PathLike[str]) -> Path:
    """Write exported bytes to ``out`` atomically (:func:`vsdata.write_atomic`)."""
    path = Path(out)
    if path.is_dir():
        raise ExportError(f"{path}: is a directory; give a file name")
    if not path.parent.is_dir():
        raise ExportError(f"{path.parent}: no such directory")
    try:
        write_atomic(path, data)
    except OSError as exc:
        raise ExportError(f"{path}: cannot write: {exc.strerror}") from None
    return path
