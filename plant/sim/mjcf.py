"""The ONE MJCF of the plant, generated from a component card.

Both glues (the Python :class:`plant.Plant` and the native C FMU) load this
text, so every physical or visual decision lives here.

World frame and conventions (SI units, metres):

* The board lies flat, its top surface at ``z = 0`` in the ``board`` body
  frame; the nominal hole position ``h`` (the centre of the hole pattern on
  the top surface) is the world origin and the insertion direction is
  ``l = (0, 0, -1)``.  The ``board`` body is static; its ``body_pos`` carries
  the board-offset variation.
* The board is built from boxes: one rectangular cell per hole, each made of
  4 frame boxes and 4 diagonal boxes that leave an octagonal hole of inradius
  ``hole.diameter / 2`` (MuJoCo collides convex geoms only), and filler boxes
  around the cells.  The cameras see none of these boxes but a visual mesh of
  the solder mask with the same octagonal holes; copper pads/barrels, traces and
  a silkscreen outline are visual-only geoms (``contype = conaffinity = 0``).
* The TCP body ``tcp`` has three slide joints ``tcp_jx/jy/jz`` along the world
  axes, driven by the position actuators ``tcp_x/tcp_y/tcp_z``.  The joints'
  zero is the world origin, so ``ctrl = target TCP position`` in world
  coordinates, and ``qpos[0:3]`` is the TCP position.
* **TCP reference point**: the ``part`` body (child of ``tcp``, its
  ``body_pos`` carrying the grasp offset) has its origin at the centre of the
  pin pattern in the plane of the (unbent) pin tips.  With no grasp offset the
  TCP position *is* where the pin tips are: TCP at ``h`` means the tips touch
  the board top surface centred over the holes.
* Each pin ``k`` is its own body ``pin{k}`` (child of ``part``) whose origin
  is the pin root (``z = pins.length`` in the part frame); the pin geom hangs
  below it.  A bent pin is a rotation of that body about its root
  (``body_quat``).
* Geom groups: 0 the board's solder mask (green), 1 its copper and print
  (pads, traces, silkscreen), 2 the part and the gripper (pins, body,
  fingers), 3 hidden collision geometry (the board boxes, the seat and its
  stop); sites in 5.  Groups 0-2 are what MuJoCo shows by default (the FMU's
  ``mjv_defaultOption``); hiding groups in ``mjvOption.geomgroup`` renders the
  board or the part alone.
* Collision filtering: only the pins and the ``seat`` geom (an invisible stop
  under the component body at the standoff height) collide: the pins with the
  board boxes (pins ``contype=1 conaffinity=0``, board boxes
  ``contype=0 conaffinity=1``), the seat (``contype=2``) with ``seat_stop``,
  a hidden plate over the whole board (``conaffinity=2``).  Contacts are
  frictionless (``condim=1``: friction only served to jam pins in the corners
  between wall boxes), one per pair (multiccd off: the part cannot rotate),
  with a tight convex-collision tolerance (``ccd_tolerance`` 1e-9 m: the
  default 1e-6 is the size of the penetrations here and gave contact normals
  of the wrong sign).
* The mask, the copper (pads and barrels), traces and silkscreen are four mesh
  geoms (``mask``, ``copper``, ``traces``, ``silk``), the gripper's fingers one
  (``gripper``) and a dome body one (``body``), built by :mod:`plant.sim._meshes`:
  one geom each keeps the per-step kinematics cheap, and the renderer here
  (Mesa llvmpipe) pays per vertex and per draw call.  MuJoCo's own primitives
  (pins, cylinder and box bodies) are tessellated no finer than their
  silhouettes need (``quality numquads = 1, numstacks = 2``: with directional
  lights only, subdividing a flat face changes no pixel).

Sensors (``sensordata`` layout, see :func:`sensor_layout`):

* ``tcp_pos`` framepos of body ``tcp`` (world) — 3 values.
* ``force`` force sensor at site ``ft_site`` on ``part``, whose z axis is
  ``l``: component 2 is the force along ``l`` with which the part pushes
  into the board (positive while pressing) — 3 values.
* ``depth`` framepos of site ``tip_site`` (the part origin) in the frame of
  site ``board_top`` whose z axis is ``l``: component 2 is the insertion depth
  of the pin tips below the board top surface along ``l`` — 3 values.

Cameras ``cam0 .. cam{n-1}`` from the card's azimuths / elevation / distance
/ fovy look at ``h`` with zero roll; ``overview`` is a wide camera for
pictures only.  Lights ``key`` and ``fill`` (their ``light_diffuse`` carries
the lighting-gain variation) and a dim headlight; no shadows unless the card
asks; no multisampling.

Conditions (:mod:`plant.sim.conditions`) add elements only for the *features* a world
asks for (``build_mjcf(card, features)``; none: the MJCF above, unchanged):

* ``lights``: spot lights ``local0 ..`` (off until a capture places them); the copper and
  the pins more specular; and a grid overlay ``mask_fine`` of the solder mask round the
  hole, 0.5 um above it, of squares of :func:`fine_cell` (MuJoCo lights per vertex: a
  local light on a face with no vertex near it shows nothing), leaving out the pads.
* ``shadows``: the spot light ``shadow`` (``castshadow``) and a shadow map of
  :data:`plant.sim.conditions.SHADOW_MAP` texels.
* ``occluders``: per camera ``j`` four static bodies ``occ{j}_0 .. occ{j}_3`` (cable,
  finger, two tweezer prongs), each one box geom of the same name (group 2,
  ``contype = conaffinity = 0``), turned so that its axes are the crop's ``u``, ``v`` and
  the view ray, waiting beyond the far plane until a capture moves them into view.
* ``clutter``: the body ``clutter`` (child of ``board``) with one body ``clutter{k}`` per
  component of :func:`plant.sim.clutter.card_layout` (a visual geom, group 1, and a hidden
  collision box of class ``board``) and the meshes ``clutter_traces`` and ``clutter_silk``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from plant.sim import conditions as cond
from plant.sim._meshes import Mesh, dome_mesh, mask_mesh
from vsdata.camera import look_at
from vsdata.cards import Card
from vsdata.labels import error_directions, unit
from vsdata.types import FloatArray

TIMESTEP = 0.001
"""Physics step, seconds."""
TCP_MASS = 1.0
"""Mass of the moving TCP (kg); with the contact time constant it sets the contact stiffness."""
PART_MASS = 0.005
"""Mass of the part (kg), small so the force sensor reads the contact load."""
KP = 2.5e5
"""Position-actuator stiffness (N/m): natural frequency sqrt(KP / TCP_MASS) = 500 rad/s."""
KV = 2.0 * math.sqrt(KP * TCP_MASS)
"""Position-actuator damping (N s/m): critically damped."""
FORCE_LIMIT_FACTOR = 5.0
"""The actuators' force range is this times the card's contact force."""
CONTACT_SOLREF = (0.002, 1.0)
CONTACT_SOLIMP = (0.99, 0.999, 1e-5, 0.5, 2.0)
FRICTION = (0.3, 0.005, 0.0001)
BOARD_MARGIN = 0.040
"""Board extent beyond the hole cells, metres."""
TRACE_HEIGHT = 2e-6
SILK_HEIGHT = 3e-6
COPPER_THICKNESS = 5e-6
"""Height of the copper above the mask (visual only: real pads and mask are nearly level)."""
MASK_GREEN = (0.05, 0.36, 0.17, 1.0)
TRACE_GREEN = (0.12, 0.46, 0.22, 1.0)
COPPER = (0.86, 0.62, 0.32, 1.0)
SILK = (0.93, 0.93, 0.90, 1.0)
LIGHTS = {
    # name: (pos, dir, diffuse, specular, ambient)
    "key": (
        (0.05, -0.08, 0.5),
        (-0.1, 0.16, -1.0),
        (0.65, 0.65, 0.62),
        (0.3, 0.3, 0.3),
        (0.1,) * 3,
    ),
    "fill": ((-0.2, 0.1, 0.3), (0.67, -0.33, -1.0), (0.3, 0.3, 0.32), (0.0, 0.0, 0.0), (0.0,) * 3),
}
"""Scene lights; the lighting-gain variation scales their ``light_diffuse``."""
OVERVIEW = (-math.pi / 2 + 0.3, math.radians(40.0), 0.08, math.radians(30.0))
"""Overview camera: azimuth, elevation, distance, fovy."""
SENSOR_DIMS = {"tcp_pos": 3, "force": 3, "depth": 3}
"""Sensor names in ``sensordata`` order and their dimensions."""

_OCT = math.tan(math.pi / 8.0)  # tan(22.5 deg)
_Q_FLIP_X = "0 1 0 0"  # 180 deg about x: the site's z axis points along l = (0, 0, -1)


def _f(value: float) -> str:
    return f"{value:.12g}"


def _v(values: Iterable[float]) -> str:
    return " ".join(_f(v) for v in values)


def _quat_z(angle: float) -> str:
    return _v((math.cos(angle / 2.0), 0.0, 0.0, math.sin(angle / 2.0)))


@dataclass(frozen=True)
class _Box:
    """An axis-aligned (or z-rotated) box given by centre, half sizes and yaw."""

    centre: tuple[float, float, float]
    half: tuple[float, float, float]
    yaw: float = 0.0


def _aabox(x0: float, x1: float, y0: float, y1: float, z0: float, z1: float) -> _Box:
    return _Box(
        ((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2), ((x1 - x0) / 2, (y1 - y0) / 2, (z1 - z0) / 2)
    )


def _ring(
    cx: float, cy: float, r_in: float, r_out: float, z0: float, z1: float, sides: int
) -> list[_Box]:
    """Boxes whose union is a regular ``sides``-gon ring (inradii ``r_in`` and ``r_out``)."""
    half_t = r_out * math.tan(math.pi / sides) * 1.02
    boxes = []
    for k in range(sides):
        a = 2.0 * math.pi * k / sides
        rc = (r_in + r_out) / 2.0
        boxes.append(
            _Box(
                (cx + rc * math.cos(a), cy + rc * math.sin(a), (z0 + z1) / 2),
                ((r_out - r_in) / 2, half_t, (z1 - z0) / 2),
                a,
            )
        )
    return boxes


def hole_cell_boxes(
    cx: float, cy: float, hx: float, hy: float, radius: float, thickness: float
) -> list[_Box]:
    """The 8 collision boxes of one board cell ``[cx±hx] x [cy±hy]`` with an octagonal hole.

    Four frame boxes leave a square hole of half side ``radius``; four boxes
    rotated by 45 degrees cut its corners, so the hole is a regular octagon of
    inradius ``radius``.  Every box lies within the cell.
    """
    z0, z1 = -thickness, 0.0
    r = radius
    boxes = [
        _aabox(cx - hx, cx - r, cy - hy, cy + hy, z0, z1),
        _aabox(cx + r, cx + hx, cy - hy, cy + hy, z0, z1),
        _aabox(cx - r, cx + r, cy - hy, cy - r, z0, z1),
        _aabox(cx - r, cx + r, cy + r, cy + hy, z0, z1),
    ]
    depth = (math.sqrt(2.0) - 1.0) * r * 1.05  # radial extent: from the cut line past the corner
    half_t = r * _OCT * 1.2
    for k in range(4):
        a = math.pi / 4 + k * math.pi / 2
        rc = r + depth / 2
        boxes.append(
            _Box(
                (cx + rc * math.cos(a), cy + rc * math.sin(a), (z0 + z1) / 2),
                (depth / 2, half_t, thickness / 2),
                a,
            )
        )
    return boxes


@dataclass(frozen=True)
class BoardLayout:
    """Where the holes and the board cells are (board frame, metres)."""

    holes: FloatArray  # [n, 2] hole centres = pin positions
    cell_half: tuple[float, float]
    rows: tuple[tuple[float, float, float], ...]  # (y centre, x min, x max) of each row of cells
    extent: tuple[float, float, float, float]  # x0, x1, y0, y1 of the board


def board_layout(card: Card) -> BoardLayout:
    """The hole cells of the card's pin pattern and the board outline around them."""
    holes = card.pins.positions()
    ys = sorted({round(float(y), 9) for y in holes[:, 1]}, reverse=True)
    hx = card.pins.pitch / 2.0
    hy = card.pins.row_pitch / 2.0 if len(ys) > 1 else card.pins.pitch / 2.0
    radius = card.hole.diameter / 2.0
    need = 1.35 * radius
    if min(hx, hy) < need:
        from plant.errors import ModelBuildError

        raise ModelBuildError(
            f"card {card.name}: holes of {card.hole.diameter * 1e3:.3f} mm do not fit cells of"
            f" {2 * hx * 1e3:.3f} x {2 * hy * 1e3:.3f} mm (pitch / row pitch too small)"
        )
    rows = []
    for y in ys:
        xs = holes[np.isclose(holes[:, 1], y, atol=1e-9), 0]
        rows.append((y, float(xs.min()) - hx, float(xs.max()) + hx))
    x0 = min(r[1] for r in rows) - BOARD_MARGIN
    x1 = max(r[2] for r in rows) + BOARD_MARGIN
    y0 = min(ys) - hy - BOARD_MARGIN
    y1 = max(ys) + hy + BOARD_MARGIN
    return BoardLayout(holes, (hx, hy), tuple(rows), (x0, x1, y0, y1))


