"""Image perturbations of crops, after Bateux et al. (Sec. IV-B): lighting and occlusions.

These are *perturbations*: transforms of the pixels of crops ``uint8 [..., r, r, 3]``
that training uses as augmentation and offline evaluation uses as a stress test.  (The
plant's disturbances of the scene itself are its *conditions*, :mod:`plant.sim`.)  None
moves the geometry: the hole stays where the crop layout put it, so every label stays
right (a patch covers part of the crop, it does not shift it).

Each has a strength; ``name`` alone takes the default.  In the order a camera sees them
(the order they are applied in, whatever order a spec names them in):

=============  ==========================================================  =======  ========
name           what                                                        default  range
=============  ==========================================================  =======  ========
``intensity``  global affine change ``I' = g I + b``: offset ``b ~ U(-S, S)``  20       (0, 128]
               grey levels, gain ``g ~ U(1 - S/128, 1 + S/128)``
``glow``       local light, a mixture of 2-D Gaussians (Eq. 10-11):         1        (0, 4]
               ``I' = I (a + sum_l A_l exp(-(x-x_l)^2/2sx_l^2 - (y-y_l)^2/2sy_l^2))``,
               1-3 lights per crop, gains ``A_l ~ U(S/2, S)``, spreads
               ``U(0.1, 0.4) r`` per axis, centres anywhere in the crop
``patch``      occlusion by a superpixel: a random SLIC segment of a random   0.1      (0, 0.5]
               photograph, scaled to cover the fraction S of the crop and
               pasted at a random position (turned/flipped at random)
``bars``       occlusion by thin straight objects: one bar (a cable, a pin)    0.1      (0, 0.25]
               or two parallel prongs (a tweezer tip) reaching in from a
               random edge, tilted up to 20 deg, of one drawn colour, shaded
               like a cylinder; together about the fraction S of the crop
``blur``       Gaussian blur, sigma S pixels (``cv2.GaussianBlur``)          1        (0, 8]
``noise``      additive Gaussian noise, sigma S grey levels per pixel and   5        (0, 64]
               channel (windows of a bank of normals: :data:`NOISE_BANK`)
=============  ==========================================================  =======  ========

``bars`` is not the paper's.  Its superpixels are blobs; what made C1's model misjudge a
crop was a thin straight occluder, a tweezer's two prongs beside or over its two leads,
which look like more leads.  Trained with ``bars:0.15`` C1's first model did better on
one collection and worse on another (``results/configure/README.md``, ``c1-bars``), so no
card uses it.

Eq. 10 multiplies the image by the sum of the lights alone, which blacks out whatever
no light reaches; here the sum carries an ambient term ``a ~ U(max(0, 1 - S/2), 1)`` (a
light of infinite spread, the cell's own lighting, dimmed at random as the local lights
take over), so the unlit part of a crop darkens instead of vanishing.

A *spec* is a comma-separated list of *items*; an item is one perturbation or several
joined by ``+`` that act together: ``glow,patch:0.1,glow+patch:0.1+noise:5``.
Evaluation and montages show each item on its own; training augmentation applies each
item to a training crop independently with probability ``share``
(:class:`Perturber`).

Photographs for ``patch``: scikit-image ships some offline (``skimage.data``), split into
two named, disjoint sets so that what a model is tested with never trained it:

- ``train`` (training augmentation's default): astronaut, coffee, rocket, motorcycle
  (the left image of the stereo pair), immunohistochemistry, camera;
- ``eval`` (offline evaluation's default, and the tests'): chelsea, hubble_deep_field,
  retina, coins, moon, clock.

A folder of one's own photographs works too (every ``.png``, ``.jpg``, ``.jpeg``,
``.bmp``, ``.tif``, ``.tiff``, ``.webp`` that OpenCV reads).  Each set is segmented once
per process (SLIC, ~100 segments per photograph scaled to 256 px) and kept in memory,
so an epoch only pastes.  Every draw comes from the :class:`numpy.random.Generator`
handed in, so the same seed gives the same pixels.
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from vsdata.errors import PerturbError

ORDER = ("intensity", "glow", "patch", "bars", "blur", "noise")
"""Every perturbation, in the order they are applied."""


@dataclass(frozen=True)
class _Kind:
    default: float
    high: float
    unit: str


KINDS: dict[str, _Kind] = {
    "intensity": _Kind(20.0, 128.0, "grey levels"),
    "glow": _Kind(1.0, 4.0, "(peak gain)"),
    "patch": _Kind(0.1, 0.5, "(covered fraction of the crop)"),
    "bars": _Kind(0.1, 0.25, "(covered fraction of the crop)"),
    "blur": _Kind(1.0, 8.0, "px"),
    "noise": _Kind(5.0, 64.0, "grey levels"),
}

PHOTO_SETS: dict[str, tuple[str, ...]] = {
    "train": ("astronaut", "coffee", "rocket", "motorcycle", "immunohistochemistry", "camera"),
    "eval": ("chelsea", "hubble_deep_field", "retina", "coins", "moon", "clock"),
}
"""The offline photographs of ``skimage.data`` in two disjoint sets (see the module doc)."""

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
PHOTO_SIDE = 256  # long side a photograph is scaled to before segmenting
SEGMENTS_PER_PHOTO = 100
MIN_SEGMENT_AREA = 48  # px at PHOTO_SIDE
MIN_SEGMENT_FILL = 0.3  # segment area over its bounding box: compact enough to fit a crop


# --- specs ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Perturbation:
    """One perturbation and its strength (see the module doc for units and ranges)."""

    name: str
    strength: float

    def __post_init__(self) -> None:
        kind = KINDS.get(self.name)
        if kind is None:
            raise PerturbError(f"unknown perturbation {self.name!r} (known: {', '.join(ORDER)})")
        s = self.strength
        if isinstance(s, bool) or not isinstance(s, int | float) or not (0 < s <= kind.high):
            raise PerturbError(
                f"perturbation {self.name!r}: strength must lie in (0, {kind.high:g}]"
                f" {kind.unit}, got {s!r}"
            )

    def __str__(self) -> str:
        return f"{self.name}:{self.strength:g}"


@dataclass(frozen=True)
class Chain:
    """Perturbations that act together on a crop (an item of a spec), in :data:`ORDER`."""

    steps: tuple[Perturbation, ...]

    def __post_init__(self) -> None:
        names = [p.name for p in self.steps]
        if not names:
            raise PerturbError("an empty perturbation")
        if len(set(names)) != len(names):
            dup = next(n for n in names if names.count(n) > 1)
            raise PerturbError(f"perturbation {dup!r} named twice in {'+'.join(names)!r}")
        if names != sorted(names, key=ORDER.index):
            object.__setattr__(
                self, "steps", tuple(sorted(self.steps, key=lambda p: ORDER.index(p.name)))
            )

    def __str__(self) -> str:
        return "+".join(map(str, self.steps))

    @property
    def uses_photos(self) -> bool:
        """Whether it pastes photograph segments (``patch``)."""
        return any(p.name == "patch" for p in self.steps)

    @property
    def occludes(self) -> bool:
        """Whether it covers part of a crop (``patch`` or ``bars``)."""
        return any(p.name in ("patch", "bars") for p in self.steps)

    def apply(
        self,
        crops: NDArray[np.uint8],
        rng: np.random.Generator,
        photos: Photos | None = None,
    ) -> Perturbed:
        """Perturbed copies of ``crops`` ``uint8 [..., r, r, 3]`` (never changed in place).

        ``photos`` is needed for ``patch`` (default: the ``train`` set).
        """
        arr = _check_crops(crops)
        lead, r = arr.shape[:-3], arr.shape[-2]
        flat = arr.reshape(-1, r, r, 3).astype(np.float32)
        cover = np.zeros(flat.shape[:3], np.float32)  # per pixel, the union of the occluders
        for step in self.steps:
            if step.name == "patch":
                mask = _patch(flat, step.strength, rng, photos or load_photos("train"))
                np.maximum(cover, mask, out=cover)
            elif step.name == "bars":
                np.maximum(cover, _bars(flat, step.strength, rng), out=cover)
            else:
                _APPLY[step.name](flat, step.strength, rng)
        covered = cover.mean(axis=(1, 2), dtype=np.float64)
        np.clip(flat, 0, 255, out=flat)
        flat += 0.5  # to the nearest grey level (the cast truncates)
        out = flat.astype(np.uint8).reshape(arr.shape)
        return Perturbed(out, covered.reshape(lead))


@dataclass(frozen=True)
class Perturbed:
    """What :meth:`Chain.apply` gives: the images and the fraction of each crop occluded."""

    images: NDArray[np.uint8]
    covered: NDArray[np.float64]  # [...] (0 without a patch or bars)


def _step(text: str) -> Perturbation:
    name, sep, value = text.strip().partition(":")
    name = name.strip().lower()
    if name not in KINDS:
        raise PerturbError(f"unknown perturbation {name!r} (known: {', '.join(ORDER)})")
    if not sep:
        return Perturbation(name, KINDS[name].default)
    try:
        strength = float(value)
    except ValueError:
        raise PerturbError(
            f"perturbation {name!r}: strength must be a number, got {value.strip()!r}"
        ) from None
    if not math.isfinite(strength):
        strength = math.inf  # out of every range: the message below says so
    return Perturbation(name, strength)


def parse_chain(text: str) -> Chain:
    """One item: ``glow`` or ``glow+patch:0.1+noise:5``."""
    if not text.strip():
        raise PerturbError("an empty perturbation in the spec")
    return Chain(tuple(_step(part) for part in text.split("+")))


def parse_perturb(text: str | Iterable[str]) -> tuple[Chain, ...]:
    """The items of a spec ``glow,patch:0.1,glow+patch:0.1+noise:5`` (or of several specs).

    Raises :class:`~vsdata.errors.PerturbError` naming the problem: an unknown name, a
    strength that is not a number or lies out of range, a name twice in one item.
    """
    texts = [text] if isinstance(text, str) else list(text)
    if not texts:
        raise PerturbError("an empty perturbation spec")
    chains: list[Chain] = []
    for spec in texts:
        if not spec.strip():
            raise PerturbError("an empty perturbation spec")
        chains.extend(parse_chain(item) for item in spec.split(","))
    return tuple(chains)


def format_perturb(chains: Sequence[Chain]) -> str:
    """The canonical spec of ``chains`` (what :func:`parse_perturb` reads back)."""
    return ",".join(map(str, chains))


# --- photographs ------------------------------------------------------------------------
@dataclass(frozen=True)
class Segment:
    """One SLIC superpixel of a photograph: its bounding box's pixels and its mask."""

    rgb: NDArray[np.float32]  # [h, w, 3]
    mask: NDArray[np.bool_]  # [h, w]
    area: int


