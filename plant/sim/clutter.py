"""A PCB around the hole: components already placed, traces and silkscreen text, from a seed.

:func:`pcb_layout` is a pure function of its seed and its arguments (a later board
generator can call it for a whole board); :func:`card_layout` is the layout the
``clutter`` condition (:mod:`plant.sim.conditions`) gives a card's MJCF: up to
``[conditions] clutter`` components drawn from the bodies of the *other* built-in cards
(shape, size, colour), in a ring around the part's footprint, each with its designator
printed beside it, and traces between them and off the board, all outside a keep-out
disc round the holes.  Per insertion the whole ring turns about the hole and a drawn
subset of the components is there (the others wait under the board); a component that
would hide the hole from a camera stays away (:func:`blocks_view`).  The components
collide like the board (hidden collision boxes of their footprint and height).
"""

from __future__ import annotations

import functools
import math
import zlib
from dataclasses import dataclass

import numpy as np

from vsdata.cards import BUILTIN_CARDS, Card, load_card

Vec2 = tuple[float, float]


@dataclass(frozen=True)
class Part:
    """A kind of component: a card's body."""

    source: str  # the card it comes from
    shape: str  # box | cylinder | dome
    size: tuple[float, float, float]
    colour: tuple[float, float, float, float]
    prefix: str  # designator prefix: C, D, J, U


@dataclass(frozen=True)
class Placed:
    """A component on the board (board frame, its base on the board top)."""

    part: Part
    x: float
    y: float
    yaw: float
    designator: str

    @property
    def radius(self) -> float:
        """Radius of its footprint's bounding circle."""
        sx, sy, _ = self.part.size
        return 0.5 * math.hypot(sx, sy)


@dataclass(frozen=True)
class Strip:
    """A thin rectangle on the board top (a trace or a silkscreen stroke): centre, half
    sizes, turn about z."""

    x: float
    y: float
    hx: float
    hy: float
    yaw: float


@dataclass(frozen=True)
class PcbLayout:
    """Components, traces and silkscreen strokes of a piece of board."""

    components: tuple[Placed, ...]
    traces: tuple[Strip, ...]
    silk: tuple[Strip, ...]


def _prefix(card: Card) -> str:
    if card.body.shape == "cylinder":
        return "C"
    if card.body.shape == "dome":
        return "D"
    return "J" if card.pins.count > 4 else "U"


@functools.cache
def builtin_parts() -> tuple[Part, ...]:
    """The bodies of the built-in cards (the catalogue of clutter components)."""
    out = []
    for name in BUILTIN_CARDS:
        c = load_card(name, check_cameras=False)
        out.append(Part(c.name, c.body.shape, c.body.size, c.body.colour, _prefix(c)))
    return tuple(out)


# A seven-segment font: segments a (top), b, c (right, top to bottom), d (bottom), e, f
# (left, bottom to top), g (middle).
_SEGMENTS = {
    "0": "abcdef", "1": "bc", "2": "abdeg", "3": "abcdg", "4": "bcfg", "5": "acdfg",
    "6": "acdefg", "7": "abc", "8": "abcdefg", "9": "abcdfg", "C": "adef", "D": "bcdeg",
    "J": "bcde", "U": "bcdef", "R": "eg", "L": "def", "+": "g",
}  # fmt: skip


def text_strokes(text: str, x: float, y: float, height: float, yaw: float) -> list[Strip]:
    """Seven-segment strokes of ``text`` (digits, C D J U R L +), left end at ``(x, y)``."""
    w, t = 0.5 * height, 0.12 * height
    half = 0.5 * height
    segs = {
        "a": (0.0, half, w, 0.0),
        "g": (0.0, 0.0, w, 0.0),
        "d": (0.0, -half, w, 0.0),
        "b": (0.5 * w, 0.5 * half, 0.0, half),
        "c": (0.5 * w, -0.5 * half, 0.0, half),
        "f": (-0.5 * w, 0.5 * half, 0.0, half),
        "e": (-0.5 * w, -0.5 * half, 0.0, half),
    }
    cs, sn = math.cos(yaw), math.sin(yaw)
    out = []
    for i, ch in enumerate(text):
        ox = (i + 0.5) * (w + 0.45 * height)
        for s in _SEGMENTS.get(ch, ""):
            sx, sy, lx, ly = segs[s]
            px, py = ox + sx, sy
            hx, hy = max(0.5 * lx, 0.5 * t), max(0.5 * ly, 0.5 * t)
            out.append(Strip(x + cs * px - sn * py, y + sn * px + cs * py, hx, hy, yaw))
    return out


