"""A PCB's look across a whole eye-in-hand view: a seeded texture of footprints, traces,
vias, silkscreen and fiducials.

The pose of a camera 200 mm above a board is observable only if the board has
structure across the whole view (issue 12 §1: a board plain except round the holes
left 6-DOF unlearnable).  :func:`pcb_texture` paints one: a solder-mask green base,
traces under the mask (Manhattan with 45° corners) joining footprints, exposed copper
pads of SMD and through-hole footprints (chips in two rows, QFPs, 2-pad passives,
header rows), vias, silkscreen outlines and designators (the seven-segment strokes of
:func:`plant.sim.clutter.text_strokes`, shared with the ``clutter`` condition) and
three fiducials; a keep-out square round the hole stays plain (the MJCF's own board
shows there).  A pure function of its seed and arguments.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from plant.sim.clutter import Strip, text_strokes

MASK = (14, 92, 44)
TRACE = (30, 118, 56)
COPPER = (219, 158, 82)
SILK = (236, 236, 228)
HOLE = (24, 20, 16)
BARE = (150, 140, 90)  # the laminate round a fiducial, no mask


class _Painter:
    """Board coordinates (metres, x right, y up, origin at ``centre``) to texels."""

    def __init__(self, image: NDArray[np.uint8], centre: tuple[float, float], side: float):
        self.image = image
        self.n = image.shape[0]
        self.scale = self.n / side
        self.cx, self.cy = centre
        self.half = side / 2

    def px(self, x: float, y: float) -> tuple[int, int]:
        """Texel (column, row) of a board point, row 0 at the top (+y)."""
        col = (x - self.cx + self.half) * self.scale
        row = (self.cy + self.half - y) * self.scale
        return round(col * 16), round(row * 16)  # 4 fractional bits for cv2's shift

    def length(self, metres: float) -> int:
        return max(1, round(metres * self.scale))

    def line(self, a: tuple[float, float], b: tuple[float, float], w: float, c: tuple) -> None:
        cv2.line(self.image, self.px(*a), self.px(*b), c, self.length(w), cv2.LINE_AA, shift=4)

    def disc(self, x: float, y: float, r: float, c: tuple) -> None:
        cv2.circle(self.image, self.px(x, y), round(r * self.scale * 16), c, -1, cv2.LINE_AA, 4)

    def rect(self, x: float, y: float, hx: float, hy: float, yaw: float, c: tuple) -> None:
        cs, sn = math.cos(yaw), math.sin(yaw)
        corners = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
        pts = np.array(
            [self.px(x + cs * u - sn * v, y + sn * u + cs * v) for u, v in corners], np.int32
        )
        cv2.fillPoly(self.image, [pts], c, cv2.LINE_AA, shift=4)

    def strip(self, s: Strip, c: tuple) -> None:
        self.rect(s.x, s.y, s.hx, s.hy, s.yaw, c)


def _footprint(
    p: _Painter, rng: np.random.Generator, x: float, y: float, yaw: float, number: int
) -> list[tuple[float, float]]:
    """One footprint: pads, outline and designator; returns its pads' centres."""
    kind = int(rng.integers(5))
    cs, sn = math.cos(yaw), math.sin(yaw)

    def at(u: float, v: float) -> tuple[float, float]:
        return x + cs * u - sn * v, y + sn * u + cs * v

    pads: list[tuple[float, float]] = []
    if kind == 0:  # 2-pad passive, 0603 .. 1206
        size = float(rng.choice([1.6e-3, 2.0e-3, 3.2e-3]))
        for u in (-size / 2, size / 2):
            pads.append(at(u, 0.0))
            p.rect(*pads[-1], 0.35 * size / 2, 0.45 * size / 2, yaw, COPPER)
        hx, hy, prefix = 0.8 * size, 0.45 * size, str(rng.choice(["R", "C", "L"]))
    elif kind == 1:  # SOIC / TSSOP: two rows
        n = int(rng.choice([4, 7, 8, 10]))
        pitch = float(rng.choice([0.65e-3, 1.27e-3]))
        span = float(rng.uniform(4e-3, 7e-3))
        for i in range(n):
            for v in (-span / 2, span / 2):
                pads.append(at((i - (n - 1) / 2) * pitch, v))
                p.rect(*pads[-1], 0.3 * pitch, 0.6e-3, yaw, COPPER)
        hx, hy, prefix = n * pitch / 2 + 0.6e-3, span / 2 - 1e-3, "U"
    elif kind == 2:  # QFP: four rows
        n = int(rng.choice([8, 11, 16]))
        pitch = 0.5e-3 if n > 8 else 0.8e-3
        half = n * pitch / 2 + 1.2e-3
        for side in range(4):
            a = side * math.pi / 2
            for i in range(n):
                u, v = (i - (n - 1) / 2) * pitch, half
                ca, sa = math.cos(a), math.sin(a)
                pads.append(at(ca * u - sa * v, sa * u + ca * v))
                p.rect(*pads[-1], 0.3 * pitch, 0.6e-3, yaw + a, COPPER)
        hx = hy = half - 1.1e-3
        prefix = "U"
    elif kind == 3:  # through-hole header row
        n = int(rng.integers(2, 9))
        for i in range(n):
            pads.append(at((i - (n - 1) / 2) * 2.54e-3, 0.0))
            p.disc(*pads[-1], 0.85e-3, COPPER)
            p.disc(*pads[-1], 0.5e-3, HOLE)
        hx, hy, prefix = n * 1.27e-3 + 0.3e-3, 1.5e-3, "J"
    else:  # through-hole 2-lead part (a diode, an electrolytic)
        pitch = float(rng.choice([2.54e-3, 5.08e-3, 7.62e-3]))
        for u in (-pitch / 2, pitch / 2):
            pads.append(at(u, 0.0))
            p.disc(*pads[-1], 0.8e-3, COPPER)
            p.disc(*pads[-1], 0.45e-3, HOLE)
        hx, hy, prefix = pitch / 2 + 1.5e-3, 1.6e-3, "D"
    outline = [at(-hx, -hy), at(hx, -hy), at(hx, hy), at(-hx, hy)]
    for c0, c1 in zip(outline, [*outline[1:], outline[0]], strict=True):
        p.line(c0, c1, 0.15e-3, SILK)
    tx, ty = at(-hx, hy + 1.2e-3)
    for s in text_strokes(f"{prefix}{number}", tx, ty, 1.0e-3, yaw):
        p.strip(s, SILK)
    return pads