def board_boxes(card: Card) -> list[_Box]:
    """Every collision box of the board (cells around the holes and fillers)."""
    lay = board_layout(card)
    hx, hy = lay.cell_half
    t = card.hole.board_thickness
    boxes: list[_Box] = []
    for x, y in lay.holes:
        boxes += hole_cell_boxes(float(x), float(y), hx, hy, card.hole.diameter / 2.0, t)
    for rx0, rx1, ry0, ry1 in filler_rects(lay):
        boxes.append(_aabox(rx0, rx1, ry0, ry1, -t, 0.0))
    return boxes


def filler_rects(lay: BoardLayout) -> list[tuple[float, float, float, float]]:
    """The board outside the hole cells as rectangles ``(x0, x1, y0, y1)``: beside each row
    of cells, above the top row and below the bottom one."""
    hy = lay.cell_half[1]
    x0, x1, y0, y1 = lay.extent
    out = []
    for yc, xmin, xmax in lay.rows:
        out.append((x0, xmin, yc - hy, yc + hy))
        out.append((xmax, x1, yc - hy, yc + hy))
    top = max(r[0] for r in lay.rows) + hy
    bottom = min(r[0] for r in lay.rows) - hy
    out.append((x0, x1, top, y1))
    out.append((x0, x1, y0, bottom))
    return out


