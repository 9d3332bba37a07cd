"""Conditions: named disturbances of the plant, their worlds, and the draws of every capture.

A card's ``[conditions]`` (:class:`vsdata.cards.ConditionRanges`) gives each condition's
range; a *world* gives each condition a *strength*, a fraction of that range.

=============  ====================================================================
condition      what the plant does (drawn per insertion unless said otherwise)
=============  ====================================================================
``yaw``        the part turns in the gripper about ``l`` by up to the range
``tilt``       the part tilts about an in-plane axis (uniform direction) by up to it
``height``     the board sits higher or lower along ``l`` by up to the range
``lights``     per capture: :data:`LOCAL_LIGHTS` extra spot lights move round the hole
               and change intensity (up to the range); pads and pins are specular and
               the board is tessellated finer so that their light falls where it shines
``shadows``    a shadow-casting key light from a drawn direction, of up to the range's
               intensity
``noise``      per capture and camera: read and shot noise, gain jitter and defocus,
               applied to the rendered image before it is cropped (:func:`apply_noise`)
``occluders``  per capture and camera: with probability :data:`OCCLUDER_PRESENT` a
               cable, a second finger or a tweezer tip between the camera and the hole,
               covering up to the range as a fraction of the crop; visual only
``clutter``    up to the range of components taken from the other cards' bodies around
               the hole, with traces and silkscreen text (:mod:`plant.sim.clutter`);
               they collide like the board
=============  ====================================================================

Worlds (:func:`parse_world`):

* ``none`` — every strength 0: the clean world of the first Table I (the MJCF is then
  exactly the one without conditions);
* ``default`` — every strength 1, each value drawn *within* the card's range: a realistic
  cell, the default of every command that simulates;
* ``all`` — every condition *at* its card maximum (``extreme``): yaw and height at
  ``+-range`` (sign drawn), tilt of the full angle, every local light, the shadow light
  and the noise at full strength, an occluder in every capture of every camera covering
  the full fraction, the whole clutter;
* a list ``lights,occluders:0.5`` — those conditions at those strengths (default 1),
  drawn within ``strength x range``, the others off; it may start with a named world
  whose strengths it changes (``default,occluders:0``).

Strengths lie in ``[0, 1]``; an unknown name, a strength out of range or a condition
given twice raise :class:`plant.errors.ConditionsError` (the CLIs: one line, exit 2).

Draws.  What is drawn per insertion comes with the plant's variation
(:func:`sample_conditions`, from the insertion seed, kept in
:class:`plant.sim.variation.Variation`).  What changes per *capture* — the local lights,
the occluders, the noise — comes from one counter-based generator, a pure function of
``(insertion seed, capture index, stream, k)`` that the C FMU implements too
(``plant/fmu/c/pegvs_conditions.c``)::

    mix64(z)        = splitmix64's finaliser: z ^= z >> 30; z *= 0xBF58476D1CE4E5B9;
                      z ^= z >> 27; z *= 0x94D049BB133111EB; z ^= z >> 31   (mod 2^64)
    key(s, c, t)    = mix64(mix64(mix64(s ^ SALT) + (c + 1) G) + (t + 1) G),  G = 0x9E3779B97F4A7C15
    draw(key, k)    = mix64(key + (k + 1) G)
    uniform(key, k) = (draw(key, k) >> 11) * 2^-53          in [0, 1)

A *capture* is one state of the plant seen by the cameras: the capture index counts the
states rendered since the last reset (a render of the same state again is the same
capture, with the same draws).  Every value below is computed with plain IEEE double
operations in the same order in both languages (the FMU is built with
``-ffp-contract=off``; sines and cosines are libm's on both sides), and the image noise
in integers, so the FMU's crops equal the Python plant's bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from plant.errors import ConditionsError
from vsdata.cards import Card, ConditionRanges

CONDITIONS = ("yaw", "tilt", "height", "lights", "shadows", "noise", "occluders", "clutter")
"""Every condition, in the order of :attr:`World.strengths`."""
PER_CAPTURE = ("lights", "noise", "occluders")
"""Conditions drawn anew for every capture."""
NAMED_WORLDS = ("none", "default", "all")
DEFAULT_WORLD = "default"
"""The world every command that simulates uses unless told otherwise."""
MJCF_FEATURES = ("lights", "shadows", "occluders", "clutter")
"""Conditions that add elements to the MJCF (the others are model-field writes only)."""

# --- the geometry of the conditions (one place; the FMU gets them through its pegvs.cfg) ---
LOCAL_LIGHTS = 2
"""Extra local (spot) lights of the ``lights`` condition."""
LOCAL_LIGHT_ELEVATION = (math.radians(25.0), math.radians(75.0))
LOCAL_LIGHT_DISTANCE = (0.04, 0.12)
"""Each local light: azimuth uniform, elevation and distance (m) from the hole uniform here."""
LOCAL_LIGHT_CUTOFF = 35.0
"""Spot cone half-angle of the local lights (degrees); they point at the nominal hole."""
SHADOW_ELEVATION = (math.radians(40.0), math.radians(70.0))
SHADOW_DISTANCE = 0.15
"""The shadow light: azimuth uniform, elevation uniform here, this far from the hole (m)."""
SHADOW_CUTOFF = 12.0
SHADOW_MAP = 1024
"""Shadow-map size (texels) when shadows are drawn: the spot's cone of 12 deg at 0.15 m
puts ~0.06 mm on a texel at the hole.  MuJoCo renders the map again for every camera image
and llvmpipe pays per texel: 2048 texels and 20 deg cost 44 ms per capture of two 160 px
cameras, 1024 and 12 deg ~16 ms, the clean world's render ~2 ms (bench/conditions.py)."""
OCCLUDER_PRESENT = 0.5
"""Probability that an occluder is in a camera's view at a capture (``all``: 1)."""
OCCLUDER_KINDS = ("cable", "finger", "tweezer")
OCCLUDER_PLANE = (0.35, 0.65)
"""An occluder lies at this fraction (uniform) of the way from the hole to the camera."""
OCCLUDER_DEPTH = (0.4, 1.0)
"""How far a tweezer tip reaches into the crop, as a fraction of its side (uniform)."""
OCCLUDER_THICKNESS = 1e-3
"""Thickness of an occluder's boxes along the view ray (m)."""
OCCLUDER_SLOTS = 4
"""Boxes per camera: the cable, the finger and the tweezer's two prongs."""
OCCLUDER_AWAY = (0.0, 0.0, -5.0)
"""Where an occluder's box waits while it is out of view (beyond the cameras' far plane)."""
OCCLUDER_RGBA = (
    (0.06, 0.06, 0.07, 1.0),  # cable: black insulation
    (0.20, 0.35, 0.75, 1.0),  # finger: a blue nitrile glove
    (0.70, 0.71, 0.73, 1.0),  # tweezer: steel
)
CLUTTER_HIDE = 1.0
"""An absent clutter component is moved this far (m) below the board."""
PIXEL_STREAM0 = 16
STREAM_LIGHTS, STREAM_OCCLUDERS, STREAM_NOISE = 1, 2, 3
"""Streams of the per-capture generator; camera ``j``'s pixels use ``PIXEL_STREAM0 + j``."""