def pcb_layout(
    seed: int,
    parts: tuple[Part, ...],
    count: int,
    keepout: float,
    ring: float,
    trace_keepout: float,
) -> PcbLayout:
    """``count`` components of ``parts`` placed without overlap in the ring
    ``keepout .. keepout + ring`` (m) around the origin, their designators, and traces
    from each component outwards and between neighbours, none within ``trace_keepout``.

    Deterministic in ``seed``; the same arguments give the same board.
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0xB0A2D]))
    placed: list[Placed] = []
    numbers = {p: 1 for p in "CDJU"}
    tries = 0
    while len(placed) < count and tries < 400 * max(count, 1):
        tries += 1
        part = parts[int(rng.integers(len(parts)))]
        r_part = 0.5 * math.hypot(part.size[0], part.size[1])
        radius = keepout + r_part + float(rng.uniform(0.0, max(ring - 2 * r_part, 0.0)))
        angle = float(rng.uniform(0.0, 2.0 * math.pi))
        yaw = float(rng.integers(4)) * 0.5 * math.pi + float(rng.normal(0.0, 0.02))
        x, y = radius * math.cos(angle), radius * math.sin(angle)
        gap = 0.8e-3
        if any(math.hypot(x - o.x, y - o.y) < r_part + o.radius + gap for o in placed):
            continue
        number = numbers[part.prefix]
        numbers[part.prefix] += int(rng.integers(1, 4))
        placed.append(Placed(part, x, y, yaw, f"{part.prefix}{number}"))
    silk: list[Strip] = []
    traces: list[Strip] = []
    for comp in placed:
        # the designator beside the part, on the side away from the hole
        d = math.hypot(comp.x, comp.y)
        ux, uy = comp.x / d, comp.y / d
        off = comp.radius + 0.6e-3
        silk += text_strokes(comp.designator, comp.x + ux * off, comp.y + uy * off, 1.0e-3, 0.0)
        # a trace from the part outwards, with a dog-leg
        length = float(rng.uniform(3e-3, 8e-3))
        start = d + comp.radius * 0.6
        bend = float(rng.choice([-1.0, 1.0])) * math.pi / 4
        a = math.atan2(uy, ux)
        x0, y0 = start * ux, start * uy
        x1, y1 = (start + length) * ux, (start + length) * uy
        traces.append(_strip(x0, y0, x1, y1, 0.15e-3))
        x2 = x1 + length * math.cos(a + bend)
        y2 = y1 + length * math.sin(a + bend)
        traces.append(_strip(x1, y1, x2, y2, 0.15e-3))
    for i in range(len(placed)):  # a trace between neighbours round the ring
        p, q = placed[i], placed[(i + 1) % len(placed)]
        if i + 1 >= len(placed) and len(placed) < 3:
            break
        if _clear(p.x, p.y, q.x, q.y, trace_keepout):
            traces.append(_strip(p.x, p.y, q.x, q.y, 0.12e-3))
    return PcbLayout(tuple(placed), tuple(traces), tuple(silk))


def _clear(x0: float, y0: float, x1: float, y1: float, radius: float) -> bool:
    """Whether the segment stays outside the disc of ``radius`` about the origin."""
    dx, dy = x1 - x0, y1 - y0
    n = dx * dx + dy * dy
    t = 0.0 if n == 0 else max(0.0, min(1.0, -(x0 * dx + y0 * dy) / n))
    return math.hypot(x0 + t * dx, y0 + t * dy) > radius


def _strip(x0: float, y0: float, x1: float, y1: float, width: float) -> Strip:
    length = math.hypot(x1 - x0, y1 - y0)
    return Strip(
        0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * length, 0.5 * width, math.atan2(y1 - y0, x1 - x0)
    )


def keepout_radius(card: Card) -> float:
    """Radius round the hole that the clutter's components leave free: the part's footprint
    moved by the grasp offset, the search radius and the collection's sampling radius,
    plus 1 mm."""
    sx, sy, _ = card.body.size
    return (
        0.5 * math.hypot(sx, sy)
        + card.variation.grasp_offset
        + card.variation.board_offset
        + card.collection.search_radius
        + card.collection.offset_radius
        + 1e-3
    )


def trace_keepout(card: Card) -> float:
    """Radius round the hole pattern's centre free of traces and text: the outermost pad."""
    holes = card.pins.positions()
    return float(np.max(np.hypot(holes[:, 0], holes[:, 1]))) + card.hole.pad_diameter + 0.3e-3


@functools.cache
def _card_layout(name: str, path: str, fingerprint: str, count: int) -> PcbLayout:
    card = load_card(path, check_cameras=False)
    parts = tuple(p for p in builtin_parts() if p.source != name) or builtin_parts()
    seed = zlib.crc32(name.encode())
    ring = max(14e-3, 2.0 * card.cameras.crop_side)
    return pcb_layout(seed, parts, count, keepout_radius(card), ring, trace_keepout(card))


def card_layout(card: Card) -> PcbLayout:
    """The clutter of ``card``'s MJCF: ``[conditions] clutter`` components (seeded by the
    card's name), so the same card always gets the same board."""
    return _card_layout(card.name, str(card.path), card.fingerprint(), card.conditions.clutter)


def blocks_view(card: Card, comp: Placed, turn: float) -> bool:
    """Whether ``comp``, turned by ``turn`` about the hole, stands between a camera and the
    crop round the hole: within the camera's azimuth (its footprint plus half the crop
    side) and taller than the line of sight at its near edge."""
    x = math.cos(turn) * comp.x - math.sin(turn) * comp.y
    y = math.sin(turn) * comp.x + math.cos(turn) * comp.y
    reach = comp.radius + 0.5 * card.cameras.crop_side
    for az in card.cameras.azimuths:
        along = x * math.cos(az) + y * math.sin(az)  # towards the camera
        across = -x * math.sin(az) + y * math.cos(az)
        if along <= 0 or abs(across) > reach:
            continue
        sight = max(along - comp.radius, 0.0) * math.tan(card.cameras.elevation)
        if comp.part.size[2] + 1e-3 > sight:
            return True
    return False