def camera_poses(card: Card) -> list[tuple[str, FloatArray, FloatArray]]:
    """Nominal cameras ``(name, position, world-from-camera rotation in MuJoCo axes)``.

    MuJoCo cameras look along their -z axis with +y up; the OpenCV rotation of
    :func:`vsdata.camera.look_at` has columns (right, down, forward).
    """
    out = []
    cams = card.cameras
    w, h = cams.image_size
    for j, az in enumerate(cams.azimuths):
        out.append(_pose(f"cam{j}", az, cams.elevation, cams.distance, cams.fovy, w, h))
    return out


def _pose(
    name: str, az: float, el: float, dist: float, fovy: float, w: int, h: int
) -> tuple[str, FloatArray, FloatArray]:
    pos = dist * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    cam = look_at(name, pos, np.zeros(3), w, h, fovy)
    rot_mj = cam.rotation @ np.diag([1.0, -1.0, -1.0])
    return name, pos, rot_mj


def sensor_layout() -> dict[str, tuple[int, int]]:
    """``{sensor name: (address in sensordata, dimension)}``."""
    out, adr = {}, 0
    for name, dim in SENSOR_DIMS.items():
        out[name] = (adr, dim)
        adr += dim
    return out


class _Xml:
    def __init__(self) -> None:
        self.lines: list[str] = []
        self.depth = 0

    def open(self, tag: str, **attrs: str) -> None:
        self.lines.append("  " * self.depth + f"<{tag}{_attrs(attrs)}>")
        self.depth += 1

    def close(self, tag: str) -> None:
        self.depth -= 1
        self.lines.append("  " * self.depth + f"</{tag}>")

    def leaf(self, tag: str, **attrs: str) -> None:
        self.lines.append("  " * self.depth + f"<{tag}{_attrs(attrs)}/>")

    def box(self, b: _Box, **attrs: str) -> None:
        extra = {"quat": _quat_z(b.yaw)} if b.yaw else {}
        self.leaf("geom", type="box", pos=_v(b.centre), size=_v(b.half), **extra, **attrs)

    def text(self) -> str:
        return "\n".join(self.lines) + "\n"