MASK64 = (1 << 64) - 1
GOLDEN = 0x9E3779B97F4A7C15
SALT = 0x7065677673434E44  # "pegvsCND"
_M1, _M2 = 0xBF58476D1CE4E5B9, 0x94D049BB133111EB
TAU = 6.283185307179586  # 2 pi as the double both languages write


# --- worlds -------------------------------------------------------------------------------


@dataclass(frozen=True)
class World:
    """Strengths (fractions of the card's ranges, in ``[0, 1]``) of every condition."""

    name: str
    strengths: tuple[float, ...]  # one per CONDITIONS
    extreme: bool = False  # values at strength x range instead of drawn within it

    def strength(self, condition: str) -> float:
        """The strength of ``condition``."""
        return self.strengths[CONDITIONS.index(condition)]

    @property
    def active(self) -> tuple[str, ...]:
        """The conditions with a strength above zero."""
        return tuple(c for c, s in zip(CONDITIONS, self.strengths, strict=True) if s > 0)

    def features(self, card: Card) -> frozenset[str]:
        """The MJCF elements this world needs for ``card``: the conditions of
        :data:`MJCF_FEATURES` with a strength and a card range above zero."""
        return frozenset(c for c in MJCF_FEATURES if self.strength(c) > 0 and _range(card, c) > 0)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready form."""
        return {
            "name": self.name,
            "strengths": dict(zip(CONDITIONS, self.strengths, strict=True)),
            "extreme": self.extreme,
        }

    @classmethod
    def from_dict(cls, data: dict[str, object] | None) -> World:
        """Inverse of :meth:`to_dict` (``None``: the clean world)."""
        if data is None:
            return NONE
        strengths = data.get("strengths", {})
        if not isinstance(strengths, dict):
            raise ConditionsError(f"a world's strengths must be a table, got {strengths!r}")
        unknown = sorted(set(strengths) - set(CONDITIONS))
        if unknown:
            raise ConditionsError(f"unknown condition {unknown[0]!r}")
        return cls(
            name=str(data.get("name", "custom")),
            strengths=tuple(float(strengths.get(c, 0.0)) for c in CONDITIONS),
            extreme=bool(data.get("extreme", False)),
        )


NONE = World("none", (0.0,) * len(CONDITIONS))
DEFAULT = World("default", (1.0,) * len(CONDITIONS))
ALL = World("all", (1.0,) * len(CONDITIONS), extreme=True)
_NAMED = {"none": NONE, "default": DEFAULT, "all": ALL}


def _range(card: Card, condition: str) -> float:
    r = card.conditions
    if condition == "noise":
        n = r.noise
        return max(n.read, n.shot, n.gain, n.defocus)
    return float(getattr(r, condition))


def parse_world(text: str | World) -> World:
    """The world of ``text``: ``none``, ``default``, ``all`` or a list of
    ``condition[:strength]`` (default strength 1) separated by ``,`` or ``+``, optionally
    after a named world.

    Raises :class:`ConditionsError` for an unknown name, a strength that is not a number
    in ``[0, 1]``, a named world after the first item and a condition given twice.
    """
    if isinstance(text, World):
        return text
    if not isinstance(text, str) or not text.strip():
        raise ConditionsError(
            f"empty world: give none, default, all or conditions ({', '.join(CONDITIONS)})"
        )
    items = [item.strip() for item in text.replace("+", ",").split(",")]
    base = NONE
    strengths = list(base.strengths)
    extreme = False
    seen: set[str] = set()
    for i, item in enumerate(items):
        name, sep, value = item.partition(":")
        name = name.strip()
        if name in _NAMED:
            if i > 0:
                raise ConditionsError(
                    f"world {name!r} must come first in {text!r} (a list changes its strengths)"
                )
            base = _NAMED[name]
            factor = _strength(name, value, text) if sep else 1.0
            if name == "none" and sep:
                raise ConditionsError("the world 'none' takes no strength")
            strengths = [s * factor for s in base.strengths]
            extreme = base.extreme
            continue
        if name not in CONDITIONS:
            known = ", ".join([*NAMED_WORLDS, *CONDITIONS])
            raise ConditionsError(f"unknown condition {name!r} in {text!r} (known: {known})")
        if name in seen:
            raise ConditionsError(f"condition {name!r} is given twice in {text!r}")
        seen.add(name)
        strengths[CONDITIONS.index(name)] = _strength(name, value, text) if sep else 1.0
    canonical = ",".join(items)
    return World(canonical, tuple(strengths), extreme)


def parse_worlds(text: str) -> tuple[World, ...]:
    """Several worlds, comma-separated (``none,lights,occluders:0.5,default,all``); one world
    of several conditions joins them with ``+`` (``lights+occluders:0.5``), which is also its
    name.  Raises :class:`ConditionsError` as :func:`parse_world` does, and for a world given
    twice."""
    if not isinstance(text, str) or not text.strip():
        raise ConditionsError(
            f"no world: give a comma-separated list of none, default, all or conditions"
            f" ({', '.join(CONDITIONS)})"
        )
    worlds: list[World] = []
    for item in text.split(","):
        world = parse_world(item.strip())
        world = replace(world, name=world.name.replace(",", "+"))
        if any(w.name == world.name for w in worlds):
            raise ConditionsError(f"world {world.name!r} is given twice in {text!r}")
        worlds.append(world)
    return tuple(worlds)


def _strength(name: str, value: str, text: str) -> float:
    try:
        s = float(value)
    except ValueError:
        raise ConditionsError(
            f"strength of {name!r} in {text!r} must be a number in [0, 1], got {value!r}"
        ) from None
    if not (0.0 <= s <= 1.0):
        raise ConditionsError(f"strength of {name!r} in {text!r} must lie in [0, 1], got {value}")
    return s


def effective_ranges(card: Card, world: World) -> ConditionRanges:
    """The card's ranges scaled by the world's strengths (the clutter count rounded)."""
    r = card.conditions
    s = world.strength
    n = r.noise
    return ConditionRanges(
        yaw=s("yaw") * r.yaw,
        tilt=s("tilt") * r.tilt,
        height=s("height") * r.height,
        lights=s("lights") * r.lights,
        shadows=s("shadows") * r.shadows,
        noise=replace(
            n,
            read=s("noise") * n.read,
            shot=s("noise") * n.shot,
            gain=s("noise") * n.gain,
            defocus=s("noise") * n.defocus,
        ),
        occluders=s("occluders") * r.occluders,
        clutter=math.floor(s("clutter") * r.clutter + 0.5),
    )


# --- the counter-based generator ------------------------------------------------------------


def mix64(z: int) -> int:
    """splitmix64's finaliser of a 64-bit integer."""
    z &= MASK64
    z = ((z ^ (z >> 30)) * _M1) & MASK64
    z = ((z ^ (z >> 27)) * _M2) & MASK64
    return z ^ (z >> 31)


