"""The named regressor architectures: a backbone, the paper's MLP head, one ``y`` per crop.

Every architecture maps one camera's crop to its scalar label ``y``; all the
cameras of a sample go through the same network in one batch.  The paper's
regressor (Haugaard et al., Sec. IV) is ``"resnet50"``: a ResNet50 whose last
layer is replaced by an MLP with 128 ReLU units.  ``"compact"`` is the fast
default of the cards; ``"resnet18"`` sits in between.

A model is rebuilt from its JSON config (:func:`model_config` /
:func:`model_from_config`), which the registry stores next to the weights.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch
from torch import nn

from models._compact import DEFAULT_WIDTHS, CompactCNN
from models._resnet import ResNet
from models.errors import ArchitectureError, CheckpointError
from models.preprocess import IMAGENET_MEAN, IMAGENET_STD

HEAD_UNITS = 128
"""Hidden units of the MLP head (the paper's 128, ReLU)."""


@dataclass(frozen=True)
class Architecture:
    """One entry of the architecture registry."""

    name: str
    description: str
    build: Callable[..., nn.Module]  # options -> backbone with an ``out_features`` attribute
    defaults: Mapping[str, Any]
    pretrained_format: str | None  # "torchvision" when an ImageNet checkpoint can be loaded


def _compact(
    widths: list[int] | tuple[int, ...] = DEFAULT_WIDTHS, grid: int = 1, keypoints: int = 0
) -> nn.Module:
    if not widths or not all(isinstance(w, int) and w > 0 for w in widths):
        raise ArchitectureError(f"compact: widths must be positive integers, got {widths!r}")
    if isinstance(grid, bool) or not isinstance(grid, int) or not 1 <= grid <= 8:
        raise ArchitectureError(f"compact: grid must be an integer in [1, 8], got {grid!r}")
    if isinstance(keypoints, bool) or not isinstance(keypoints, int) or not 0 <= keypoints <= 256:
        raise ArchitectureError(
            f"compact: keypoints must be an integer in [0, 256], got {keypoints!r}"
        )
    return CompactCNN(tuple(widths), grid, keypoints)


ARCHITECTURES: dict[str, Architecture] = {
    "compact": Architecture(
        "compact",
        "5 stride-2 conv3x3+BN+ReLU, global average pool (about 0.26 M parameters); CPU default",
        _compact,
        {"widths": list(DEFAULT_WIDTHS), "grid": 1, "keypoints": 0},
        None,
    ),
    "resnet18": Architecture(
        "resnet18",
        "ResNet18 backbone (torchvision key names), MLP head",
        lambda: ResNet(18),
        {},
        "torchvision",
    ),
    "resnet50": Architecture(
        "resnet50",
        "the paper's regressor: ResNet50 backbone (torchvision key names), MLP(128, ReLU) head",
        lambda: ResNet(50),
        {},
        "torchvision",
    ),
}


def architecture_names() -> list[str]:
    """Names of the registered architectures."""
    return sorted(ARCHITECTURES)


def get_architecture(name: str) -> Architecture:
    """The registry entry of ``name``; an unknown name raises :class:`ArchitectureError`."""
    try:
        return ARCHITECTURES[name]
    except KeyError:
        raise ArchitectureError(
            f"unknown architecture {name!r} (known: {', '.join(architecture_names())})"
        ) from None


def _scales(y_scale: float | tuple[float, ...], outputs: int) -> float | list[float]:
    """The label scale as one float (one output) or a list (several)."""
    if isinstance(y_scale, tuple | list):
        return [float(v) for v in y_scale] if outputs != 1 else float(y_scale[0])
    return float(y_scale) if outputs == 1 else [float(y_scale)]


class RegressorNet(nn.Module):
    """Backbone + MLP head: images ``float [N, 3, r, r]`` in ``[0, 1]`` -> ``y [N]``.

    The normalisation (mean, std) and the label scale are buffers, so they are
    saved with the weights and exported with the network.  The head predicts
    ``y / y_scale``, which keeps its outputs near unit size whatever the crop.
    With ``outputs > 1`` (the pose regressor's 6: ``(c0tc, θu)``) it returns
    ``[N, outputs]`` and ``y_scale`` holds one scale per output.
    """

    # Buffers, typed for mypy only: TorchScript cannot resolve postponed class annotations.
    if TYPE_CHECKING:
        mean: torch.Tensor
        std: torch.Tensor
        y_scale: torch.Tensor

    def __init__(
        self,
        backbone: nn.Module,
        features: int,
        mean: tuple[float, float, float] = IMAGENET_MEAN,
        std: tuple[float, float, float] = IMAGENET_STD,
        y_scale: float | tuple[float, ...] = 1.0,
        hidden: int = HEAD_UNITS,
        outputs: int = 1,
    ) -> None:
        super().__init__()
        scale = torch.tensor(_scales(y_scale, outputs), dtype=torch.float32)
        if outputs < 1 or (outputs > 1 and tuple(scale.shape) != (outputs,)):
            raise ArchitectureError(f"{outputs} outputs need as many label scales, got {y_scale!r}")
        self.outputs = outputs
        self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1))
        self.register_buffer("y_scale", scale)
        self.backbone = backbone
        self.head = nn.Sequential(
            nn.Linear(features, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, outputs)
        )

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Labels of a batch of single-camera crops (``[N]``; ``[N, outputs]`` for several)."""
        x = (images - self.mean) / self.std
        out = self.head(self.backbone(x))
        if self.outputs == 1:
            out = out.squeeze(1)
        return out * self.y_scale


class DeployModule(nn.Module):
    """The deployment form: ``uint8 [B, cams, r, r, 3]`` -> ``y [B, cams]`` in one forward pass."""

    def __init__(self, net: RegressorNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, crops: torch.Tensor) -> torch.Tensor:
        """All cameras of all samples as one batch."""
        b, c, h, w, k = crops.shape
        images = crops.reshape(b * c, h, w, k).permute(0, 3, 1, 2).to(torch.float32) / 255.0
        return self.net(images).reshape(b, c)


class PoseDeployModule(nn.Module):
    """The pose regressor's deployment form: the eye-in-hand view ``uint8 [B, r, r, 3]`` ->
    ``(c0tc, θu)`` ``float32 [B, 6]`` (metres, radians) in one forward pass."""

    def __init__(self, net: RegressorNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """The pose of every view's camera in the reference camera."""
        x = images.permute(0, 3, 1, 2).to(torch.float32) / 255.0
        return self.net(x)