@dataclass(frozen=True)
class Photos:
    """A set of photographs, segmented: where ``patch`` cuts its occluders from."""

    name: str  # "train", "eval" or the folder
    names: tuple[str, ...]
    segments: tuple[tuple[Segment, ...], ...]  # per photograph

    def describe(self) -> dict[str, Any]:
        """JSON form (for records)."""
        return {
            "set": self.name,
            "photographs": list(self.names),
            "segments": sum(len(s) for s in self.segments),
        }


def _skimage_photo(name: str) -> NDArray[np.uint8]:
    import skimage.data

    if name == "motorcycle":
        image = skimage.data.stereo_motorcycle()[0]
    else:
        image = getattr(skimage.data, name)()
    arr = np.asarray(image)
    if arr.ndim == 2:
        arr = np.repeat(arr[:, :, None], 3, axis=2)
    return np.ascontiguousarray(arr[:, :, :3], dtype=np.uint8)


def _folder_photos(folder: Path) -> list[tuple[str, NDArray[np.uint8]]]:
    if not folder.is_dir():
        raise PerturbError(f"photos: {folder}: no such directory")
    files = sorted(
        p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
    )
    out = []
    for path in files:
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is not None and min(bgr.shape[:2]) >= 16:
            out.append((path.name, np.ascontiguousarray(bgr[:, :, ::-1], dtype=np.uint8)))
    if not out:
        raise PerturbError(
            f"photos: {folder}: no readable image ({', '.join(IMAGE_SUFFIXES)};"
            f" {len(files)} file(s) with those suffixes)"
        )
    return out