def capture_key(seed: int, capture: int, stream: int) -> int:
    """The key of ``stream`` at capture ``capture`` of the insertion seeded ``seed``."""
    k = mix64((int(seed) & MASK64) ^ SALT)
    k = mix64(k + (int(capture) + 1) * GOLDEN)
    return mix64(k + (int(stream) + 1) * GOLDEN)


def draw64(key: int, k: int) -> int:
    """The ``k``-th 64-bit draw of ``key``."""
    return mix64(key + (int(k) + 1) * GOLDEN)


def uniform(key: int, k: int) -> float:
    """The ``k``-th uniform in ``[0, 1)`` of ``key`` (53 bits)."""
    return float(draw64(key, k) >> 11) * 2.0**-53


def draws64(key: int, count: int) -> NDArray[np.uint64]:
    """Draws ``0 .. count-1`` of ``key`` as one array (the vector form of :func:`draw64`)."""
    with np.errstate(over="ignore"):
        k = np.arange(1, count + 1, dtype=np.uint64)
        z = np.uint64(key) + k * np.uint64(GOLDEN)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(_M1)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(_M2)
        out: NDArray[np.uint64] = z ^ (z >> np.uint64(31))
    return out


# --- per insertion ---------------------------------------------------------------------------


@dataclass(frozen=True)
class InsertionConditions:
    """The per-insertion values of the conditions (fields of
    :class:`plant.sim.variation.Variation`)."""

    part_yaw: float
    part_tilt: tuple[float, float]
    board_height: float
    shadow_light: tuple[float, float, float, float]  # intensity, unit direction (to the hole)
    clutter_yaw: float
    clutter_slots: tuple[float, ...]