def model_config(
    arch: str,
    options: Mapping[str, Any] | None = None,
    *,
    mean: tuple[float, float, float] = IMAGENET_MEAN,
    std: tuple[float, float, float] = IMAGENET_STD,
    y_scale: float | tuple[float, ...] = 1.0,
    outputs: int = 1,
) -> dict[str, Any]:
    """The JSON config from which :func:`model_from_config` rebuilds a model (``outputs``
    and a list ``y_scale`` only where the head has several outputs)."""
    spec = get_architecture(arch)
    merged = dict(spec.defaults)
    unknown = sorted(set(options or {}) - set(spec.defaults))
    if unknown:
        known = ", ".join(sorted(spec.defaults)) or "none"
        raise ArchitectureError(f"{arch}: unknown option {unknown[0]!r} (known: {known})")
    merged.update(options or {})
    config: dict[str, Any] = {
        "arch": arch,
        "options": merged,
        "head_units": HEAD_UNITS,
        "mean": list(mean),
        "std": list(std),
        "y_scale": _scales(y_scale, outputs),
    }
    if outputs != 1:
        config["outputs"] = int(outputs)
    return config


def model_from_config(config: Mapping[str, Any]) -> RegressorNet:
    """A freshly initialised :class:`RegressorNet` from its config (weights not loaded)."""
    try:
        spec = get_architecture(str(config["arch"]))
        backbone = spec.build(**dict(config.get("options", {})))
        mean = tuple(float(v) for v in config["mean"])
        std = tuple(float(v) for v in config["std"])
        outputs = int(config.get("outputs", 1))
        raw_scale = config["y_scale"]
        y_scale: float | tuple[float, ...] = (
            float(raw_scale) if outputs == 1 else tuple(float(v) for v in raw_scale)
        )
        return RegressorNet(
            backbone,
            int(backbone.out_features),  # type: ignore[arg-type]
            mean=(mean[0], mean[1], mean[2]),
            std=(std[0], std[1], std[2]),
            y_scale=y_scale,
            hidden=int(config.get("head_units", HEAD_UNITS)),
            outputs=outputs,
        )
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise ArchitectureError(f"malformed model config: {exc!r}") from None