def segment_photo(image: NDArray[np.uint8]) -> tuple[Segment, ...]:
    """The compact SLIC superpixels of ``image`` (scaled so its long side is 256 px)."""
    from scipy import ndimage
    from skimage.segmentation import slic

    h, w = image.shape[:2]
    scale = PHOTO_SIDE / max(h, w)
    if scale < 1:
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        image = np.asarray(cv2.resize(image, size, interpolation=cv2.INTER_AREA), np.uint8)
    labels = slic(image, n_segments=SEGMENTS_PER_PHOTO, compactness=10.0, start_label=1)
    pixels = image.astype(np.float32)
    out = []
    for k, box in enumerate(ndimage.find_objects(labels), start=1):
        if box is None:
            continue
        mask = labels[box] == k
        area = int(mask.sum())
        if area < MIN_SEGMENT_AREA or area < MIN_SEGMENT_FILL * mask.size:
            continue
        out.append(Segment(np.ascontiguousarray(pixels[box]), mask, area))
    return tuple(out)


@functools.cache
def _load_photos(key: str) -> Photos:
    if key in PHOTO_SETS:
        named = [(name, _skimage_photo(name)) for name in PHOTO_SETS[key]]
    else:
        named = _folder_photos(Path(key))
    names, segments = [], []
    for name, image in named:
        segs = segment_photo(image)
        if segs:
            names.append(name)
            segments.append(segs)
    if not segments:
        raise PerturbError(f"photos: {key}: no photograph gave a usable segment")
    return Photos(key, tuple(names), tuple(segments))