def sample_conditions(card: Card, world: World, seed: int) -> InsertionConditions:
    """Draw one insertion's conditions from ``seed`` (independent of the variation's draws:
    the same seed gives the same grasp, board and cameras in every world).

    Every value is drawn whatever the strengths, so two worlds share their draws: yaw and
    height ``U(-1, 1) x strength x range`` (``all``: ``+-strength x range``), the tilt
    uniform in a disc, the shadow light's intensity ``U(0, 1) x strength x range`` and its
    direction, the clutter's turn about the hole and which of its components are there
    (up to ``strength x range`` of them; those that would hide the hole from a camera stay
    away, :func:`plant.sim.clutter.blocks_view`).
    """
    from plant.sim.clutter import blocks_view, card_layout

    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xC0D1]))
    u = [float(x) for x in rng.uniform(size=10)]
    eff = effective_ranges(card, world)
    ext = world.extreme

    def signed(r: float, x: float) -> float:
        return r * ((1.0 if x >= 0.5 else -1.0) if ext else 2.0 * x - 1.0)

    yaw = signed(eff.yaw, u[0])
    tilt_mag = eff.tilt * (1.0 if ext else math.sqrt(u[1]))
    tilt_dir = TAU * u[2]
    tilt = (tilt_mag * math.cos(tilt_dir), tilt_mag * math.sin(tilt_dir))
    height = signed(eff.height, u[3])
    intensity = eff.shadows * (1.0 if ext else u[4])
    az = TAU * u[5]
    el = SHADOW_ELEVATION[0] + (SHADOW_ELEVATION[1] - SHADOW_ELEVATION[0]) * u[6]
    ce = math.cos(el)
    shadow = (intensity, -ce * math.cos(az), -ce * math.sin(az), -math.sin(el))
    clutter_yaw = TAU * u[7]
    slots: tuple[float, ...] = ()
    k = card.conditions.clutter
    if k > 0 and world.strength("clutter") > 0:
        n_max = eff.clutter
        n = n_max if ext else math.floor(u[8] * (n_max + 1))
        order = [int(i) for i in rng.permutation(k)]
        chosen = set(order[:n])
        layout = card_layout(card)
        present = []
        for i, comp in enumerate(layout.components):
            on = i in chosen and not blocks_view(card, comp, clutter_yaw)
            present.append(1.0 if on else 0.0)
        slots = tuple(present)
    return InsertionConditions(yaw, tilt, height, shadow, clutter_yaw, slots)


