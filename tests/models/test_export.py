"""Exported forms (ONNX, TorchScript) give the eager model's outputs to 1e-5, at any batch size."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from models import DeployModule, ExportError, OnnxModel, Registry, TrainResult, build_model
from models.export import check_equal, load_torchscript, onnx_bytes, torchscript_bytes, write_export


def _module(arch: str) -> DeployModule:
    net, _ = build_model(arch, y_scale=0.05)
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():  # non-trivial BatchNorm statistics, as after training
        for name, buf in net.named_buffers():
            if name.endswith("running_mean"):
                buf.copy_(torch.rand(buf.shape, generator=gen) * 0.2 - 0.1)
            elif name.endswith("running_var"):
                buf.copy_(torch.rand(buf.shape, generator=gen) + 0.5)
    return DeployModule(net).eval()


def _crops(batch: int, r: int = 64) -> torch.Tensor:
    gen = torch.Generator().manual_seed(batch)
    return torch.randint(0, 256, (batch, 2, r, r, 3), generator=gen).to(torch.uint8)


@pytest.mark.parametrize("arch", ["compact", "resnet18"])
def test_torchscript_equals_eager(arch: str) -> None:
    module = _module(arch)
    scripted = load_torchscript(torchscript_bytes(module))
    for batch in (1, 3):
        x = _crops(batch)
        with torch.inference_mode():
            torch.testing.assert_close(scripted(x), module(x), atol=1e-5, rtol=0)


@pytest.mark.parametrize("arch", ["compact", "resnet18"])
def test_onnx_equals_eager(arch: str) -> None:
    import onnxruntime as ort  # a runtime dependency: the deployed form runs on it

    module = _module(arch)
    data = onnx_bytes(module, n_cameras=2, resolution=64)
    session = ort.InferenceSession(data, providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["crops"]
    deployed = OnnxModel(data)
    for batch in (1, 4):
        x = _crops(batch)
        with torch.inference_mode():
            expected = module(x).numpy()
        (got,) = session.run(None, {"crops": x.numpy()})
        assert got.shape == (batch, 2)
        np.testing.assert_allclose(got, expected, atol=1e-5, rtol=0)
        np.testing.assert_allclose(deployed(x.numpy()), expected, atol=1e-5, rtol=0)


def test_check_equal_refuses_a_form_that_differs() -> None:
    module = _module("compact")
    other = _module("compact")
    with torch.no_grad():  # a changed last bias: every y moves
        list(other.net.parameters())[-1].add_(0.5)
    check_equal(module, OnnxModel(onnx_bytes(module, 2, 32)), 2, 32, "ONNX")
    with pytest.raises(ExportError, match="the ONNX form differs from the eager model by"):
        check_equal(module, OnnxModel(onnx_bytes(other, 2, 32)), 2, 32, "ONNX")
    with pytest.raises(ExportError, match="the TorchScript form differs"):
        check_equal(module, load_torchscript(torchscript_bytes(other)), 2, 32, "TorchScript")
    with pytest.raises(ExportError, match="not a loadable ONNX model"):
        OnnxModel(b"not onnx")


def test_registry_export_both_forms(tmp_path: Path, trained: TrainResult) -> None:
    import onnxruntime as ort

    registry = Registry(tmp_path / "zoo")
    registry.publish(trained)
    regressor = registry.load("LED/1", form="eager")
    x = _crops(2, r=32).numpy()
    # TorchScript on request: made from the weights (new versions store none)
    ts = registry.export("LED@candidate", "torchscript", tmp_path / "led.pt")
    with torch.inference_mode():
        got = load_torchscript(ts.read_bytes())(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(got, regressor(x), atol=1e-5)
    # ONNX: the stored, sha256-checked deployment form itself
    onnx_path = registry.export("LED/1", "onnx", tmp_path / "led.onnx")
    assert onnx_path.read_bytes() == (registry.root / "LED" / "1" / "model.onnx").read_bytes()
    (got_onnx,) = ort.InferenceSession(str(onnx_path)).run(None, {"crops": x})
    np.testing.assert_allclose(got_onnx, regressor(x), atol=1e-5)
    with pytest.raises(ExportError, match="unknown export format 'tflite'"):
        registry.export("LED/1", "tflite", tmp_path / "x")
    with pytest.raises(ExportError, match="no such directory"):
        registry.export("LED/1", "torchscript", tmp_path / "no" / "dir" / "x.pt")
    with pytest.raises(ExportError, match="is a directory"):
        write_export(b"x", tmp_path)
    assert not list(tmp_path.glob(".*.tmp"))