def load_photos(source: str | os.PathLike[str] = "train") -> Photos:
    """The photographs ``patch`` cuts from: ``"train"``, ``"eval"`` or a folder.

    Segmented once per process and cached.  A folder with no readable image raises
    :class:`~vsdata.errors.PerturbError`.
    """
    text = os.fspath(source)
    key = text if text in PHOTO_SETS else str(Path(text).expanduser().resolve())
    return _load_photos(key)


# --- the transforms (in place on float32 [N, r, r, 3]) ---------------------------------
def _check_crops(crops: Any) -> NDArray[np.uint8]:
    arr = np.asarray(crops)
    if arr.dtype != np.uint8:
        raise PerturbError(f"crops must be uint8, got {arr.dtype}")
    if arr.ndim < 3 or arr.shape[-1] != 3 or arr.shape[-2] != arr.shape[-3]:
        raise PerturbError(f"crops must have shape [..., r, r, 3], got {list(arr.shape)}")
    return arr


def _intensity(x: NDArray[np.float32], s: float, rng: np.random.Generator) -> None:
    n = len(x)
    gain = rng.uniform(1 - s / 128, 1 + s / 128, n).astype(np.float32)
    offset = rng.uniform(-s, s, n).astype(np.float32)
    x *= gain[:, None, None, None]
    x += offset[:, None, None, None]


MAX_LIGHTS = 3


