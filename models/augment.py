"""Label-preserving augmentation of single-camera crops during training.

Each transform keeps the label right (DESIGN.md, Model zoo):

- translation of the whole crop (peg and hole move together, so ``y`` stays):
  what the crop of a hole whose nominal position is off by a little looks like;
- a horizontal mirror with ``y -> -y``: crops are laid out with ``u`` along +x
  (:mod:`vsdata.crop`), so mirroring negates the error along ``u``;
- per-channel colour gains (lighting, exposure, white balance).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
import torch.nn.functional as F

from models.errors import TrainingError


@dataclass(frozen=True)
class AugmentConfig:
    """Augmentation settings; ``translate`` in metres at the hole, as in the card."""

    translate: float = 0.0
    mirror: bool = False
    colour_gain: float = 0.0

    def __post_init__(self) -> None:
        if not (self.translate >= 0.0):
            raise TrainingError(f"augment.translate must be >= 0 m, got {self.translate!r}")
        if not (0.0 <= self.colour_gain < 1.0):
            raise TrainingError(f"augment.colour_gain must lie in [0, 1), got {self.colour_gain!r}")

    @property
    def enabled(self) -> bool:
        """Whether any transform is on."""
        return self.translate > 0 or self.mirror or self.colour_gain > 0

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return asdict(self)


class Augmenter:
    """Applies an :class:`AugmentConfig` to batches ``float [N, 3, r, r]`` in ``[0, 1]``."""

    def __init__(self, config: AugmentConfig, crop_side: float, generator: torch.Generator) -> None:
        if crop_side <= 0:
            raise TrainingError(f"crop side must be positive, got {crop_side!r}")
        self.config = config
        # grid_sample works in normalised coordinates: the crop spans [-1, 1].
        self._shift = 2.0 * config.translate / crop_side
        self._gen = generator

    def _uniform(self, shape: tuple[int, ...], lo: float, hi: float) -> torch.Tensor:
        return lo + (hi - lo) * torch.rand(shape, generator=self._gen)

    def __call__(
        self, images: torch.Tensor, labels: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Augmented copies of ``images`` and their labels."""
        n = images.shape[0]
        cfg = self.config
        if cfg.translate > 0:
            theta = torch.zeros(n, 2, 3)
            theta[:, 0, 0] = 1.0
            theta[:, 1, 1] = 1.0
            theta[:, :, 2] = self._uniform((n, 2), -self._shift, self._shift)
            grid = F.affine_grid(theta, list(images.shape), align_corners=False)
            images = F.grid_sample(
                images, grid, mode="bilinear", padding_mode="border", align_corners=False
            )
        if cfg.mirror:
            flip = torch.rand(n, generator=self._gen) < 0.5
            if bool(flip.any()):
                images = torch.where(flip[:, None, None, None], images.flip(3), images)
                labels = torch.where(flip, -labels, labels)
        if cfg.colour_gain > 0:
            gains = self._uniform((n, 3, 1, 1), 1.0 - cfg.colour_gain, 1.0 + cfg.colour_gain)
            images = (images * gains).clamp_(0.0, 1.0)
        return images, labels
