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
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant.errors import SimulationError
from plant.sim.mjcf import build_mjcf, sensor_layout
from plant.sim.render import (
    CropSet,
    SceneRenderer,
    camera_from_mujoco,
    close_shared_renderers,
    shared_renderer,
)
from plant.sim.variation import Variation, apply_variation, sample_variation
from vsdata import DatasetInfo
from vsdata.camera import Camera
from vsdata.cards import Card
from vsdata.crop import CropGeometry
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


class Readings(NamedTuple):
    """What the cell reads off the plant at one instant (see :meth:`Plant.readings`)."""

    t: float
    tcp: FloatArray
    force: float
    depth: float
    inserted: bool


def _pristine(card: Card) -> tuple[str, str, mujoco.MjModel, tuple[Camera, ...]]:
    """The card's MJCF, its cache key, the compiled model without variation and its cameras.

    Compiled once per card file content; every plant gets a copy (``mj_copyModel``).
    """
    key = f"{card.path}:{card.fingerprint()}"
    if key not in _PRISTINE:
        xml = build_mjcf(card)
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


class Plant:
    """The simulated insertion cell for one component and one insertion's variation."""

    def __init__(self, card: Card, variation: Variation | None = None, seed: int = 0):
        self.card = card
        self.variation = variation if variation is not None else sample_variation(card, seed)
        self.seed = seed
        self._key, self.mjcf, pristine, self._nominal_cameras = _pristine(card)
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
        self.reset()

    # --- control and stepping -------------------------------------------------

    @property
    def start_position(self) -> FloatArray:
        """Where :meth:`reset` puts the TCP: the approach height above the nominal hole."""
        out: FloatArray = NOMINAL_HOLE - self.card.robot.approach_height * L_DIRECTION
        return out

    def reset(self, start: ArrayLike | None = None) -> None:
        """Back to rest at ``start`` (default :attr:`start_position`), time 0."""
        p = self.start_position if start is None else np.asarray(start, dtype=np.float64)
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:3] = p
        self.data.ctrl[:3] = p
        self._bad_seen = sum(w.number for w in self._warnings)
        self._dirty = True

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
        """Simulator truth: the hole-pattern centre on the board top (evaluation only)."""
        b = self.variation.board_offset
        return NOMINAL_HOLE + np.array([b[0], b[1], 0.0])

    @property
    def true_success_tcp(self) -> FloatArray:
        """Simulator truth: the TCP position over ``true_hole`` at which the pins are centred.

        The true hole minus the grasp offset minus the mean bent-pin tip
        deflection, at the board top surface (evaluation only).
        """
        g = np.asarray(self.variation.grasp_offset)
        tips = self.variation.mean_tip_deflection
        off = np.array([g[0] + tips[0], g[1] + tips[1], 0.0])
        out: FloatArray = self.true_hole - off
        return out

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

    def _renderer_for(self, width: int, height: int) -> SceneRenderer:
        shadows = self.card.cameras.shadows
        return shared_renderer(self.model, self._key, width, height, shadows)

    def render(self, groups: Sequence[int] | None = None) -> list[NDArray[np.uint8]]:
        """Every camera's full image ``uint8 [H, W, 3]`` (true cameras).

        ``groups`` shows only those geom groups (see :mod:`plant.sim.mjcf`), e.g.
        ``(0, 1)`` the board alone; default: everything visible.
        """
        self._sync()
        renderer = self._renderer_for(*self.card.cameras.image_size)
        renderer.set_groups(VISIBLE_GROUPS if groups is None else groups)
        return [renderer.render(self.model, self.data, n) for n in self._names]

    def crops(self, groups: Sequence[int] | None = None) -> NDArray[np.uint8]:
        """Crops ``uint8 [cams, r, r, 3]`` around the nominal ``h`` with the nominal calibration."""
        return self._crops.extract(self.render(groups))

    def crops_from(self, images: list[NDArray[np.uint8]]) -> NDArray[np.uint8]:
        """The crops of full images from :meth:`render` (render once, keep both)."""
        return self._crops.extract(images)

    @property
    def crop_geometries(self) -> tuple[CropGeometry, ...]:
        """Where each camera's crop lies in its full image (nominal calibration)."""
        return self._crops.geometries

    def render_camera(self, camera: str, width: int, height: int) -> NDArray[np.uint8]:
        """An image of any model camera (e.g. ``overview``) at another size (pictures only)."""
        self._sync()
        renderer = self._renderer_for(width, height)
        renderer.set_groups(VISIBLE_GROUPS)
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
