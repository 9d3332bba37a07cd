"""Augmentation keeps labels right: translation keeps y, the mirror negates it, gains bounded."""

from __future__ import annotations

import pytest
import torch

from models import AugmentConfig, Augmenter, Preprocessing, TrainingError


def _spot(r: int = 32, x: int = 20, y: int = 10) -> torch.Tensor:
    img = torch.zeros(1, 3, r, r)
    img[0, :, y, x] = 1.0
    return img


def _centroid(img: torch.Tensor) -> tuple[float, float]:
    w = img[0].sum(0)
    ys, xs = torch.meshgrid(torch.arange(w.shape[0]), torch.arange(w.shape[1]), indexing="ij")
    return float((w * xs).sum() / w.sum()), float((w * ys).sum() / w.sum())


def test_mirror_flips_the_image_and_negates_y() -> None:
    aug = Augmenter(AugmentConfig(mirror=True), 0.008, torch.Generator().manual_seed(0))
    images = _spot().repeat(64, 1, 1, 1)
    labels = torch.linspace(-0.1, 0.1, 64)
    out, y = aug(images, labels)
    flipped = y != labels
    assert 10 < int(flipped.sum()) < 54  # about half
    assert torch.equal(y[flipped], -labels[flipped])
    for k in range(64):
        cx, cy = _centroid(out[k : k + 1])
        assert cy == pytest.approx(10)
        assert cx == pytest.approx(31 - 20 if flipped[k] else 20)


def test_translation_moves_the_whole_crop_and_keeps_y() -> None:
    side, r = 0.008, 32
    cfg = AugmentConfig(translate=0.00075)
    aug = Augmenter(cfg, side, torch.Generator().manual_seed(1))
    images = _spot(r, 16, 16).repeat(200, 1, 1, 1)
    labels = torch.full((200,), 0.03)
    out, y = aug(images, labels)
    assert torch.equal(y, labels)
    limit = Preprocessing(r, 2, side).metres_to_pixels(cfg.translate)  # 3 px
    shifts = torch.tensor([_centroid(out[k : k + 1]) for k in range(200)]) - 16.0
    assert float(shifts.abs().max()) <= limit + 0.01
    assert float(shifts.abs().max()) > 0.7 * limit  # the range is used
    assert abs(float(shifts.mean())) < 0.5  # no drift


def test_colour_gains_are_per_channel_and_bounded() -> None:
    aug = Augmenter(AugmentConfig(colour_gain=0.2), 0.008, torch.Generator().manual_seed(2))
    images = torch.full((50, 3, 8, 8), 0.5)
    out, _ = aug(images, torch.zeros(50))
    gains = out[:, :, 0, 0] / 0.5
    assert float(gains.min()) >= 0.8 - 1e-6 and float(gains.max()) <= 1.2 + 1e-6
    assert float(gains.std()) > 0.05
    assert torch.equal(out, out[:, :, :1, :1].expand_as(out))  # uniform per channel


def test_bad_settings_are_refused() -> None:
    with pytest.raises(TrainingError, match="translate"):
        AugmentConfig(translate=-1.0)
    with pytest.raises(TrainingError, match="colour_gain"):
        AugmentConfig(colour_gain=1.5)
    assert not AugmentConfig().enabled
    with pytest.raises(TrainingError, match="crop side"):
        Augmenter(AugmentConfig(), 0.0, torch.Generator())


def test_preprocessing_round_trip() -> None:
    pre = Preprocessing(64, 2, 0.008)
    assert Preprocessing.from_dict(pre.to_dict()) == pre
    assert pre.metres_to_pixels(0.004) == pytest.approx(32.0)
    from models import ModelsError

    with pytest.raises(ModelsError, match="malformed preprocessing"):
        Preprocessing.from_dict({"resolution": 64})