def glow_field(n: int, r: int, s: float, rng: np.random.Generator) -> NDArray[np.float32]:
    """The multiplicative light field ``[n, r, r]`` of ``glow`` at strength ``s``."""
    lights = rng.integers(1, MAX_LIGHTS + 1, n)
    gains = rng.uniform(s / 2, s, (n, MAX_LIGHTS)) * (np.arange(MAX_LIGHTS) < lights[:, None])
    centres = rng.uniform(-0.5, r - 0.5, (n, MAX_LIGHTS, 2))
    spreads = rng.uniform(0.1 * r, 0.4 * r, (n, MAX_LIGHTS, 2))
    ambient = rng.uniform(max(0.0, 1 - s / 2), 1.0, n)
    grid = np.arange(r, dtype=np.float64)
    # exp(-(x-x0)^2/2sx^2 - (y-y0)^2/2sy^2) = gy(y) gx(x): separable, an outer product
    gx = np.exp(-((grid - centres[:, :, 0, None]) ** 2) / (2 * spreads[:, :, 0, None] ** 2))
    gy = np.exp(-((grid - centres[:, :, 1, None]) ** 2) / (2 * spreads[:, :, 1, None] ** 2))
    lit = (gy * gains[:, :, None]).astype(np.float32).transpose(0, 2, 1)  # [n, y, lights]
    field = np.matmul(lit, gx.astype(np.float32))  # sum over the lights: [n, y, x]
    field += ambient[:, None, None].astype(np.float32)
    return field


def _glow(x: NDArray[np.float32], s: float, rng: np.random.Generator) -> None:
    x *= glow_field(len(x), x.shape[1], s, rng)[..., None]


def _blur(x: NDArray[np.float32], s: float, rng: np.random.Generator) -> None:
    for k in range(len(x)):
        x[k] = cv2.GaussianBlur(x[k], (0, 0), sigmaX=s, sigmaY=s)


NOISE_BANK = 1 << 22
"""Standard normal values (16 MB, drawn once per process from a fixed seed) that ``noise``
reads each crop's noise from: a window at a random offset, with a random sign.  Within a
crop the values are independent standard normals, as drawing them would give; drawing
them costs ~10 ms per 64 crops of 64 px here, as long as the rest of a training step's
perturbations together, and a window costs nothing."""


@functools.cache
def _noise_bank() -> NDArray[np.float32]:
    bank: NDArray[np.float32] = np.random.default_rng(0x5EED).standard_normal(
        NOISE_BANK, dtype=np.float32
    )
    return bank


def _noise(x: NDArray[np.float32], s: float, rng: np.random.Generator) -> None:
    size = x[0].size
    if size > NOISE_BANK // 4:  # a crop too large for the bank's windows: draw it
        x += rng.standard_normal(x.shape, dtype=np.float32) * np.float32(s)
        return
    bank = _noise_bank()
    starts = rng.integers(0, NOISE_BANK - size + 1, len(x))
    signs = np.where(rng.random(len(x)) < 0.5, -s, s).astype(np.float32)
    for k in range(len(x)):
        x[k] += bank[starts[k] : starts[k] + size].reshape(x[k].shape) * signs[k]


_APPLY = {"intensity": _intensity, "glow": _glow, "blur": _blur, "noise": _noise}

_PATCH_TRIES = 8


def _resized(seg: Segment, scale: float, r: int) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """The segment scaled by ``scale`` (at most r px a side); its mask holds, of the
    interpolated mask's pixels, the ``round(area * scale^2)`` most inside ones: the covered
    area is the target to the pixel, the shape its interpolated outline."""
    h, w = seg.mask.shape
    size = (min(r, max(1, round(w * scale))), min(r, max(1, round(h * scale))))
    soft = np.asarray(
        cv2.resize(seg.mask.astype(np.float32), size, interpolation=cv2.INTER_LINEAR), np.float32
    )
    rgb = np.asarray(cv2.resize(seg.rgb, size, interpolation=cv2.INTER_LINEAR), np.float32)
    flat = soft.ravel()
    want = min(max(1, round(seg.area * scale * scale)), int(np.count_nonzero(flat > 0)))
    mask = np.zeros(flat.shape, dtype=bool)
    mask[np.argsort(-flat, kind="stable")[:want]] = True
    return rgb, mask.reshape(soft.shape)


