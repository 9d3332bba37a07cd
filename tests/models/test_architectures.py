"""Architectures: the name registry, the paper's ResNet50 + MLP head, torchvision checkpoints."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from models import (
    ArchitectureError,
    CheckpointError,
    DeployModule,
    architecture_names,
    build_model,
    count_parameters,
    load_torchvision_checkpoint,
    model_from_config,
)

# Facts of torchvision.models.resnet{18,50}() (1000-class fc included), checked once against
# torchvision 0.29 key for key; the zoo must match them without depending on torchvision.
TORCHVISION_PARAMS = {"resnet18": 11_689_512, "resnet50": 25_557_032}
TORCHVISION_KEYS = {"resnet18": 120, "resnet50": 318}  # state_dict entries without fc.*


def test_registry_names_and_unknown_name() -> None:
    assert {"compact", "resnet18", "resnet50"} <= set(architecture_names())
    with pytest.raises(ArchitectureError, match=r"unknown architecture 'vgg'.*known: compact"):
        build_model("vgg")
    with pytest.raises(ArchitectureError, match="unknown option 'depth'"):
        build_model("compact", {"depth": 3})
    with pytest.raises(ArchitectureError, match="widths must be positive"):
        build_model("compact", {"widths": [8, 0]})


def test_compact_is_small_and_maps_crops_to_one_y_each() -> None:
    net, config = build_model("compact", y_scale=0.05)
    assert 0.15e6 < count_parameters(net) < 0.4e6  # the probe's 0.26 M class
    net.eval()
    y = net(torch.rand(5, 3, 64, 64))
    assert y.shape == (5,)
    # other crop sizes work too (global pooling)
    assert net(torch.rand(2, 3, 48, 48)).shape == (2,)
    assert config["y_scale"] == 0.05 and config["head_units"] == 128


@pytest.mark.parametrize("arch", ["resnet18", "resnet50"])
def test_resnet_matches_torchvision_layout(arch: str) -> None:
    net, _ = build_model(arch)
    state = net.backbone.state_dict()
    assert len(state) == TORCHVISION_KEYS[arch]
    fc_in = 512 if arch == "resnet18" else 2048
    with_fc = count_parameters(net.backbone) + fc_in * 1000 + 1000
    assert with_fc == TORCHVISION_PARAMS[arch]
    for key in ("conv1.weight", "bn1.running_var", "layer1.0.conv1.weight", "layer4.1.bn2.bias"):
        assert key in state
    assert "layer2.0.downsample.0.weight" in state and "layer2.0.downsample.1.running_mean" in state
    if arch == "resnet50":
        assert state["layer1.0.conv3.weight"].shape == (256, 64, 1, 1)
        assert state["layer3.5.conv2.weight"].shape == (256, 256, 3, 3)
    # the paper's head: MLP with 128 ReLU units to one output
    linear = [m for m in net.head if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linear] == [(fc_in, 128), (128, 1)]


def _torchvision_checkpoint(arch: str, path: Path, wrap: str | None = None) -> dict:
    """A checkpoint laid out as torchvision saves it: backbone keys plus a 1000-class fc."""
    source, _ = build_model(arch)
    with torch.no_grad():
        for p in source.backbone.parameters():
            p.normal_(0, 0.05)
        for name, b in source.backbone.named_buffers():
            if name.endswith("running_var"):
                b.uniform_(0.5, 1.5)
            elif name.endswith("running_mean"):
                b.uniform_(-0.1, 0.1)
    state = dict(source.backbone.state_dict())
    fc_in = source.backbone.out_features
    state["fc.weight"] = torch.zeros(1000, fc_in)
    state["fc.bias"] = torch.zeros(1000)
    payload: dict = state
    if wrap == "state_dict":
        payload = {"state_dict": {f"module.{k}": v for k, v in state.items()}, "epoch": 90}
    torch.save(payload, path)
    return state


@pytest.mark.parametrize("wrap", [None, "state_dict"])
def test_loads_a_local_torchvision_checkpoint(tmp_path: Path, wrap: str | None) -> None:
    path = tmp_path / "resnet18-imagenet.pth"
    state = _torchvision_checkpoint("resnet18", path, wrap)
    net, config = build_model("resnet18", pretrained=path)
    assert config["pretrained"] == str(path)
    loaded = net.backbone.state_dict()
    for key in ("conv1.weight", "layer3.1.conv2.weight", "layer4.0.downsample.1.running_var"):
        assert torch.equal(loaded[key], state[key])
    skipped = load_torchvision_checkpoint(net, path)
    assert skipped == ["fc.bias", "fc.weight"]


def test_checkpoint_problems_are_clear(tmp_path: Path) -> None:
    net18, _ = build_model("resnet18")
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_torchvision_checkpoint(net18, tmp_path / "missing.pth")
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable torch checkpoint"):
        load_torchvision_checkpoint(net18, junk)
    r50 = tmp_path / "r50.pth"
    _torchvision_checkpoint("resnet50", r50)
    with pytest.raises(CheckpointError, match="same ResNet depth"):
        load_torchvision_checkpoint(net18, r50)
    r18 = tmp_path / "r18.pth"
    state = _torchvision_checkpoint("resnet18", r18)
    state["conv1.weight"] = torch.zeros(64, 3, 3, 3)
    torch.save(state, r18)
    with pytest.raises(CheckpointError, match=r"conv1.weight has shape \(64, 3, 3, 3\)"):
        load_torchvision_checkpoint(net18, r18)
    compact, _ = build_model("compact")
    with pytest.raises(CheckpointError, match="only ResNet backbones"):
        load_torchvision_checkpoint(compact, r18)


def test_config_round_trip_and_deploy_form() -> None:
    net, config = build_model("compact", {"widths": [8, 16, 16, 32, 32]}, y_scale=0.1)
    net.eval()
    clone = model_from_config(config)
    clone.load_state_dict(net.state_dict())
    clone.eval()
    crops = torch.randint(0, 256, (3, 2, 32, 32, 3), dtype=torch.uint8)
    deploy = DeployModule(net).eval()
    with torch.no_grad():
        y = deploy(crops)
        assert y.shape == (3, 2)
        # one batched pass equals camera by camera
        single = net(crops[1, 0].permute(2, 0, 1)[None].float() / 255.0)
        assert torch.allclose(y[1, 0], single[0], atol=1e-6)
        assert torch.allclose(DeployModule(clone)(crops), y, atol=1e-7)
    with pytest.raises(ArchitectureError, match="malformed model config"):
        model_from_config({"arch": "compact"})