# --- per capture -----------------------------------------------------------------------------


@dataclass(frozen=True)
class OccluderFrame:
    """Where camera ``j``'s occluders go: the nominal camera centre ``c``, the nominal hole
    ``h``, the crop's axes ``u`` (right) and ``v`` (down) and the view ray ``w`` (unit,
    ``h - c`` normalised), and the crop's side at the hole."""

    c: tuple[float, float, float]
    h: tuple[float, float, float]
    u: tuple[float, float, float]
    v: tuple[float, float, float]
    w: tuple[float, float, float]
    side: float


@dataclass(frozen=True)
class LightDraw:
    """One local light at one capture."""

    pos: tuple[float, float, float]
    dir: tuple[float, float, float]
    intensity: float


@dataclass(frozen=True)
class OccluderBox:
    """One occluder box: centre (world) and half sizes along the frame's ``u``, ``v``, ``w``."""

    centre: tuple[float, float, float]
    half: tuple[float, float, float]


@dataclass(frozen=True)
class OccluderDraw:
    """Camera ``j``'s occluder at one capture (``kind`` None: none in view)."""

    kind: str | None
    coverage: float  # the fraction of the crop it is placed to cover (planar estimate)
    boxes: tuple[OccluderBox | None, ...]  # OCCLUDER_SLOTS: cable, finger, prong 0, prong 1


@dataclass(frozen=True)
class NoiseDraw:
    """Camera ``j``'s sensor at one capture: integer gain (4096 = 1), defocus blend (of 256),
    the sigma table (grey levels x :data:`SIGMA_SCALE`) indexed by the signal."""

    gain: int
    defocus: int
    sigma: NDArray[np.int64] | None  # [256], None: no read or shot noise


@dataclass(frozen=True)
class CaptureDraw:
    """Everything drawn for one capture."""

    index: int
    lights: tuple[LightDraw, ...]
    occluders: tuple[OccluderDraw, ...]
    noise: tuple[NoiseDraw, ...]

    @property
    def occluded(self) -> tuple[bool, ...]:
        """Per camera: whether an occluder is in view."""
        return tuple(o.kind is not None for o in self.occluders)


def _add(a: Sequence[float], b: Sequence[float], s: float) -> tuple[float, float, float]:
    return (a[0] + s * b[0], a[1] + s * b[1], a[2] + s * b[2])


@dataclass(frozen=True)
class CameraPose:
    """A camera as it renders (with its calibration error): centre ``c`` and the rotation
    ``q`` (a quaternion) from the nominal camera's orientation to the true one,
    ``q = cam_quat_true * conj(cam_quat_nominal)``.  The occluders are placed for the true
    camera: a placement computed in the nominal frame is carried along with it,
    ``P = c + rotate(q, P_nominal - c_nominal)``, so that they cover what they are drawn to
    cover of the crop the cell takes from this camera's image."""

    c: tuple[float, float, float]
    q: tuple[float, float, float, float]


