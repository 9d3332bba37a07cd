"""The Python glue of the plant: one MuJoCo model and data built from a card, plus its cameras.

The TCP reference point is the centre of the pin pattern in the plane of the
pin tips (see :mod:`plant.sim.mjcf`): with no grasp offset, TCP position ``h`` puts
the tips on the board surface centred over the holes.  Inserted means the
pin tips are deeper than :data:`INSERTED_FRACTION` of the board thickness
below the board's top surface — a pin resting on the surface never gets
there (the board stops it and the force sensor shows the load).

Sensors and renders always describe the state at :attr:`Plant.time`: after
stepping, the first query runs ``mj_forward`` once (``mj_step`` leaves the
derived quantities one step behind the integrated state).  ``mj_forward``
does not change the state, so this keeps runs bit-identical to a glue that
never queries.

Captures.  A render of a state not rendered before is a new *capture*: its index counts
the states rendered since :meth:`Plant.reset` (0, 1, ...; rendering the same state again
is the same capture).  A world with per-capture conditions (:mod:`plant.sim.conditions`)
then writes the capture's local lights (``light_pos``, ``light_dir``, ``light_diffuse``,
``light_specular``, ``light_active`` of ``local{i}``) and occluders (``body_pos`` of
``occ{j}_{s}``, ``geom_size`` of the boxes in view) into the model, runs
``mj_kinematics`` and ``mj_camlight`` (the state and the sensors are untouched), renders,
and puts each camera's image through :func:`plant.sim.conditions.apply_noise` before it is
cropped.  The FMU does the same when a crop of a new state is first read.  The fraction
of each crop an occluder covers is measured from a segmentation render of the cameras
with an occluder in view (:attr:`Plant.occlusion`).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant.errors import SimulationError
from plant.sim import conditions as cond
from plant.sim.mjcf import build_mjcf, occluder_frames, sensor_layout
from plant.sim.render import (
    CropSet,
    SceneRenderer,
    camera_from_mujoco,
    close_shared_renderers,
    shared_renderer,
)
from plant.sim.variation import Variation, apply_variation, part_quaternion, sample_variation
from vsdata import DatasetInfo
from vsdata.camera import Camera
from vsdata.cards import Card
from vsdata.crop import CropGeometry, extract_crop
from vsdata.types import FloatArray

INSERTED_FRACTION = 0.5
"""Inserted: the pin tips are deeper below the board top than this fraction of its thickness."""
L_DIRECTION = np.array([0.0, 0.0, -1.0])
"""The insertion direction l of the flat board, world frame."""
NOMINAL_HOLE = np.zeros(3)
"""The hole position h the cell believes: the centre of the hole pattern on the board top."""
VISIBLE_GROUPS = (0, 1, 2)
"""Geom groups rendered by default: the board, its copper and print, the part and gripper."""
STATE_SPEC = int(mujoco.mjtState.mjSTATE_INTEGRATION)
"""What :meth:`Plant.get_state` saves: the full integration state (physics, controls, warmstart)."""

_PRISTINE: dict[str, tuple[str, mujoco.MjModel, tuple[Camera, ...]]] = {}


@dataclass(frozen=True)
class Capture:
    """One capture (see the module docstring): its index and what it drew (None: the world
    has no per-capture conditions)."""

    index: int
    draw: cond.CaptureDraw | None


class Readings(NamedTuple):
    """What the cell reads off the plant at one instant (see :meth:`Plant.readings`)."""

    t: float
    tcp: FloatArray
    force: float
    depth: float
    inserted: bool


def _pristine(
    card: Card, features: frozenset[str] = frozenset()
) -> tuple[str, str, mujoco.MjModel, tuple[Camera, ...]]:
    """The card's MJCF, its cache key, the compiled model without variation and its cameras.

    Compiled once per card file content and set of condition features; every plant gets a
    copy (``mj_copyModel``).
    """
    key = f"{card.path}:{card.fingerprint()}"
    if features:
        key += ":" + "+".join(sorted(features))
    if key not in _PRISTINE:
        xml = build_mjcf(card, features)
        model = mujoco.MjModel.from_xml_string(xml)
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        w, h = card.cameras.image_size
        cams = tuple(
            camera_from_mujoco(model, data, f"cam{j}", w, h) for j in range(card.cameras.count)
        )
        _PRISTINE[key] = (xml, model, cams)
    xml, model, cams = _PRISTINE[key]
    return key, xml, model, cams


def approach_position(card: Card) -> FloatArray:
    """The TCP at the card's approach height above the nominal hole (world, metres): where
    the fixed-camera plant starts."""
    out: FloatArray = NOMINAL_HOLE - card.robot.approach_height * L_DIRECTION
    return out


class Plant:
    """The simulated insertion cell for one component and one insertion's variation."""

    def __init__(
        self,
        card: Card,
        variation: Variation | None = None,
        seed: int = 0,
        world: cond.World | str | None = None,
    ):
        self.card = card
        if variation is None:
            variation = sample_variation(card, seed, cond.NONE if world is None else world)
        elif world is not None and cond.parse_world(world) != variation.world:
            raise SimulationError(
                f"the variation was drawn in world {variation.world.name!r}, not"
                f" {cond.parse_world(world).name!r}: give the world to sample_variation"
            )
        self.variation = variation
        self.seed = seed
        self.world = variation.world
        self.features = self.world.features(card)
        self._key, self.mjcf, pristine, self._nominal_cameras = self._pristine_model()
        self.model = copy.copy(pristine)
        self._names = tuple(f"cam{j}" for j in range(card.cameras.count))
        apply_variation(self.model, card, self.variation)
        self.data = mujoco.MjData(self.model)
        self._warnings = tuple(
            self.data.warning[int(w)]
            for w in (
                mujoco.mjtWarning.mjWARN_BADQPOS,
                mujoco.mjtWarning.mjWARN_BADQVEL,
                mujoco.mjtWarning.mjWARN_BADQACC,
            )
        )
        self._bad_seen = 0
        self._sensors = {k: slice(a, a + n) for k, (a, n) in sensor_layout().items()}
        # readings(): the TCP slice and the addresses of the force and depth components along l
        self._tcp_slice = self._sensors["tcp_pos"]
        self._force_adr = self._sensors["force"].start + 2
        self._depth_adr = self._sensors["depth"].start + 2
        self._inserted_depth = INSERTED_FRACTION * card.hole.board_thickness
        self._dirty = True
        self._crops = CropSet(
            self._nominal_cameras,
            NOMINAL_HOLE,
            L_DIRECTION,
            card.cameras.crop_side,
            card.cameras.resolution,
            card.cameras.oversample,
        )
        self._generation = 0  # bumped whenever the state changes
        self._capture_generation = -1  # the generation of the last capture
        self._next_capture = 0
        self._capture = Capture(-1, None)
        self._occlusion: NDArray[np.float32] | None = None
        # (generation at its end, covered fractions) of the last exposure while moving
        self._exposure_covered: tuple[int, NDArray[np.float32]] | None = None
        self._per_capture = bool(self.features & {"lights", "occluders"}) or any(
            self.world.strength(c) > 0 for c in cond.PER_CAPTURE
        )
        self._frames = tuple(occluder_frames(card)) if "occluders" in self.features else ()
        self._capture_ids = self._find_capture_ids()
        self._poses, self._occluder_quats = self._true_poses(pristine)
        self.reset()

    def _pristine_model(self) -> tuple[str, str, mujoco.MjModel, tuple[Camera, ...]]:
        """The cache key, MJCF, compiled model without variation and cameras this plant
        copies: the card's MJCF (a variant plant overrides this to grow its model)."""
        return _pristine(self.card, self.features)

    # --- control and stepping -------------------------------------------------

    @property
    def start_position(self) -> FloatArray:
        """Where :meth:`reset` puts the TCP: :func:`approach_position`."""
        return approach_position(self.card)

    def reset(self, start: ArrayLike | None = None) -> None:
        """Back to rest at ``start`` (default :attr:`start_position`), time 0."""
        p = self.start_position if start is None else np.asarray(start, dtype=np.float64)
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:3] = p
        self.data.ctrl[:3] = p
        self._bad_seen = sum(w.number for w in self._warnings)
        self._dirty = True
        self._generation += 1
        self._next_capture = 0

    def set_target(self, p: ArrayLike) -> None:
        """Set the TCP target position (world, metres): the position actuators' setpoints."""
        target = np.asarray(p, dtype=np.float64)
        if target.shape != (3,) or not all(map(math.isfinite, target.tolist())):
            raise SimulationError(f"TCP target must be 3 finite numbers, got {p!r}")
        self.data.ctrl[:3] = target

    def place(self, p: ArrayLike) -> None:
        """Put the TCP at rest at ``p`` (world, metres) with its target there, the time running on.

        The robot's path to ``p`` is not simulated: for moves whose time nothing is charged
        for (the collection's samples), held afterwards by :meth:`step` like any target.
        """
        self.set_target(p)
        self.data.qpos[:3] = self.data.ctrl[:3]
        self.data.qvel[:] = 0.0
        self._dirty = True
        self._generation += 1

    @property
    def target(self) -> FloatArray:
        """The current TCP target."""
        return self.data.ctrl[:3].copy()

    def step(self, n: int = 1) -> None:
        """Advance ``n`` MuJoCo steps.

        Right after a query (``mj_forward`` of this very state) only the controls can
        have changed, so the first step skips the position and velocity stages (collision
        detection included) that ``mj_forward`` has just computed: ``mj_step2`` then
        gives bit for bit what ``mj_step`` would.
        """
        if n <= 0:
            if n < 0:
                raise SimulationError(f"cannot step a negative number of steps ({n})")
            return
        if not self._dirty:
            mujoco.mj_step2(self.model, self.data)
            n -= 1
        if n:
            mujoco.mj_step(self.model, self.data, nstep=n)
        self._dirty = True
        self._generation += 1
        w0, w1, w2 = self._warnings
        bad = w0.number + w1.number + w2.number
        if bad != self._bad_seen:
            self._bad_seen = bad
            raise SimulationError(
                f"the simulation became unstable (MuJoCo reset it) before t = {self.time:.4f} s"
            )

    @property
    def time(self) -> float:
        """Simulated seconds."""
        return float(self.data.time)

    @property
    def timestep(self) -> float:
        """Seconds per :meth:`step`."""
        return float(self.model.opt.timestep)

    # --- sensors --------------------------------------------------------------

    def _sync(self) -> None:
        if self._dirty:
            mujoco.mj_forward(self.model, self.data)
            self._dirty = False

    def sensor(self, name: str) -> FloatArray:
        """The raw values of sensor ``name`` (``tcp_pos``, ``force``, ``depth``)."""
        if self._dirty:
            mujoco.mj_forward(self.model, self.data)
            self._dirty = False
        return self.data.sensordata[self._sensors[name]].copy()

    @property
    def tcp_position(self) -> FloatArray:
        """The TCP position (world, metres)."""
        return self.sensor("tcp_pos")

    @property
    def force_along_l(self) -> float:
        """Force (N) with which the part pushes along ``l`` into what it touches; 0 in free air."""
        return float(self.sensor("force")[2])  # the site's z axis is l

    @property
    def insertion_depth(self) -> float:
        """Depth (m) of the pin-pattern centre at the tip plane below the board top, along ``l``."""
        return float(self.sensor("depth")[2])

    @property
    def inserted(self) -> bool:
        """Whether the pins are in their holes (depth beyond half the board thickness)."""
        return self.insertion_depth > self._inserted_depth

    def readings(self) -> Readings:
        """Time, TCP position, force along l, depth and the inserted flag in one call
        (what the cell reads every control tick: one sync, no per-property overhead)."""
        data = self.data
        if self._dirty:
            mujoco.mj_forward(self.model, data)
            self._dirty = False
        s = data.sensordata
        depth = float(s[self._depth_adr])
        return Readings(
            float(data.time),
            s[self._tcp_slice].copy(),
            float(s[self._force_adr]),
            depth,
            depth > self._inserted_depth,
        )

    @property
    def contact_count(self) -> int:
        """Active contacts (diagnostics)."""
        self._sync()
        return int(self.data.ncon)

    # --- truth and beliefs ----------------------------------------------------

    @property
    def l(self) -> FloatArray:  # noqa: E743 - the paper's name
        """Insertion direction (world, unit)."""
        return L_DIRECTION.copy()

    @property
    def true_hole(self) -> FloatArray:
        """Simulator truth: the hole-pattern centre on the board top (evaluation only),
        with the board's height error along ``-l``."""
        b = self.variation.board_offset
        return NOMINAL_HOLE + np.array([b[0], b[1], self.variation.board_height])

    @property
    def true_success_tcp(self) -> FloatArray:
        """Simulator truth: the TCP position over ``true_hole`` at which the pins are centred.

        The true hole minus the grasp offset minus the mean bent-pin tip
        deflection (turned with the part's yaw and tilt), at the board top surface
        (evaluation only).
        """
        g = np.asarray(self.variation.grasp_offset)
        tips = self.variation.mean_tip_deflection
        v = self.variation
        if v.part_yaw or v.part_tilt != (0.0, 0.0):
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, part_quaternion(v.part_yaw, v.part_tilt))
            tips = (rot.reshape(3, 3) @ np.array([tips[0], tips[1], 0.0]))[:2]
        off = np.array([g[0] + tips[0], g[1] + tips[1], 0.0])
        out: FloatArray = self.true_hole - off
        return out

    @property
    def board_height_range(self) -> float:
        """How far the board may sit off its nominal height in this plant's world (the
        stand-off a spiral search adds, :meth:`SpiralSearch.from_card`)."""
        return cond.height_range(self.card, self.world)

    @property
    def nominal_hole(self) -> FloatArray:
        """The hole position ``h`` the cell believes."""
        return NOMINAL_HOLE.copy()

    @property
    def nominal_cameras(self) -> tuple[Camera, ...]:
        """The calibration the servo uses (no calibration error)."""
        return self._nominal_cameras

    @property
    def true_cameras(self) -> tuple[Camera, ...]:
        """The cameras as they render (with the calibration error of the variation)."""
        self._sync()
        w, h = self.card.cameras.image_size
        return tuple(camera_from_mujoco(self.model, self.data, n, w, h) for n in self._names)

    # --- images ---------------------------------------------------------------

    def _renderer_for(self, width: int, height: int, segment: bool = False) -> SceneRenderer:
        shadows = self.card.cameras.shadows or "shadows" in self.features
        return shared_renderer(self.model, self._key, width, height, shadows, segment)

    # --- captures -------------------------------------------------------------

    @property
    def capture_seed(self) -> int:
        """The seed of the per-capture draws: the variation's, else the plant's."""
        return int(self.variation.seed if self.variation.seed is not None else self.seed)

    @property
    def capture(self) -> Capture:
        """The last capture (index -1 before the first render)."""
        return self._capture

    @property
    def occlusion(self) -> NDArray[np.float32]:
        """Per camera, the fraction of its crop an occluder covers at the last capture
        (measured by a segmentation render; zeros without occluders in view).  After an
        exposure while moving, until the state moves on, its capture's: measured where
        the exposure began (the FMU's ``camera.cam{j}.covered`` the same way)."""
        self._sync()
        if self._exposure_covered is not None:
            if self._exposure_covered[0] == self._generation:  # the state the exposure left
                return self._exposure_covered[1].copy()
            self._exposure_covered = None
        self._ensure_capture()
        if self._occlusion is None:
            self._occlusion = self._measure_occlusion()
        return self._occlusion.copy()

    def _find_capture_ids(self) -> dict[str, list[int]]:
        m = self.model
        ids: dict[str, list[int]] = {"lights": [], "bodies": [], "geoms": []}
        if "lights" in self.features:
            ids["lights"] = [
                int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_LIGHT, f"local{i}"))
                for i in range(cond.LOCAL_LIGHTS)
            ]
        for j in range(len(self._frames)):
            for s in range(cond.OCCLUDER_SLOTS):
                name = f"occ{j}_{s}"
                ids["bodies"].append(int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)))
                ids["geoms"].append(int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)))
        return ids

    def _true_poses(
        self, pristine: mujoco.MjModel
    ) -> tuple[tuple[cond.CameraPose, ...], list[NDArray[np.float64]]]:
        """The true cameras the occluders are placed for, and each occluder body's quaternion
        turned with its camera (``q * body_quat`` of the pristine model)."""
        poses, quats = [], []
        for j in range(len(self._frames)):
            cam = int(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, f"cam{j}"))
            conj, q = np.zeros(4), np.zeros(4)
            mujoco.mju_negQuat(conj, np.array(pristine.cam_quat[cam]))
            mujoco.mju_mulQuat(q, np.array(self.model.cam_quat[cam]), conj)
            c = self.model.cam_pos[cam]
            poses.append(
                cond.CameraPose(
                    (float(c[0]), float(c[1]), float(c[2])),
                    (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
                )
            )
            for s in range(cond.OCCLUDER_SLOTS):
                b = self._capture_ids["bodies"][j * cond.OCCLUDER_SLOTS + s]
                turned = np.zeros(4)
                mujoco.mju_mulQuat(turned, q, np.array(pristine.body_quat[b]))
                quats.append(turned)
        return tuple(poses), quats

    def _ensure_capture(self) -> None:
        """Make the current state a capture (draw and write it) unless it is one already."""
        if self._capture_generation == self._generation:
            return
        index = self._next_capture
        self._next_capture += 1
        self._capture_generation = self._generation
        self._occlusion = None
        self._exposure_covered = None
        if not self._per_capture:
            self._capture = Capture(index, None)
            return
        draw = cond.draw_capture(
            self.card,
            self.world,
            self.capture_seed,
            index,
            self._frames,
            self.features,
            self._poses,
        )
        m, ids = self.model, self._capture_ids
        for i, light in zip(ids["lights"], draw.lights, strict=True):
            m.light_pos[i] = light.pos
            m.light_dir[i] = light.dir
            m.light_diffuse[i] = (light.intensity,) * 3
            m.light_specular[i] = (light.intensity,) * 3
            m.light_active[i] = 1 if light.intensity > 0 else 0
        slots = [box for occ in draw.occluders for box in occ.boxes]
        for b, g, box, quat in zip(
            ids["bodies"], ids["geoms"], slots, self._occluder_quats, strict=True
        ):
            if box is None:
                m.body_pos[b] = cond.OCCLUDER_AWAY
            else:
                m.body_pos[b] = box.centre
                m.body_quat[b] = quat
                m.geom_size[g] = box.half
        if draw.lights or draw.occluders:
            mujoco.mj_kinematics(m, self.data)
            mujoco.mj_camlight(m, self.data)
        self._capture = Capture(index, draw)

    def _occluder_geoms(self) -> tuple[list[int], tuple[bool, ...]]:
        """The occluder geoms of the scene and, per camera, whether the current capture may
        have one in its view (a subclass with more occluders adds them)."""
        draw = self._capture.draw
        occluded = draw.occluded if draw is not None else ()
        return list(self._capture_ids["geoms"]), occluded

    def _measure_occlusion(self) -> NDArray[np.float32]:
        out = np.zeros(self.card.cameras.count, dtype=np.float32)
        geoms, occluded = self._occluder_geoms()
        if not any(occluded):
            return out
        renderer = self._renderer_for(*self.card.cameras.image_size, segment=True)
        renderer.set_groups(VISIBLE_GROUPS)
        r, s = self.card.cameras.resolution, self.card.cameras.oversample
        for j, name in enumerate(self._names):
            if not occluded[j]:
                continue
            objid = renderer.segment(self.model, self.data, name)
            mask = np.isin(objid, list(geoms)).astype(np.uint8) * 255
            crop = extract_crop(
                np.repeat(mask[:, :, None], 3, axis=2), self.crop_geometries[j], r, s
            )
            out[j] = float(crop[:, :, 0].astype(np.float64).mean() / 255.0)
        return out

    def render(self, groups: Sequence[int] | None = None) -> list[NDArray[np.uint8]]:
        """Every camera's full image ``uint8 [H, W, 3]`` (true cameras): one capture, with
        its conditions (lights, occluders, noise) when the world has them.

        ``groups`` shows only those geom groups (see :mod:`plant.sim.mjcf`), e.g.
        ``(0, 1)`` the board alone; default: everything visible.
        """
        self._sync()
        self._ensure_capture()
        return self._noisy(self._raw_images(groups))

    def _raw_images(self, groups: Sequence[int] | None = None) -> list[NDArray[np.uint8]]:
        """Every camera's image of the current state under the current capture's lights and
        occluders, before the sensor noise (the state synced)."""
        renderer = self._renderer_for(*self.card.cameras.image_size)
        renderer.set_groups(VISIBLE_GROUPS if groups is None else groups)
        return [renderer.render(self.model, self.data, n) for n in self._names]

    def _noisy(self, images: list[NDArray[np.uint8]]) -> list[NDArray[np.uint8]]:
        """The current capture's sensor noise applied to ``images`` (each camera's)."""
        draw = self._capture.draw
        if draw is not None and draw.noise:
            seed, index = self.capture_seed, self._capture.index
            images = [
                cond.apply_noise(img, draw.noise[j], seed, index, j) for j, img in enumerate(images)
            ]
        return images

    def crops(self, groups: Sequence[int] | None = None) -> NDArray[np.uint8]:
        """Crops ``uint8 [cams, r, r, 3]`` around the nominal ``h`` with the nominal calibration."""
        return self._crops.extract(self.render(groups))

    # --- exposures while moving (motion blur) -----------------------------------

    def begin_exposure(self) -> None:
        """Open an exposure at the current state, which becomes one capture: its lights,
        occluders and noise hold for the whole exposure however the state moves on.  Add
        sub-frames with :meth:`add_subframe` as the physics steps, then
        :meth:`end_exposure`."""
        self._sync()
        self._ensure_capture()
        self._exposure: list[NDArray[np.uint32]] | None = None
        self._subframes = 0
        self._exposure_covered = None
        self._opening_covered = self.occlusion  # the exposure's capture, where it begins

    def add_subframe(self) -> None:
        """Render the current state into the open exposure (the sensor integrates it)."""
        if not hasattr(self, "_subframes"):
            raise SimulationError("add_subframe() without begin_exposure()")
        self._sync()
        images = self._raw_images()
        if self._exposure is None:
            self._exposure = [img.astype(np.uint32) for img in images]
        else:
            for acc, img in zip(self._exposure, images, strict=True):
                acc += img
        self._subframes += 1

    def end_exposure(self) -> NDArray[np.uint8]:
        """The crops of the exposure (of :meth:`end_exposure_images`)."""
        return self._crops.extract(self.end_exposure_images())

    def end_exposure_images(self) -> list[NDArray[np.uint8]]:
        """Every camera's full image of the exposure: the mean of its sub-frames, rounded
        half up (``(sum + n // 2) // n``), then the capture's sensor noise."""
        if not hasattr(self, "_subframes") or not self._subframes or self._exposure is None:
            raise SimulationError("end_exposure() of an exposure without a sub-frame")
        n = self._subframes
        images = [((acc + n // 2) // n).astype(np.uint8) for acc in self._exposure]
        del self._exposure, self._subframes
        self._sync()
        self._exposure_covered = (self._generation, self._opening_covered)
        return self._noisy(images)

    def crops_from(self, images: list[NDArray[np.uint8]]) -> NDArray[np.uint8]:
        """The crops of full images from :meth:`render` (render once, keep both)."""
        return self._crops.extract(images)

    @property
    def crop_geometries(self) -> tuple[CropGeometry, ...]:
        """Where each camera's crop lies in its full image (nominal calibration)."""
        return self._crops.geometries

    def render_camera(
        self, camera: str, width: int, height: int, groups: Sequence[int] = VISIBLE_GROUPS
    ) -> NDArray[np.uint8]:
        """An image of any model camera (e.g. ``overview``) at another size, of the geom
        ``groups`` (the current capture's lights and occluders, no sensor noise)."""
        self._sync()
        self._ensure_capture()
        renderer = self._renderer_for(width, height)
        renderer.set_groups(groups)
        return renderer.render(self.model, self.data, camera)

    def close(self) -> None:
        """Free this thread's GL contexts (shared by plants of any card; made again on need)."""
        close_shared_renderers()

    # --- state ----------------------------------------------------------------

    def get_state(self) -> bytes:
        """The full integration state (``mj_getState`` with :data:`STATE_SPEC`) as float64 bytes."""
        size = mujoco.mj_stateSize(self.model, STATE_SPEC)
        state = np.empty(size, dtype=np.float64)
        mujoco.mj_getState(self.model, self.data, state, STATE_SPEC)
        return state.tobytes()

    def set_state(self, state: bytes) -> None:
        """Restore a state saved by :meth:`get_state` of a plant of the same card."""
        size = mujoco.mj_stateSize(self.model, STATE_SPEC)
        values = np.frombuffer(state, dtype=np.float64)
        if values.size != size:
            raise SimulationError(f"state has {values.size} values, this plant's state has {size}")
        mujoco.mj_setState(self.model, self.data, values.copy(), STATE_SPEC)
        self._dirty = True
        self._generation += 1

    # --- metadata -------------------------------------------------------------

    def dataset_info(self, source: str = "sim", extra: dict[str, Any] | None = None) -> DatasetInfo:
        """The :class:`vsdata.DatasetInfo` of data collected on this plant (nominal calibration)."""
        cams = self.card.cameras
        meta = {
            "card": self.card.name,
            "timestep": self.timestep,
            "inserted_fraction": INSERTED_FRACTION,
            "tcp_reference": "pin-pattern centre at the pin-tip plane",
        }
        meta.update(extra or {})
        return DatasetInfo(
            component=self.card.name,
            cameras=self._nominal_cameras,
            l=self.l,
            h=self.nominal_hole,
            resolution=cams.resolution,
            crop_side=cams.crop_side,
            source=source,
            card_fingerprint=self.card.fingerprint(),
            extra=meta,
        )
