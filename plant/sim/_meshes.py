"""Visual meshes of the plant's MJCF: triangles with explicit normals, one geom per mesh.

The offscreen renderer here is Mesa's llvmpipe (no GPU): its cost is per
vertex and per draw call far more than per pixel, so the board's solder mask,
its copper, the component body and the gripper are each one mesh of few
triangles instead of many MuJoCo primitives (a box primitive is 6 subdivided
faces, a sphere 28 x 16 quads).  The collision geometry stays what it was
(boxes, cylinders), hidden from the cameras.  Used by :mod:`plant.sim.mjcf` only.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

Vec3 = tuple[float, float, float]
Vec2 = tuple[float, float]

_OCT_R = 1.0 / math.cos(math.pi / 8.0)
"""Circumradius of the regular octagon of unit inradius."""


def _f(value: float) -> str:
    return f"{value:.12g}"


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _unit(v: Vec3) -> Vec3:
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return (v[0] / n, v[1] / n, v[2] / n)


class Mesh:
    """Triangles with a normal per vertex (flat faces repeat their vertices)."""

    def __init__(self) -> None:
        self.vertices: list[Vec3] = []
        self.normals: list[Vec3] = []
        self.faces: list[tuple[int, int, int]] = []

    @property
    def triangles(self) -> int:
        """Number of triangles."""
        return len(self.faces)

    def polygon(self, points: Sequence[Vec3], normal: Vec3 | None = None) -> None:
        """A flat convex polygon, its corners counter-clockwise seen from the side it faces
        (``normal``, default from the corners' winding)."""
        if normal is None:
            a, b, c = points[0], points[1], points[2]
            normal = _unit(
                _cross(
                    (b[0] - a[0], b[1] - a[1], b[2] - a[2]), (c[0] - a[0], c[1] - a[1], c[2] - a[2])
                )
            )
        i = len(self.vertices)
        self.vertices.extend(points)
        self.normals.extend([normal] * len(points))
        self.faces += [(i, i + k, i + k + 1) for k in range(1, len(points) - 1)]

    def quad(self, *corners: Vec3) -> None:
        """A flat quad, corners counter-clockwise seen from the side it faces."""
        self.polygon(corners)

    def smooth_quad(self, corners: Sequence[Vec3], normals: Sequence[Vec3]) -> None:
        """A quad of a curved surface: each corner with its own normal."""
        i = len(self.vertices)
        self.vertices.extend(corners)
        self.normals.extend(normals)
        self.faces += [(i, i + 1, i + 2), (i, i + 2, i + 3)]

    def box(self, centre: Vec3, half: Vec3, yaw: float = 0.0) -> None:
        """The six faces of a box turned by ``yaw`` about z."""
        c, s = math.cos(yaw), math.sin(yaw)
        hx, hy, hz = half

        def p(sx: float, sy: float, sz: float) -> Vec3:
            x, y = sx * hx, sy * hy
            return (centre[0] + c * x - s * y, centre[1] + s * x + c * y, centre[2] + sz * hz)

        self.quad(p(-1, -1, 1), p(1, -1, 1), p(1, 1, 1), p(-1, 1, 1))  # top
        self.quad(p(-1, -1, -1), p(-1, 1, -1), p(1, 1, -1), p(1, -1, -1))  # bottom
        self.quad(p(-1, -1, -1), p(1, -1, -1), p(1, -1, 1), p(-1, -1, 1))  # -y
        self.quad(p(1, 1, -1), p(-1, 1, -1), p(-1, 1, 1), p(1, 1, 1))  # +y
        self.quad(p(1, -1, -1), p(1, 1, -1), p(1, 1, 1), p(1, -1, 1))  # +x
        self.quad(p(-1, 1, -1), p(-1, -1, -1), p(-1, -1, 1), p(-1, 1, 1))  # -x

    def top(self, centre: Vec3, half: Vec3, yaw: float = 0.0) -> None:
        """The top face alone of a box turned by ``yaw`` about z."""
        c, s = math.cos(yaw), math.sin(yaw)
        z = centre[2] + half[2]
        pts = []
        for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            x, y = sx * half[0], sy * half[1]
            pts.append((centre[0] + c * x - s * y, centre[1] + s * x + c * y, z))
        self.polygon(pts, (0.0, 0.0, 1.0))

    def pad(self, cx: float, cy: float, r_in: float, r_out: float, z0: float, z1: float) -> None:
        """A plated hole: the annular pad on top (at ``z1``) and the barrel facing the axis
        down to ``z0`` (24 segments: under 0.1 px from the circle at the cameras' scale)."""
        n = 24
        ring = [2.0 * math.pi * k / n for k in range(n + 1)]

        def at(r: float, a: float, z: float) -> Vec3:
            return (cx + r * math.cos(a), cy + r * math.sin(a), z)

        for a, b in itertools.pairwise(ring):
            self.quad(at(r_in, a, z1), at(r_out, a, z1), at(r_out, b, z1), at(r_in, b, z1))
            self.quad(at(r_in, a, z1), at(r_in, b, z1), at(r_in, b, z0), at(r_in, a, z0))

    def cylinder_side(self, r: float, z0: float, z1: float, slices: int) -> None:
        """The smooth side of a vertical cylinder about the z axis."""
        for k in range(slices):
            a, b = 2.0 * math.pi * k / slices, 2.0 * math.pi * (k + 1) / slices
            na, nb = (math.cos(a), math.sin(a), 0.0), (math.cos(b), math.sin(b), 0.0)
            self.smooth_quad(
                [
                    (r * na[0], r * na[1], z0),
                    (r * nb[0], r * nb[1], z0),
                    (r * nb[0], r * nb[1], z1),
                    (r * na[0], r * na[1], z1),
                ],
                [na, nb, nb, na],
            )

    def disc(self, r_in: float, r_out: float, z: float, slices: int, up: bool) -> None:
        """A flat horizontal disc (``r_in = 0``) or annulus facing up or down."""
        n = (0.0, 0.0, 1.0 if up else -1.0)
        for k in range(slices):
            a, b = 2.0 * math.pi * k / slices, 2.0 * math.pi * (k + 1) / slices
            pa = [(r * math.cos(a), r * math.sin(a), z) for r in (r_in, r_out)]
            pb = [(r * math.cos(b), r * math.sin(b), z) for r in (r_in, r_out)]
            corners = [pa[0], pa[1], pb[1], pb[0]] if up else [pa[0], pb[0], pb[1], pa[1]]
            if r_in == 0.0:
                corners = corners[1:] if up else [corners[0], corners[2], corners[3]]
            self.polygon(corners, n)

    def hemisphere(self, r: float, zc: float, slices: int, stacks: int) -> None:
        """The smooth upper half of a sphere of centre ``(0, 0, zc)``."""

        def at(theta: float, phi: float) -> tuple[Vec3, Vec3]:
            n = (math.cos(theta) * math.cos(phi), math.cos(theta) * math.sin(phi), math.sin(theta))
            return (r * n[0], r * n[1], zc + r * n[2]), n

        for i in range(stacks):
            t0, t1 = 0.5 * math.pi * i / stacks, 0.5 * math.pi * (i + 1) / stacks
            for k in range(slices):
                a, b = 2.0 * math.pi * k / slices, 2.0 * math.pi * (k + 1) / slices
                (p00, n00), (p01, n01) = at(t0, a), at(t0, b)
                (p11, n11), (p10, n10) = at(t1, b), at(t1, a)
                if i == stacks - 1:  # the last ring closes on the pole: triangles
                    j = len(self.vertices)
                    self.vertices += [p00, p01, p11]
                    self.normals += [n00, n01, n11]
                    self.faces.append((j, j + 1, j + 2))
                else:
                    self.smooth_quad([p00, p01, p11, p10], [n00, n01, n11, n10])

    def attributes(self) -> dict[str, str]:
        """The ``<mesh>`` attributes: vertices, normals, faces."""
        return {
            "vertex": " ".join(" ".join(_f(c) for c in p) for p in self.vertices),
            "normal": " ".join(" ".join(_f(c) for c in n) for n in self.normals),
            "face": " ".join(f"{a} {b} {c}" for a, b, c in self.faces),
        }


def _corner(radius: float, angle: float) -> Vec2:
    """The octagon corner of inradius ``radius`` at ``angle`` (an odd multiple of 22.5 deg)."""
    return (radius * _OCT_R * math.cos(angle), radius * _OCT_R * math.sin(angle))


def _rect_polygons(cx: float, cy: float, hx: float, hy: float, radius: float) -> list[list[Vec2]]:
    """The cell ``[cx±hx] x [cy±hy]`` minus the octagon of inradius ``radius`` as 8 convex
    polygons (counter-clockwise), each between the rays through two octagon corners."""
    corners = [(hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy)]
    out = []
    for k in range(8):
        a0 = math.pi / 8.0 + k * math.pi / 4.0
        a1 = a0 + math.pi / 4.0
        hits = []
        for a in (a0, a1):  # where the rays through the two octagon corners leave the cell
            dx, dy = math.cos(a), math.sin(a)
            t = min(hx / abs(dx) if dx else math.inf, hy / abs(dy) if dy else math.inf)
            hits.append((t * dx, t * dy))
        between = sorted(  # the cell's corners between the two rays, by angle
            ((math.atan2(y, x) - a0) % (2.0 * math.pi), (x, y))
            for x, y in corners
            if 1e-12 < (math.atan2(y, x) - a0) % (2.0 * math.pi) < a1 - a0 - 1e-12
        )
        poly = [_corner(radius, a0), hits[0], *(c for _, c in between), hits[1]]
        poly.append(_corner(radius, a1))
        out.append([(cx + x, cy + y) for x, y in poly])
    return out


def mask_mesh(
    holes: Sequence[Vec2],
    cell_half: Vec2,
    radius: float,
    fillers: Sequence[tuple[float, float, float, float]],
    extent: tuple[float, float, float, float],
    thickness: float,
) -> Mesh:
    """The solder-masked board as one mesh: top and bottom faces (the board's outline minus
    the octagonal holes of inradius ``radius`` of the collision boxes), the holes' walls and
    the board's outer edges.  ``fillers`` are the rectangles ``(x0, x1, y0, y1)`` of board
    outside the hole cells."""
    mesh = Mesh()
    hx, hy = cell_half
    z_top, z_bot = 0.0, -thickness
    flat: list[list[Vec2]] = []
    for cx, cy in holes:
        flat += _rect_polygons(cx, cy, hx, hy, radius)
        for k in range(8):  # the hole's walls, facing its axis
            a0 = math.pi / 8.0 + k * math.pi / 4.0
            a1 = a0 + math.pi / 4.0
            (x0, y0), (x1, y1) = _corner(radius, a0), _corner(radius, a1)
            p0, p1 = (cx + x0, cy + y0), (cx + x1, cy + y1)
            mid = a0 + math.pi / 8.0
            mesh.polygon(
                [(*p0, z_bot), (*p0, z_top), (*p1, z_top), (*p1, z_bot)],
                (-math.cos(mid), -math.sin(mid), 0.0),
            )
    for x0, x1, y0, y1 in fillers:
        flat.append([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])
    for poly in flat:
        mesh.polygon([(x, y, z_top) for x, y in poly], (0.0, 0.0, 1.0))
        mesh.polygon([(x, y, z_bot) for x, y in reversed(poly)], (0.0, 0.0, -1.0))
    x0, x1, y0, y1 = extent
    mesh.polygon([(x0, y0, z_bot), (x1, y0, z_bot), (x1, y0, z_top), (x0, y0, z_top)])
    mesh.polygon([(x1, y1, z_bot), (x0, y1, z_bot), (x0, y1, z_top), (x1, y1, z_top)])
    mesh.polygon([(x1, y0, z_bot), (x1, y1, z_bot), (x1, y1, z_top), (x1, y0, z_top)])
    mesh.polygon([(x0, y1, z_bot), (x0, y0, z_bot), (x0, y0, z_top), (x0, y1, z_top)])
    return mesh


def dome_mesh(
    r: float, z0: float, cyl_h: float, flange_r: float, flange_h: float, slices: int
) -> Mesh:
    """A dome body (LED): a flange of radius ``flange_r`` and height ``flange_h`` from
    ``z0``, a cylinder of radius ``r`` up to ``z0 + cyl_h`` and a hemisphere on it."""
    mesh = Mesh()
    mesh.disc(0.0, flange_r, z0, slices, up=False)
    mesh.cylinder_side(flange_r, z0, z0 + flange_h, slices)
    mesh.disc(r, flange_r, z0 + flange_h, slices, up=True)
    mesh.cylinder_side(r, z0 + flange_h, z0 + cyl_h, slices)
    mesh.hemisphere(r, z0 + cyl_h, slices, max(2, slices // 4))
    return mesh