def _attrs(attrs: dict[str, str]) -> str:
    return "".join(f' {k.rstrip("_")}="{v}"' for k, v in attrs.items())


def _rgba(c: tuple[float, ...]) -> str:
    return _v(c)


def occluder_frames(card: Card) -> list[cond.OccluderFrame]:
    """Per camera, the frame its occluders are placed in (nominal camera, nominal hole)."""
    out = []
    h = np.zeros(3)
    l_dir = np.array([0.0, 0.0, -1.0])
    for _, pos, _ in camera_poses(card):
        u = error_directions(l_dir, h, pos[None, :])[0]
        view = unit(h - pos)
        down = unit(np.cross(view, u))
        out.append(
            cond.OccluderFrame(
                c=_t3(pos),
                h=_t3(h),
                u=_t3(u),
                v=_t3(down),
                w=_t3(view),
                side=card.cameras.crop_side,
            )
        )
    return out


def _t3(v: Iterable[float]) -> tuple[float, float, float]:
    a, b, c = (float(x) for x in v)
    return (a, b, c)


def fine_cell(card: Card) -> float:
    """Side of the squares of the ``lights`` condition's mask overlay (m): a 16th of the crop
    (LED: 0.5 mm; a local light's cone is ~30 mm across at the board).  The overlay costs
    more than its triangles: its fragments are shaded on top of the mask's (LED, two 160 px
    cameras: +1.1 ms at a 16th, +3.6 ms at a 24th, against 1.3 ms for the clean scene)."""
    return card.cameras.crop_side / 16.0