def build_model(
    arch: str,
    options: Mapping[str, Any] | None = None,
    *,
    y_scale: float | tuple[float, ...] = 1.0,
    pretrained: str | os.PathLike[str] | None = None,
    outputs: int = 1,
) -> tuple[RegressorNet, dict[str, Any]]:
    """A new model of ``arch`` and its config; ``pretrained`` loads a torchvision checkpoint;
    ``outputs`` sizes the head (1: the in-plane ``y``; 6: the pose ``(c0tc, θu)``)."""
    config = model_config(arch, options, y_scale=y_scale, outputs=outputs)
    model = model_from_config(config)
    if pretrained is not None:
        load_torchvision_checkpoint(model, pretrained)
        config["pretrained"] = os.fspath(pretrained)
    return model, config


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def load_torchvision_checkpoint(model: RegressorNet, path: str | os.PathLike[str]) -> list[str]:
    """Load a local torchvision-format ImageNet checkpoint into ``model``'s ResNet backbone.

    Accepts a bare ``state_dict`` (what ``torch.save(resnet.state_dict())``
    writes, e.g. ``resnet50-0676ba61.pth``) or one wrapped as
    ``{"state_dict": ...}`` / ``{"model": ...}``, with or without a
    ``module.`` prefix.  The classifier ``fc.*`` is dropped (the head is new).
    Every backbone tensor must be present with its shape, otherwise
    :class:`CheckpointError`.  Returns the keys that were skipped.  Nothing is
    downloaded.
    """
    if not isinstance(model.backbone, ResNet):
        raise CheckpointError("only ResNet backbones load torchvision checkpoints")
    where = os.fspath(path)
    try:
        raw = torch.load(where, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"{where}: no such checkpoint") from None
    except Exception as exc:  # torch raises many types for a bad file
        raise CheckpointError(
            f"{where}: not a readable torch checkpoint ({exc.__class__.__name__})"
        ) from None
    for wrapper in ("state_dict", "model"):
        if isinstance(raw, dict) and isinstance(raw.get(wrapper), dict):
            raw = raw[wrapper]
    if not isinstance(raw, dict) or not all(isinstance(v, torch.Tensor) for v in raw.values()):
        raise CheckpointError(f"{where}: expected a state_dict of tensors")
    state = {k.removeprefix("module."): v for k, v in raw.items()}
    target = model.backbone.state_dict()
    skipped = sorted(k for k in state if k not in target)
    unexpected = [k for k in skipped if not k.startswith("fc.")]
    missing = sorted(k for k in target if k not in state)
    if missing or unexpected:
        first = f"missing {missing[0]!r}" if missing else f"unexpected {unexpected[0]!r}"
        raise CheckpointError(
            f"{where}: {len(missing)} backbone tensors missing, {len(unexpected)} unexpected"
            f" (first {first}); is it a torchvision checkpoint of the same ResNet depth?"
        )
    for key, tensor in target.items():
        if state[key].shape != tensor.shape:
            raise CheckpointError(
                f"{where}: {key} has shape {tuple(state[key].shape)},"
                f" expected {tuple(tensor.shape)}"
            )
    model.backbone.load_state_dict({k: state[k] for k in target})
    return skipped