def _occluder(
    frame: OccluderFrame, pose: CameraPose, key: int, j: int, s_r: float, ext: bool
) -> OccluderDraw:
    """The occluder of the camera of ``frame`` (see the module docstring for the numbers)."""
    import mujoco

    u = [uniform(key, 8 * j + i) for i in range(7)]
    boxes: list[OccluderBox | None] = [None] * OCCLUDER_SLOTS
    if not (s_r > 0.0 and (ext or u[0] < OCCLUDER_PRESENT)):
        return OccluderDraw(None, 0.0, tuple(boxes))
    kind = int(u[1] * 3.0)
    f = s_r * (1.0 if ext else u[2])
    edge = int(u[3] * 4.0)
    lam = OCCLUDER_PLANE[0] + (OCCLUDER_PLANE[1] - OCCLUDER_PLANE[0]) * u[6]
    c, h = frame.c, frame.h
    p0 = (h[0] + lam * (c[0] - h[0]), h[1] + lam * (c[1] - h[1]), h[2] + lam * (c[2] - h[2]))
    side = frame.side * (1.0 - lam)
    q = 0.5 * side
    far = q + side  # the boxes reach this far beyond the crop's centre, past its edges
    rects: list[tuple[int, float, float, float, float]] = []  # slot, a0, a1 (along u), b0, b1
    if kind == 0:  # a cable: a band of width f x side across the crop
        width = f * side
        mid = -q + 0.5 * width + u[4] * (side - width)
        if edge < 2:
            rects.append((0, mid - 0.5 * width, mid + 0.5 * width, -far, far))
        else:
            rects.append((0, -far, far, mid - 0.5 * width, mid + 0.5 * width))
    elif kind == 1:  # a finger: a strip f x side deep from one edge
        depth = f * side
        if edge == 0:
            rects.append((1, -far, -q + depth, -far, far))
        elif edge == 1:
            rects.append((1, q - depth, far, -far, far))
        elif edge == 2:
            rects.append((1, -far, far, -far, -q + depth))
        else:
            rects.append((1, -far, far, q - depth, far))
    else:  # a tweezer tip: two prongs reaching delta x side in from one edge
        delta = OCCLUDER_DEPTH[0] + (OCCLUDER_DEPTH[1] - OCCLUDER_DEPTH[0]) * u[5]
        width = min(f * side / (2.0 * delta), 0.25 * side)
        reach = delta * side
        for k, third in enumerate((1.0 / 3.0, 2.0 / 3.0)):
            mid = -q + third * side
            lo, hi = mid - 0.5 * width, mid + 0.5 * width
            if edge == 0:
                rects.append((2 + k, -far, -q + reach, lo, hi))
            elif edge == 1:
                rects.append((2 + k, q - reach, far, lo, hi))
            elif edge == 2:
                rects.append((2 + k, lo, hi, -far, -q + reach))
            else:
                rects.append((2 + k, lo, hi, q - reach, far))
    qrot = np.array(pose.q)
    for slot, a0, a1, b0, b1 in rects:
        ac, bc = 0.5 * (a0 + a1), 0.5 * (b0 + b1)
        nominal = _add(_add(p0, frame.u, ac), frame.v, bc)
        rel = np.array([nominal[0] - c[0], nominal[1] - c[1], nominal[2] - c[2]])
        turned = np.zeros(3)
        mujoco.mju_rotVecQuat(turned, rel, qrot)
        centre = (
            pose.c[0] + float(turned[0]),
            pose.c[1] + float(turned[1]),
            pose.c[2] + float(turned[2]),
        )
        boxes[slot] = OccluderBox(
            centre, (0.5 * (a1 - a0), 0.5 * (b1 - b0), 0.5 * OCCLUDER_THICKNESS)
        )
    return OccluderDraw(OCCLUDER_KINDS[kind], f, tuple(boxes))


NOISE_SHIFT = 26
SIGMA_SCALE = 67108864.0 / 37837.0
"""2^26 over the standard deviation of the sum of four 16-bit uniforms,
sqrt((2^32 - 1) / 3) = 37837.2: ``sigma x SIGMA_SCALE x (S - mean) >> 26`` is
``sigma x Z`` with ``Z`` of unit variance."""