def build_mjcf(card: Card, features: Iterable[str] = ()) -> str:
    """The MJCF text of the plant for ``card`` (see the module docstring for its conventions),
    with the elements of the condition ``features`` (see
    :meth:`plant.sim.conditions.World.features`)."""
    feats = frozenset(features)
    unknown = feats - set(cond.MJCF_FEATURES)
    if unknown:
        from plant.errors import ModelBuildError

        raise ModelBuildError(f"unknown MJCF features {sorted(unknown)}")
    x = _Xml()
    cams = card.cameras
    force_limit = FORCE_LIMIT_FACTOR * card.robot.contact_force
    x.open("mujoco", model=f"pegvs_{card.name}")
    x.leaf("compiler", angle="radian", autolimits="true", inertiafromgeom="false")
    x.open(
        "option",
        timestep=_f(TIMESTEP),
        gravity="0 0 0",
        integrator="implicitfast",
        cone="pyramidal",
        solver="Newton",
        iterations="50",
        tolerance="1e-10",
        ccd_tolerance="1e-9",
        ccd_iterations="50",
    )
    x.leaf("flag", warmstart="enable", multiccd="disable")
    x.close("option")
    x.leaf("size", memory="8M")
    x.leaf("statistic", extent="0.3", center="0 0 0")
    x.open("visual")
    # Primitives as few vertices as their silhouettes need (the renderer's cost is per vertex;
    # every light is directional, so subdividing flat faces changes no pixel).
    x.leaf(
        "quality",
        offsamples="0",
        shadowsize="4096"
        if cams.shadows
        else (str(cond.SHADOW_MAP) if "shadows" in feats else "0"),
        numquads="1",
        numstacks="2",
    )
    x.leaf("global", offwidth="1280", offheight="1024")
    x.leaf("map", znear="0.15", zfar="4")
    x.leaf(
        "headlight", active="1", ambient="0.25 0.25 0.25", diffuse="0.2 0.2 0.2", specular="0 0 0"
    )
    x.close("visual")

    x.open("default")
    x.leaf("geom", contype="0", conaffinity="0", group="1")
    x.open("default", class_="board")
    x.leaf(
        "geom",
        contype="0",
        conaffinity="1",
        group="3",
        material="mask",
        condim="1",
        friction=_v(FRICTION),
        solref=_v(CONTACT_SOLREF),
        solimp=_v(CONTACT_SOLIMP),
    )
    x.close("default")
    x.open("default", class_="hard")
    x.leaf(
        "geom",
        contype="1",
        conaffinity="0",
        group="2",
        condim="1",
        friction=_v(FRICTION),
        solref=_v(CONTACT_SOLREF),
        solimp=_v(CONTACT_SOLIMP),
    )
    x.close("default")
    x.open("default", class_="visual")
    x.leaf("geom", contype="0", conaffinity="0", group="1")
    x.close("default")
    x.open("default", class_="partvis")
    x.leaf("geom", contype="0", conaffinity="0", group="2")
    x.close("default")
    x.close("default")

    x.open("asset")
    x.leaf("material", name="mask", rgba=_rgba(MASK_GREEN), specular="0.35", shininess="0.6")
    x.leaf("material", name="trace", rgba=_rgba(TRACE_GREEN), specular="0.35", shininess="0.6")
    glare = "lights" in feats  # pads and pins specular, so that glare moves with the lights
    copper_spec, pin_spec = ("1", "1") if glare else ("0.7", "0.8")
    x.leaf(
        "material",
        name="copper",
        rgba=_rgba(COPPER),
        specular=copper_spec,
        shininess="0.9" if glare else "0.8",
    )
    x.leaf("material", name="silk", rgba=_rgba(SILK), specular="0.1", shininess="0.1")
    x.leaf(
        "material",
        name="pin",
        rgba=_rgba(card.pins.colour),
        specular=pin_spec,
        shininess="0.95" if glare else "0.9",
    )
    if "occluders" in feats:
        for kind, rgba in zip(cond.OCCLUDER_KINDS, cond.OCCLUDER_RGBA, strict=True):
            spec = "0.9" if kind == "tweezer" else "0.2"
            x.leaf("material", name=f"occ_{kind}", rgba=_rgba(rgba), specular=spec)
    extra_meshes: dict[str, Mesh] = {}
    if "lights" in feats:
        extra_meshes["mask_fine"] = _fine_mask(card)
    if "clutter" in feats:
        extra_meshes.update(_clutter_meshes(card))
    x.leaf("material", name="body", rgba=_rgba(card.body.colour), specular="0.3", shininess="0.5")
    x.leaf("material", name="gripper", rgba="0.25 0.26 0.28 1", specular="0.2", shininess="0.3")
    for name, mesh in (
        *_board_meshes(card).items(),
        *_part_meshes(card).items(),
        *extra_meshes.items(),
    ):
        x.leaf("mesh", name=name, **mesh.attributes(), inertia="shell")
    x.close("asset")

    x.open("worldbody")
    for name, (pos, direction, diffuse, specular, ambient) in LIGHTS.items():
        x.leaf(
            "light",
            name=name,
            pos=_v(pos),
            dir=_v(direction),
            directional="true",
            diffuse=_v(diffuse),
            specular=_v(specular),
            ambient=_v(ambient),
            castshadow="true" if cams.shadows else "false",
        )
    if "lights" in feats:
        for i in range(cond.LOCAL_LIGHTS):
            x.leaf(
                "light",
                name=f"local{i}",
                pos="0 0 0.1",
                dir="0 0 -1",
                directional="false",
                active="false",
                cutoff=_f(cond.LOCAL_LIGHT_CUTOFF),
                exponent="2",
                attenuation="1 0 0",
                diffuse="0 0 0",
                specular="0 0 0",
                ambient="0 0 0",
                castshadow="false",
            )
    if "shadows" in feats:
        x.leaf(
            "light",
            name="shadow",
            pos=_v((0.0, 0.0, cond.SHADOW_DISTANCE)),
            dir="0 0 -1",
            directional="false",
            active="false",
            cutoff=_f(cond.SHADOW_CUTOFF),
            exponent="0",
            attenuation="1 0 0",
            diffuse="0 0 0",
            specular="0 0 0",
            ambient="0 0 0",
            castshadow="true",
        )
    w, h = cams.image_size
    for cam_name, cam_pos, rot in camera_poses(card):
        x.leaf(
            "camera",
            name=cam_name,
            pos=_v(cam_pos),
            xyaxes=_v(list(rot[:, 0]) + list(rot[:, 1])),
            fovy=_f(math.degrees(cams.fovy)),
            resolution=f"{w} {h}",
        )
    az, el, dist, fovy = OVERVIEW
    _, ov_pos, rot = _pose("overview", az, el, dist, fovy, 640, 480)
    x.leaf(
        "camera",
        name="overview",
        pos=_v(ov_pos),
        xyaxes=_v(list(rot[:, 0]) + list(rot[:, 1])),
        fovy=_f(math.degrees(fovy)),
    )
    _board(x, card, feats)
    _tcp(x, card, force_limit)
    if "occluders" in feats:
        _occluders(x, card)
    x.close("worldbody")

    x.open("actuator")
    for axis in "xyz":
        x.leaf(
            "position",
            name=f"tcp_{axis}",
            joint=f"tcp_j{axis}",
            kp=_f(KP),
            kv=_f(KV),
            forcerange=_v((-force_limit, force_limit)),
        )
    x.close("actuator")

    x.open("sensor")
    x.leaf("framepos", name="tcp_pos", objtype="body", objname="tcp")
    x.leaf("force", name="force", site="ft_site")
    x.leaf(
        "framepos",
        name="depth",
        objtype="site",
        objname="tip_site",
        reftype="site",
        refname="board_top",
    )
    x.close("sensor")
    x.close("mujoco")
    return x.text()


