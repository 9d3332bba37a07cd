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
``keypoints`` = K > 0 adds K learned keypoints by a spatial soft-argmax (Levine et al.,
"End-to-end training of deep visuomotor policies", 2016): the last block keeps stride 1,
a 1x1 conv makes K maps, and each map's softmax gives the expected image position
``(x, y)`` in ``[-1, 1]``, a continuous function of where the features lie, finer than a
cell of the map.  The 2K coordinates join the pooled features: a pose regressor's
translation is a shift of the view, which the pooled features see only coarsely.
"""

from __future__ import annotations

import torch
from torch import nn

DEFAULT_WIDTHS = (32, 48, 64, 96, 160)


class SpatialSoftArgmax(nn.Module):
    """``[N, K, H, W]`` maps -> ``[N, 2K]``: per map the softmax-weighted mean ``x`` (K values,
    then) ``y``, in ``[-1, 1]`` across the map; the softmax's temperature is learned."""

    def __init__(self) -> None:
        super().__init__()
        self.log_temperature = nn.Parameter(torch.zeros(1))

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        """The expected position of every map."""
        n, k, h, w = maps.shape
        weights = torch.softmax(maps.flatten(2) / self.log_temperature.exp(), dim=-1)
        weights = weights.view(n, k, h, w)
        xs = torch.arange(w, dtype=maps.dtype, device=maps.device) * (2.0 / max(w - 1, 1)) - 1.0
        ys = torch.arange(h, dtype=maps.dtype, device=maps.device) * (2.0 / max(h - 1, 1)) - 1.0
        x = (weights.sum(2) * xs).sum(-1)
        y = (weights.sum(3) * ys).sum(-1)
        return torch.cat([x, y], dim=1)


class CompactCNN(nn.Module):
    """``len(widths)`` blocks of stride-2 conv3x3 + BatchNorm + ReLU, then global average pool
    (``grid``: a ``grid x grid`` pool; ``keypoints``: and soft-argmax keypoints)."""

    def __init__(
        self, widths: tuple[int, ...] = DEFAULT_WIDTHS, grid: int = 1, keypoints: int = 0
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        inp = 3
        for i, width in enumerate(widths):
            stride = 1 if keypoints and i == len(widths) - 1 else 2
            layers += [
                nn.Conv2d(inp, width, kernel_size=3, stride=stride, padding=1, bias=False),
                nn.BatchNorm2d(width),
                nn.ReLU(inplace=True),
            ]
            inp = width
        self.features = nn.Sequential(*layers)
        self.pool = nn.AdaptiveAvgPool2d((grid, grid))
        self.keypoints = (
            nn.Sequential(nn.Conv2d(inp, keypoints, kernel_size=1), SpatialSoftArgmax())
            if keypoints
            else None
        )
        self.out_features = inp * grid * grid + 2 * keypoints
        for m in self.modules():
            if isinstance(m, nn.Conv2d) and m.kernel_size != (1, 1):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Pooled features ``[N, out_features]`` of normalised images ``[N, 3, r, r]``."""
        maps = self.features(x)
        pooled = torch.flatten(self.pool(maps), 1)
        if self.keypoints is None:
            return pooled
        return torch.cat([pooled, self.keypoints(maps)], dim=1)
