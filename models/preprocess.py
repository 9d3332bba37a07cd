"""The preprocessing that travels with a model: crop size, camera count and normalisation.

A regressor takes what the cell's crop extraction (:mod:`vsdata.crop`) produces
— ``uint8`` RGB crops ``[B, cams, r, r, 3]`` laid out so ``u`` runs along +x —
and does the rest itself: scaling to ``[0, 1]`` and the per-channel
normalisation are buffers of the network, so the exported form needs nothing
but the crops.  This record says what those crops must look like.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from models.errors import ModelsError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

INPUT_LAYOUT = "uint8 RGB [B, cams, r, r, 3], u along +x (vsdata.crop)"


@dataclass(frozen=True)
class Preprocessing:
    """What a model's input crops must be and how the network normalises them."""

    resolution: int  # r, crop pixels
    n_cameras: int  # cameras per sample (the second input axis)
    crop_side: float  # metres at the hole that the r pixels span
    mean: tuple[float, float, float] = IMAGENET_MEAN
    std: tuple[float, float, float] = IMAGENET_STD
    layout: str = INPUT_LAYOUT

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        out = asdict(self)
        out["mean"] = list(self.mean)
        out["std"] = list(self.std)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Preprocessing:
        """Inverse of :meth:`to_dict`; a malformed record raises :class:`ModelsError`."""
        try:
            mean = tuple(float(v) for v in data["mean"])
            std = tuple(float(v) for v in data["std"])
            if len(mean) != 3 or len(std) != 3:
                raise ValueError("mean and std need 3 entries")
            return cls(
                resolution=int(data["resolution"]),
                n_cameras=int(data["n_cameras"]),
                crop_side=float(data["crop_side"]),
                mean=(mean[0], mean[1], mean[2]),
                std=(std[0], std[1], std[2]),
                layout=str(data.get("layout", INPUT_LAYOUT)),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelsError(f"malformed preprocessing record: {exc!r}") from None

    def metres_to_pixels(self, metres: float) -> float:
        """A length at the hole in crop pixels (used for translation augmentation)."""
        return metres / self.crop_side * self.resolution