def _route(
    p: _Painter, a: tuple[float, float], b: tuple[float, float], w: float, rng: np.random.Generator
) -> None:
    """A trace from ``a`` to ``b``: straight, a 45° leg, straight."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    diag = min(abs(dx), abs(dy))
    if rng.random() < 0.5:
        m1 = (a[0] + math.copysign(abs(dx) - diag, dx), a[1])
    else:
        m1 = (a[0], a[1] + math.copysign(abs(dy) - diag, dy))
    p.line(a, m1, w, TRACE)
    p.line(m1, b, w, TRACE)


def pcb_texture(
    seed: int,
    centre: tuple[float, float],
    side: float,
    texels: int,
    keepout: float,
    footprints: int = 400,
) -> NDArray[np.uint8]:
    """An RGB texture ``uint8 [texels, texels, 3]`` of a board square of ``side`` metres
    centred at ``centre`` (board x, y), row 0 at +y, plain mask within the square of half
    side ``keepout`` round the board origin (the hole)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x9CB]))
    image = np.empty((texels, texels, 3), np.uint8)
    image[:] = MASK
    p = _Painter(image, centre, side)
    half = side / 2
    placed: list[tuple[float, float, float]] = []
    all_pads: list[tuple[float, float]] = []
    for _ in range(footprints * 8):
        if len(placed) >= footprints:
            break
        x = centre[0] + float(rng.uniform(-half, half))
        y = centre[1] + float(rng.uniform(-half, half))
        r = float(rng.uniform(3e-3, 7e-3))
        if max(abs(x), abs(y)) < keepout + r or any(
            math.hypot(x - a, y - b) < r + c + 1.5e-3 for a, b, c in placed
        ):
            continue
        yaw = float(rng.integers(4)) * math.pi / 2 if rng.random() < 0.85 else math.pi / 4
        placed.append((x, y, r))
        all_pads += _footprint(p, rng, x, y, yaw, int(rng.integers(1, 99)))
    # traces between pads of nearby footprints, drawn under the copper (repainted after)
    pads = np.array(all_pads) if all_pads else np.zeros((0, 2))
    trace_layer = image.copy()
    q = _Painter(trace_layer, centre, side)
    for i in rng.permutation(len(pads))[: len(pads) // 2]:
        d = np.hypot(*(pads - pads[i]).T)
        near = np.flatnonzero((d > 3e-3) & (d < 25e-3))
        if len(near) == 0:
            continue
        j = int(rng.choice(near))
        a, b = (float(pads[i, 0]), float(pads[i, 1])), (float(pads[j, 0]), float(pads[j, 1]))
        if max(abs(a[0]), abs(a[1]), abs(b[0]), abs(b[1])) < keepout:
            continue
        _route(q, a, b, float(rng.choice([0.2e-3, 0.3e-3, 0.5e-3])), rng)
        if rng.random() < 0.3:  # a via on the way
            vx, vy = 0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])
            if max(abs(vx), abs(vy)) > keepout:
                q.disc(vx, vy, 0.35e-3, COPPER)
                q.disc(vx, vy, 0.15e-3, HOLE)
    copper = np.any(image != MASK, axis=-1)
    trace_layer[copper] = image[copper]
    image = trace_layer
    p.image = image
    # clear the keep-out square again (traces may cross it)
    k0 = p.px(-keepout, keepout)
    k1 = p.px(keepout, -keepout)
    cv2.rectangle(image, k0, k1, MASK, -1, shift=4)
    # fiducials: three corners of the square
    for sx, sy in ((-1, -1), (1, -1), (-1, 1)):
        fx, fy = centre[0] + sx * 0.42 * side, centre[1] + sy * 0.42 * side
        p.disc(fx, fy, 1.5e-3, BARE)
        p.disc(fx, fy, 0.5e-3, COPPER)
    # mild texel noise (the mask's grain), seeded
    noise = rng.normal(0.0, 3.0, image.shape[:2])[..., None]
    out: NDArray[np.uint8] = np.clip(image + noise, 0, 255).astype(np.uint8)
    return out