def _patch(
    x: NDArray[np.float32], fraction: float, rng: np.random.Generator, photos: Photos
) -> NDArray[np.float32]:
    n, r = len(x), x.shape[1]
    target = fraction * r * r
    covered = np.zeros((n, r, r), np.float32)
    for k in range(n):
        for _ in range(_PATCH_TRIES):
            pool = photos.segments[int(rng.integers(len(photos.segments)))]
            seg = pool[int(rng.integers(len(pool)))]
            scale = math.sqrt(target / seg.area)
            if max(seg.mask.shape) * scale <= r:
                break
        else:  # none of the tries fits whole: the last one, as large as fits (covers less)
            scale = r / max(seg.mask.shape)
        rgb, mask = _resized(seg, scale, r)
        turn = int(rng.integers(8))  # one of the 8 turns and flips of the square
        rgb, mask = np.rot90(rgb, turn % 4), np.rot90(mask, turn % 4)
        if turn >= 4:
            rgb, mask = rgb[:, ::-1], mask[:, ::-1]
        h, w = mask.shape
        y0, x0 = int(rng.integers(r - h + 1)), int(rng.integers(r - w + 1))
        region = x[k, y0 : y0 + h, x0 : x0 + w]
        region[mask] = rgb[mask]
        covered[k, y0 : y0 + h, x0 : x0 + w] = mask
    return covered


BAR_REACH = (0.4, 1.4)
"""How far a bar's tip reaches in from its edge, as a fraction of the side (uniform, from
no less than the fraction needs at :data:`BAR_MAX_WIDTH`); past 1 it crosses the crop.
The plant's tweezer reaches 0.4-1.0."""
BAR_TILT = math.radians(20.0)
"""A bar's direction is its edge's inward normal turned by up to this (uniform)."""
BAR_MAX_WIDTH = 0.25
"""A bar is at most this fraction of the side wide (the plant's tweezer prongs too)."""
BAR_GAP = (2.0, 4.0)
"""Two prongs' centre lines lie this many bar widths apart (uniform)."""
_INWARD = ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0))  # from x = 0, x = r, y = 0, y = r


def _bars(x: NDArray[np.float32], fraction: float, rng: np.random.Generator) -> NDArray[np.float32]:
    """Paint ``bars`` into ``x`` ``[n, r, r, 3]``; returns the coverage ``[n, r, r]`` in [0, 1].

    Each bar is a half-infinite strip ending at its tip, antialiased: a pixel's coverage is
    its overlap with the strip across and at the tip (a box filter one pixel wide)."""
    n, r = len(x), x.shape[1]
    centres = np.arange(r, dtype=np.float32) + 0.5
    py, px = np.meshgrid(centres, centres, indexing="ij")
    cover = np.zeros((n, r, r), np.float32)
    for k in range(n):
        count = int(rng.integers(1, 3))
        edge = int(rng.integers(4))
        tilt = rng.uniform(-BAR_TILT, BAR_TILT)
        # long enough to cover the fraction at the widest (a single bar at 0.25 crosses)
        shortest = max(BAR_REACH[0], fraction / (count * BAR_MAX_WIDTH))
        reach = rng.uniform(shortest, max(shortest, BAR_REACH[1])) * r
        along_edge = rng.uniform(0.1, 0.9) * r
        gap = rng.uniform(*BAR_GAP)
        steel = rng.random() < 0.5
        colour = (
            rng.uniform(115, 240) + rng.uniform(-8, 8, 3) if steel else rng.uniform(0, 255, 3)
        ).astype(np.float32)
        inside = min(reach, float(r))  # the length of a bar within the crop, near enough
        width = float(np.clip(fraction * r * r / (count * inside), 1.0, BAR_MAX_WIDTH * r))
        ix, iy = _INWARD[edge]
        c, s = math.cos(tilt), math.sin(tilt)
        dx, dy = c * ix - s * iy, s * ix + c * iy  # the inward direction, turned
        t, side = along_edge, float(r)
        ex, ey = ((0.0, t), (side, t), (t, 0.0), (t, side))[edge]  # where its axis enters
        along = (px - ex) * dx + (py - ey) * dy
        normal = (py - ey) * dx - (px - ex) * dy
        tip = np.clip(reach + 0.5 - along, 0, 1)
        shape = np.zeros((r, r), np.float32)
        shade = np.zeros((r, r), np.float32)
        for b in range(count):
            across = normal - (b - 0.5 * (count - 1)) * gap * width
            part = np.clip(0.5 * width + 0.5 - np.abs(across), 0, 1) * tip
            t = np.clip(across / (0.5 * width), -1, 1)
            shade = np.where(part > shape, 0.6 + 0.4 * np.sqrt(1 - t * t), shade)
            np.maximum(shape, part, out=shape)
        paint = shape[..., None]
        x[k] *= 1 - paint
        x[k] += paint * shade[..., None] * colour
        cover[k] = shape
    return cover