def sigma_table(read: float, shot: float) -> NDArray[np.int64] | None:
    """``floor(sqrt(read^2 + shot I) x SIGMA_SCALE + 0.5)`` for ``I = 0 .. 255`` (None when
    zero)."""
    if read <= 0.0 and shot <= 0.0:
        return None
    levels = np.arange(256, dtype=np.float64)
    sigma = np.sqrt(read * read + shot * levels)
    out: NDArray[np.int64] = np.floor(sigma * SIGMA_SCALE + 0.5).astype(np.int64)
    return out


def draw_capture(
    card: Card,
    world: World,
    seed: int,
    capture: int,
    frames: Sequence[OccluderFrame],
    features: frozenset[str],
    poses: Sequence[CameraPose] | None = None,
) -> CaptureDraw:
    """The lights, occluders and noise of capture ``capture`` of the insertion seeded
    ``seed`` in ``world`` (only for the ``features`` the plant's MJCF has); ``poses``: the
    true cameras the occluders are placed for (default the nominal ones)."""
    eff = effective_ranges(card, world)
    ext = world.extreme
    lights: list[LightDraw] = []
    if "lights" in features:
        key = capture_key(seed, capture, STREAM_LIGHTS)
        h = frames[0].h if frames else (0.0, 0.0, 0.0)
        for i in range(LOCAL_LIGHTS):
            u = [uniform(key, 4 * i + k) for k in range(4)]
            az = TAU * u[0]
            el = (
                LOCAL_LIGHT_ELEVATION[0]
                + (LOCAL_LIGHT_ELEVATION[1] - LOCAL_LIGHT_ELEVATION[0]) * u[1]
            )
            dist = (
                LOCAL_LIGHT_DISTANCE[0] + (LOCAL_LIGHT_DISTANCE[1] - LOCAL_LIGHT_DISTANCE[0]) * u[2]
            )
            intensity = eff.lights * (1.0 if ext else u[3])
            ce = math.cos(el)
            d = (ce * math.cos(az), ce * math.sin(az), math.sin(el))
            lights.append(LightDraw(_add(h, d, dist), (-d[0], -d[1], -d[2]), intensity))
    occluders: list[OccluderDraw] = []
    if "occluders" in features:
        key = capture_key(seed, capture, STREAM_OCCLUDERS)
        if poses is None:
            poses = [CameraPose(f.c, (1.0, 0.0, 0.0, 0.0)) for f in frames]
        occluders = [
            _occluder(f, pose, key, j, eff.occluders, ext)
            for j, (f, pose) in enumerate(zip(frames, poses, strict=True))
        ]
    noise: list[NoiseDraw] = []
    n = eff.noise
    if max(n.read, n.shot, n.gain, n.defocus) > 0.0:
        key = capture_key(seed, capture, STREAM_NOISE)
        table = sigma_table(n.read, n.shot)
        for j in range(card.cameras.count):
            ug, ud, us = (uniform(key, 4 * j + k) for k in range(3))
            jitter = (1.0 if us >= 0.5 else -1.0) if ext else 2.0 * ug - 1.0
            g = 1.0 + n.gain * jitter
            gain = math.floor(g * 4096.0 + 0.5)
            blur = n.defocus * (1.0 if ext else ud)
            defocus = math.floor(blur * 256.0 + 0.5)
            noise.append(NoiseDraw(gain, defocus, table))
    return CaptureDraw(int(capture), tuple(lights), tuple(occluders), tuple(noise))


def draw_occluder(
    card: Card, world: World, seed: int, capture: int, frame: OccluderFrame, j: int
) -> OccluderDraw:
    """The occluder of one more camera at capture ``capture``: :func:`draw_capture`'s draw for
    a camera ``j`` beyond the card's fixed ones (the eye-in-hand camera), from the same
    stream, placed in world space for ``frame`` (the camera moves on, the occluder stays)."""
    if j < card.cameras.count:
        raise ValueError(f"camera {j} is one of the card's fixed cameras")
    eff = effective_ranges(card, world)
    key = capture_key(seed, capture, STREAM_OCCLUDERS)
    return _occluder(
        frame, CameraPose(frame.c, (1.0, 0.0, 0.0, 0.0)), key, j, eff.occluders, world.extreme
    )


# --- image noise -----------------------------------------------------------------------------