def _board_meshes(card: Card) -> dict[str, Mesh]:
    """The board's solder mask, copper (pads and barrels), traces and silkscreen as four meshes.

    Traces and silkscreen are their top faces only: their sides stand 2-3 um above the mask,
    far below a pixel.
    """
    lay = board_layout(card)
    t = card.hole.board_thickness
    r_hole = card.hole.diameter / 2.0
    r_pad = card.hole.pad_diameter / 2.0
    mask = mask_mesh(
        [(float(hx), float(hy)) for hx, hy in lay.holes],
        lay.cell_half,
        r_hole,
        filler_rects(lay),
        lay.extent,
        t,
    )
    copper, trace, silk = Mesh(), Mesh(), Mesh()
    for k, (hx, hy) in enumerate(lay.holes):
        # The barrel sits 2 um inside the collision octagon so the copper hides its walls.
        copper.pad(float(hx), float(hy), r_hole - 2e-6, r_pad, -t, COPPER_THICKNESS)
        # A trace leaving each pad, alternately up and down the board, under the mask.
        sign = 1.0 if k % 2 == 0 else -1.0
        y_a = float(hy) + sign * r_pad * 0.8
        y_b = float(hy) + sign * (r_pad + 4e-3)
        lo, hi = min(y_a, y_b), max(y_a, y_b)
        b = _aabox(float(hx) - 2e-4, float(hx) + 2e-4, lo, hi, -0.2e-3, TRACE_HEIGHT)
        trace.top(b.centre, b.half, b.yaw)
    for b in _silkscreen(card):
        silk.top(b.centre, b.half, b.yaw)
    return {"mask": mask, "copper": copper, "traces": trace, "silk": silk}


def _board(x: _Xml, card: Card, feats: frozenset[str] = frozenset()) -> None:
    x.open("body", name="board", pos="0 0 0")
    x.leaf("site", name="board_top", pos="0 0 0", quat=_Q_FLIP_X, size="0.0005", group="5")
    for i, b in enumerate(board_boxes(card)):
        x.box(b, name=f"board{i}", class_="board")
    # The seat's stop: one plate over the whole board that only the seat collides with
    # (one contact pair instead of one per board box when the part is fully seated).
    x0, x1, y0, y1 = board_layout(card).extent
    x.box(
        _aabox(x0, x1, y0, y1, -card.hole.board_thickness, 0.0),
        name="seat_stop",
        class_="board",
        conaffinity="2",
        group="3",
        rgba="0 0 0 0",
    )
    # What the cameras see of the board: the mask (group 0) and its copper and print (group 1).
    if "lights" in feats:
        # drawn before the mask it lies on, so that the mask's fragments under it fail the
        # depth test early instead of being shaded twice (llvmpipe pays per fragment too)
        x.leaf(
            "geom",
            name="mask_fine",
            type="mesh",
            mesh="mask_fine",
            class_="visual",
            material="mask",
            group="0",
        )
    x.leaf(
        "geom", name="mask", type="mesh", mesh="mask", class_="visual", material="mask", group="0"
    )
    for name, material in (("copper", "copper"), ("traces", "trace"), ("silk", "silk")):
        x.leaf("geom", name=name, type="mesh", mesh=name, class_="visual", material=material)
    if "clutter" in feats:
        _clutter(x, card)
    x.close("body")


FINE_LIFT = 0.5e-6
"""Height of the ``lights`` condition's mask overlay above the mask (below the traces)."""


def _fine_mask(card: Card) -> Mesh:
    """The solder mask round the hole as a grid of squares of :func:`fine_cell`, without the
    squares that come within a pad's radius plus a square of a hole (the coarse mask under
    it shows there)."""
    cell = fine_cell(card)
    holes = board_layout(card).holes
    reach = 0.75 * card.cameras.crop_side + float(np.max(np.abs(holes))) + cell
    n = math.ceil(reach / cell)
    keep = card.hole.pad_diameter / 2.0 + cell
    mesh = Mesh()
    index: dict[tuple[int, int], int] = {}

    def vertex(i: int, j: int) -> int:
        if (i, j) not in index:
            index[(i, j)] = len(mesh.vertices)
            mesh.vertices.append((i * cell, j * cell, FINE_LIFT))
            mesh.normals.append((0.0, 0.0, 1.0))
        return index[(i, j)]

    for i in range(-n, n):
        for j in range(-n, n):
            cx, cy = (i + 0.5) * cell, (j + 0.5) * cell
            d = np.hypot(holes[:, 0] - cx, holes[:, 1] - cy)
            if float(d.min()) < keep:
                continue
            a, b, c, e = vertex(i, j), vertex(i + 1, j), vertex(i + 1, j + 1), vertex(i, j + 1)
            mesh.faces += [(a, b, c), (a, c, e)]
    return mesh