# --- training augmentation --------------------------------------------------------------
DEFAULT_SHARE = 0.5


@dataclass(frozen=True)
class PerturbSettings:
    """Perturbations as training augmentation (a card's ``[training.perturb]``).

    ``spec`` as :func:`parse_perturb` reads it; each item perturbs a training crop with
    probability ``share``; ``photos`` is ``"train"``, ``"eval"`` or a folder.
    """

    chains: tuple[Chain, ...]
    share: float = DEFAULT_SHARE
    photos: str = "train"

    def __post_init__(self) -> None:
        if not self.chains:
            raise PerturbError("perturb: an empty perturbation spec")
        s = self.share
        if isinstance(s, bool) or not isinstance(s, int | float) or not (0 < s <= 1):
            raise PerturbError(f"perturb: share must lie in (0, 1], got {s!r}")

    @classmethod
    def parse(
        cls, spec: str | Iterable[str], share: float = DEFAULT_SHARE, photos: str = "train"
    ) -> PerturbSettings:
        """From a spec string (or several)."""
        return cls(parse_perturb(spec), float(share), photos)

    @property
    def spec(self) -> str:
        """The canonical spec."""
        return format_perturb(self.chains)

    @property
    def uses_photos(self) -> bool:
        """Whether any item pastes photograph segments."""
        return any(c.uses_photos for c in self.chains)

    def to_dict(self) -> dict[str, Any]:
        """JSON form (recorded with a model)."""
        return {"spec": self.spec, "share": self.share, "photos": self.photos}


class Perturber:
    """Training augmentation: each item of ``settings`` perturbs a crop with its ``share``.

    ``perturber(crops, rng)`` returns perturbed copies of ``uint8 [N, r, r, 3]``; the
    photographs are loaded (and segmented) when the perturber is made, so a bad folder
    fails before training starts.
    """

    def __init__(self, settings: PerturbSettings) -> None:
        self.settings = settings
        self.photos = load_photos(settings.photos) if settings.uses_photos else None

    def __call__(self, crops: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
        """Perturbed copies of ``crops`` (the chosen ones; the rest copied unchanged)."""
        out = np.array(_check_crops(crops), copy=True)
        n = len(out)
        for chain in self.settings.chains:
            chosen = np.flatnonzero(rng.random(n) < self.settings.share)
            if len(chosen):
                out[chosen] = chain.apply(out[chosen], rng, self.photos).images
        return out

    def describe(self) -> dict[str, Any]:
        """JSON form: the settings and the photographs."""
        out = self.settings.to_dict()
        if self.photos is not None:
            out["photographs"] = self.photos.describe()
        return out
