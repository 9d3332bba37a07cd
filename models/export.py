"""Exported inference forms of a regressor: TorchScript and ONNX.

Both take the deployment input ``uint8 [B, cams, r, r, 3]`` and return
``y float32 [B, cams]``; normalisation is inside the graph, so neither needs
the zoo's code to run.  TorchScript is frozen (weights inlined, BatchNorm
folded where possible).  ONNX uses torch's TorchScript-based exporter, which
needs the ``onnx`` package (a dependency of pegvs); with torch 2.13 the newer
``dynamo`` exporter would also need ``onnxscript`` and takes ~10x longer, so it
is only the fallback.
"""

from __future__ import annotations

import copy
import io
import os
import warnings
from pathlib import Path

import torch

from models.architectures import DeployModule
from models.errors import ExportError

FORMATS = ("torchscript", "onnx")


def _example(n_cameras: int, resolution: int, batch: int = 1) -> torch.Tensor:
    return torch.zeros((batch, n_cameras, resolution, resolution, 3), dtype=torch.uint8)


def to_torchscript(module: DeployModule) -> torch.jit.ScriptModule:
    """A frozen TorchScript copy of ``module`` (eval mode)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        try:
            scripted = torch.jit.script(copy.deepcopy(module).eval())
            frozen: torch.jit.ScriptModule = torch.jit.freeze(scripted)
        except Exception as exc:  # scripting errors come in many types
            raise ExportError(f"cannot script the model: {exc}") from None
    return frozen


def torchscript_bytes(module: DeployModule) -> bytes:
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


def onnx_bytes(module: DeployModule, n_cameras: int, resolution: int) -> bytes:
    """The ONNX form of ``module`` (opset 17, dynamic batch axis), serialised."""
    try:
        import onnx  # noqa: F401 - torch.onnx.export needs it
    except ImportError:
        raise ExportError("ONNX export needs the 'onnx' package: pip install onnx") from None
    model = copy.deepcopy(module).eval()
    example = (_example(n_cameras, resolution),)
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            torch.onnx.export(
                model,
                example,
                buffer,  # type: ignore[arg-type]  # a file-like object is accepted
                dynamo=False,
                opset_version=17,
                input_names=["crops"],
                output_names=["y"],
                dynamic_axes={"crops": {0: "batch"}, "y": {0: "batch"}},
            )
        except Exception as legacy_exc:
            try:
                program = torch.onnx.export(
                    model,
                    example,
                    dynamo=True,
                    input_names=["crops"],
                    output_names=["y"],
                    dynamic_shapes={"crops": {0: torch.export.Dim("batch")}},
                    verbose=False,
                )
                if program is None:
                    raise ExportError("the dynamo ONNX exporter returned nothing") from None
                return bytes(program.model_proto.SerializeToString())
            except ExportError:
                raise
            except Exception:
                raise ExportError(f"ONNX export failed: {legacy_exc}") from None
    return buffer.getvalue()


def write_export(data: bytes, out: str | os.PathLike[str]) -> Path:
    """Write exported bytes to ``out`` atomically (temp file + ``os.replace``)."""
    path = Path(out)
    if path.is_dir():
        raise ExportError(f"{path}: is a directory; give a file name")
    if not path.parent.is_dir():
        raise ExportError(f"{path.parent}: no such directory")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ExportError(f"{path}: cannot write: {exc.strerror}") from None
    return path
