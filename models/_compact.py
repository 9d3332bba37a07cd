"""The compact default backbone: a few strided 3x3 convolutions, fast on a 2-core CPU.

What a probe on this CPU found (DESIGN.md, Model zoo): five stride-2 convs of
about 0.26 M parameters trained from scratch generalise to new insertions with
label-preserving augmentation, and beat a ResNet18 within the same minutes.
Five stride-2 3x3 convs see 63 px, the whole 64 px crop, so the features can
relate the peg's tips to the holes; global average pooling keeps the net
independent of the crop size and consistent with translation augmentation.

``grid`` > 1 average-pools to a ``grid x grid`` map instead and flattens it, so the
features keep where in the image they lie: what a pose regressor needs on a board whose
texture looks alike everywhere, where a shift of the whole view is invisible to a
global pool (:mod:`models.pose`).
"""

from __future__ import annotations

import torch
from torch import nn

DEFAULT_WIDTHS = (32, 48, 64, 96, 160)


class CompactCNN(nn.Module):
    """``len(widths)`` blocks of stride-2 conv3x3 + BatchNorm + ReLU, then global average pool."""

    def __init__(self, widths: tuple[int, ...] = DEFAULT_WIDTHS, grid: int = 1) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        inp = 3
        for width in widths:
            layers += [
                nn.Conv2d(inp, width, kernel_size=3, stride=2, padding=1, bias=False),
                nn.BatchNorm2d(width),
                nn.ReLU(inplace=True),
            ]
            inp = width
        self.features = nn.Sequential(*layers)
        self.pool = nn.AdaptiveAvgPool2d((grid, grid))
        self.out_features = inp * grid * grid
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Pooled features ``[N, out_features]`` of normalised images ``[N, 3, r, r]``."""
        return torch.flatten(self.pool(self.features(x)), 1)