def _clutter_meshes(card: Card) -> dict[str, Mesh]:
    """The clutter's traces and silkscreen text (top faces), and a dome mesh per dome part."""
    from plant.sim.clutter import card_layout

    lay = card_layout(card)
    traces, silk = Mesh(), Mesh()
    for s in lay.traces:
        traces.top((s.x, s.y, TRACE_HEIGHT - 1e-6), (s.hx, s.hy, 1e-6), s.yaw)
    for s in lay.silk:
        silk.top((s.x, s.y, SILK_HEIGHT - 1e-6), (s.hx, s.hy, 1e-6), s.yaw)
    out = {"clutter_traces": traces, "clutter_silk": silk}
    for k, comp in enumerate(lay.components):
        if comp.part.shape == "dome":
            r = comp.part.size[0] / 2
            cyl_h = max(comp.part.size[2] - r, 1e-4)
            out[f"clutter_dome{k}"] = dome_mesh(r, 0.0, cyl_h, 1.16 * r, 1.0e-3, DOME_SLICES)
    return out


def _clutter(x: _Xml, card: Card) -> None:
    """The ``clutter`` body: the components of :func:`plant.sim.clutter.card_layout`."""
    from plant.sim.clutter import card_layout

    lay = card_layout(card)
    x.open("body", name="clutter", pos="0 0 0")
    for name, material in (("clutter_traces", "trace"), ("clutter_silk", "silk")):
        x.leaf("geom", name=name, type="mesh", mesh=name, class_="visual", material=material)
    for k, comp in enumerate(lay.components):
        sx, sy, sz = comp.part.size
        x.open("body", name=f"clutter{k}", pos=_v((comp.x, comp.y, 0.0)), quat=_quat_z(comp.yaw))
        rgba = _rgba(comp.part.colour)
        vis = {"class_": "visual", "rgba": rgba}
        if comp.part.shape == "box":
            x.box(_aabox(-sx / 2, sx / 2, -sy / 2, sy / 2, 0.0, sz), name=f"clutter{k}_body", **vis)
        elif comp.part.shape == "cylinder":
            x.leaf(
                "geom",
                name=f"clutter{k}_body",
                type="cylinder",
                size=_v((sx / 2, sz / 2)),
                pos=_v((0.0, 0.0, sz / 2)),
                **vis,
            )
        else:
            x.leaf("geom", name=f"clutter{k}_body", type="mesh", mesh=f"clutter_dome{k}", **vis)
        x.box(
            _aabox(-sx / 2, sx / 2, -sy / 2, sy / 2, 0.0, sz),
            name=f"clutter{k}_hit",
            class_="board",
            rgba="0 0 0 0",
        )
        x.close("body")
    x.close("body")


def _occluders(x: _Xml, card: Card) -> None:
    """Per camera the four occluder boxes, turned to the crop's axes, waiting out of view."""
    import mujoco

    for j, frame in enumerate(occluder_frames(card)):
        mat = np.array([frame.u, frame.v, frame.w]).T.reshape(9)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, mat)
        for s in range(cond.OCCLUDER_SLOTS):
            kind = cond.OCCLUDER_KINDS[min(s, 2)]
            x.open("body", name=f"occ{j}_{s}", pos=_v(cond.OCCLUDER_AWAY), quat=_v(quat))
            x.leaf(
                "geom",
                name=f"occ{j}_{s}",
                type="box",
                size="0.001 0.001 0.0005",
                contype="0",
                conaffinity="0",
                group="2",
                material=f"occ_{kind}",
            )
            x.close("body")


def _silkscreen(card: Card) -> list[_Box]:
    """The component outline printed on the board (a rectangle or a 24-gon), 0.15 mm wide."""
    sx, sy, _ = card.body.size
    width, z0, z1 = 0.25e-3, -0.2e-3, SILK_HEIGHT
    gap = 0.35e-3
    if card.body.shape == "box":
        ax, ay = sx / 2 + gap, sy / 2 + gap
        return [
            _aabox(-ax - width, ax + width, ay, ay + width, z0, z1),
            _aabox(-ax - width, ax + width, -ay - width, -ay, z0, z1),
            _aabox(-ax - width, -ax, -ay, ay, z0, z1),
            _aabox(ax, ax + width, -ay, ay, z0, z1),
        ]
    r = max(sx, sy) / 2 * (1.16 if card.body.shape == "dome" else 1.0) + gap
    return _ring(0.0, 0.0, r, r + width, z0, z1, 24)