def _pixel_draws(key: int, count: int) -> NDArray[np.uint64]:
    """:func:`draws64` of ``key`` for ``count`` pixels, in place on a cached ``k G`` ramp."""
    steps = _PIXEL_STEPS.get(count)
    if steps is None:
        with np.errstate(over="ignore"):
            steps = np.arange(1, count + 1, dtype=np.uint64) * np.uint64(GOLDEN)
        _PIXEL_STEPS[count] = steps
    with np.errstate(over="ignore"):
        z = steps + np.uint64(key)
        z ^= z >> np.uint64(30)
        z *= np.uint64(_M1)
        z ^= z >> np.uint64(27)
        z *= np.uint64(_M2)
        z ^= z >> np.uint64(31)
    return z


IRWIN_HALL_MEAN = 131070  # 4 x 65535 / 2
_PIXEL_STEPS: dict[int, NDArray[np.uint64]] = {}


def apply_noise(
    image: NDArray[np.uint8], noise: NoiseDraw, seed: int, capture: int, camera: int
) -> NDArray[np.uint8]:
    """The camera's image after defocus, gain and read and shot noise (integers only).

    For each pixel ``I`` (rows top-down, RGB): with ``B`` the 3x3 binomial sum (weights
    1 2 1 / 2 4 2 / 1 2 1, edges replicated) and ``T`` the defocus blend,
    ``I1 = ((256 - T) 16 I + T B + 2048) >> 12``; ``I2 = min((I1 gain + 2048) >> 12, 255)``;
    with ``S`` the sum of the four 16-bit fields of draw ``(y W + x) 3 + channel`` of
    stream ``PIXEL_STREAM0 + camera`` (Irwin-Hall: nearly Gaussian),
    ``n = (sigma[I2] (S - 131070) + 2^25) >> 26`` (a floor); the result
    ``clip(I2 + n, 0, 255)``.
    """
    img = image.astype(np.int32)  # every value below fits; the noise term is int64
    if noise.defocus > 0:
        p = np.pad(img, ((1, 1), (1, 1), (0, 0)), mode="edge")
        rows = p[:-2] + 2 * p[1:-1] + p[2:]
        blur = rows[:, :-2] + 2 * rows[:, 1:-1] + rows[:, 2:]
        t = noise.defocus
        img = ((256 - t) * 16 * img + t * blur + 2048) >> 12
    if noise.gain != 4096:
        img = np.minimum((img * noise.gain + 2048) >> 12, 255)
    if noise.sigma is not None:
        z = _pixel_draws(capture_key(seed, capture, PIXEL_STREAM0 + camera), img.size)
        # the four 16-bit fields of each draw, summed (their order does not matter)
        u = z.view(np.uint16).reshape(-1, 4)
        s = u[:, 0].astype(np.int64)
        s += u[:, 1]
        s += u[:, 2]
        s += u[:, 3]
        s = s.reshape(img.shape)
        s -= IRWIN_HALL_MEAN
        s *= noise.sigma[img]
        s += 1 << (NOISE_SHIFT - 1)
        s >>= NOISE_SHIFT
        s += img
        noisy: NDArray[np.uint8] = np.clip(s, 0, 255).astype(np.uint8)
        return noisy
    out: NDArray[np.uint8] = np.clip(img, 0, 255).astype(np.uint8)
    return out


def height_range(card: Card, world: World | None) -> float:
    """How far the board may sit off its nominal height in ``world`` (``None``, a world
    not known: the card's whole range) — the stand-off a spiral search adds."""
    if world is None:
        return card.conditions.height
    return effective_ranges(card, world).height


CONDITIONS_HELP = (
    "the world of conditions to simulate: none (the clean world), default (the card's"
    " [conditions] ranges, drawn within them), all (every condition at its card maximum),"
    " or conditions with strengths, e.g. lights,occluders:0.5 (" + ", ".join(CONDITIONS) + ")"
)


def add_conditions_argument(parser: Any, default: str = DEFAULT_WORLD) -> None:
    """Add ``--conditions WORLD`` (default ``default``) to an argparse parser."""
    parser.add_argument(
        "--conditions",
        default=default,
        metavar="WORLD",
        help=f"{CONDITIONS_HELP} (default: {default})",
    )