def _tcp(x: _Xml, card: Card, force_limit: float) -> None:
    pins = card.pins
    body = card.body
    length = pins.length
    sx, sy, _ = body.size
    x.open("body", name="tcp", pos="0 0 0")
    x.leaf("inertial", pos="0 0 0", mass=_f(TCP_MASS), diaginertia="1e-3 1e-3 1e-3")
    for axis, vec in (("x", "1 0 0"), ("y", "0 1 0"), ("z", "0 0 1")):
        x.leaf("joint", name=f"tcp_j{axis}", type="slide", axis=vec)
    x.leaf(
        "geom", name="gripper", type="mesh", mesh="gripper", class_="partvis", material="gripper"
    )
    x.open("body", name="part", pos="0 0 0")
    x.leaf("inertial", pos=_v((0, 0, length)), mass=_f(PART_MASS), diaginertia="1e-6 1e-6 1e-6")
    x.leaf("site", name="ft_site", pos="0 0 0", quat=_Q_FLIP_X, size="0.0005", group="5")
    x.leaf("site", name="tip_site", pos="0 0 0", size="0.0005", group="5")
    for k, (px, py) in enumerate(pins.positions()):
        x.open("body", name=f"pin{k}", pos=_v((px, py, length)))
        x.leaf("inertial", pos=_v((0, 0, -length / 2)), mass="1e-5", diaginertia="1e-9 1e-9 1e-9")
        x.leaf(
            "geom",
            name=f"pin{k}",
            type="cylinder",
            size=_v((pins.diameter / 2, length / 2)),
            pos=_v((0, 0, -length / 2)),
            class_="hard",
            material="pin",
        )
        x.close("body")
    # The seat: an invisible stop at the standoff height under the body.
    seat_z = length - body.standoff
    x.box(
        _aabox(-sx / 2, sx / 2, -sy / 2, sy / 2, seat_z, seat_z + 0.2e-3),
        name="seat",
        class_="hard",
        contype="2",
        group="3",
        rgba="0 0 0 0",
    )
    _component_body(x, card)
    x.close("body")
    x.close("body")


def _fingers(card: Card) -> list[_Box]:
    """The gripper's two fingers, clamping the body along its narrower horizontal side."""
    length = card.pins.length
    sx, sy, sz = card.body.size
    clamp_y = sy <= sx
    reach = (sy if clamp_y else sx) / 2
    finger_w = min(0.5 * (sx if clamp_y else sy), 6e-3) / 2
    z_lo = length + 0.5 * sz
    z_hi = length + sz + 15e-3
    out = []
    for s in (-1.0, 1.0):
        c = s * (reach + 1.0e-3 + 0.15e-3)
        if clamp_y:
            out.append(_aabox(-finger_w, finger_w, c - 1e-3, c + 1e-3, z_lo, z_hi))
        else:
            out.append(_aabox(c - 1e-3, c + 1e-3, -finger_w, finger_w, z_lo, z_hi))
    return out


DOME_SLICES = 28
"""Segments around the dome body's mesh (MuJoCo's own primitives use 28 too)."""


def _part_meshes(card: Card) -> dict[str, Mesh]:
    """The gripper's fingers as one mesh, and the dome body (flange, cylinder, hemisphere)."""
    gripper = Mesh()
    for b in _fingers(card):
        gripper.box(b.centre, b.half, b.yaw)
    out = {"gripper": gripper}
    body = card.body
    if body.shape == "dome":
        r = body.size[0] / 2
        cyl_h = max(body.size[2] - r, 1e-4)
        out["dome"] = dome_mesh(r, card.pins.length, cyl_h, 1.16 * r, 1.0e-3, DOME_SLICES)
    return out


def _component_body(x: _Xml, card: Card) -> None:
    """Visual geoms of the component body: box / cylinder / dome with a few details."""
    body = card.body
    z0 = card.pins.length
    sx, sy, sz = body.size
    vis = {"class_": "partvis", "material": "body"}
    if body.shape == "box":
        x.box(_aabox(-sx / 2, sx / 2, -sy / 2, sy / 2, z0, z0 + sz), name="body", **vis)
        # A darker inset on top (the housing opening / the connector's insulator).
        dark = (*(0.35 * c for c in body.colour[:3]), 1.0)
        x.box(
            _aabox(-0.4 * sx, 0.4 * sx, -0.22 * sy, 0.22 * sy, z0 + sz, z0 + sz + 50e-6),
            name="body_top",
            class_="partvis",
            rgba=_rgba(dark),
        )
        return
    r = sx / 2
    if body.shape == "cylinder":
        x.leaf(
            "geom",
            name="body",
            type="cylinder",
            size=_v((r, sz / 2)),
            pos=_v((0, 0, z0 + sz / 2)),
            **vis,
        )
        x.leaf(
            "geom",
            name="body_vent",
            type="cylinder",
            size=_v((0.8 * r, 30e-6)),
            pos=_v((0, 0, z0 + sz)),
            class_="partvis",
            rgba="0.75 0.76 0.78 1",
        )
        # Polarity stripe facing the cameras (-y side).
        x.box(
            _Box((0.0, -(r - 0.02e-3), z0 + sz / 2), (0.3 * r, 0.05e-3, sz / 2 * 0.98)),
            name="body_stripe",
            class_="partvis",
            rgba="0.82 0.82 0.84 1",
        )
        return
    # dome: flange, cylinder and hemispherical top in one mesh (see _part_meshes)
    x.leaf("geom", name="body", type="mesh", mesh="dome", **vis)
