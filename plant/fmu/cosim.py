"""A co-simulation master (fmpy) for the pegvs FMU, driving the pure controllers.

:class:`FmuPlant` puts the FMU behind the part of the :class:`plant.Plant`
interface that :func:`plant.cell.loop.run_controller` uses (``time``,
``tcp_position``, ``force_along_l``, ``inserted``, ``set_target``, ``step``,
``crops``; and ``occlusion`` for the evaluation; of a turning eye-in-hand export also
``set_pose_target``, ``tcp_angles``, ``tcp_rotation``, ``tcp_pose``, ``hand_eye``,
``camera_pose``, ``tcp_pose_of_camera``, ``render_eye``, ``eye_view``, ``eye_camera`` and
``eye_occlusion``, as :class:`plant.sim.eye_plant.EyePlant` has them: the
:class:`plant.cell.pbvs_loop.EyeInHandPlant` that :func:`plant.cell.pbvs_loop.run_pbvs`
drives), so the very same master loops and the very same controllers run
against the Python plant and against the FMU: ``step(n)`` is one FMI
communication step of ``n`` MuJoCo timesteps.  :func:`run_cosim` runs the
spiral search or the visual servo followed by the spiral (FMI 3.0, cameras
needed) and returns the :class:`plant.cell.loop.Outcome`.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant.cell.loop import DEFAULT_MAX_TIME, Outcome, run_controller, spiral_insert
from plant.errors import FmuError
from plant.fmu._linked import MujocoVersionWarning, linked_mujoco, mujoco_mismatch
from plant.fmu._variables import (
    CONDITION_PARAMETERS,
    VR_CAPTURE_TIME,
    VR_COVERED0,
    VR_CROP0,
    VR_CROP_BINARY0,
    VR_DEPTH,
    VR_EXPOSE,
    VR_EYE,
    VR_EYE_BINARY,
    VR_EYE_COVERED,
    VR_FORCE,
    VR_INSERTED,
    VR_ROT_TARGET,
    VR_SEED,
    VR_SIM_TIME,
    VR_START,
    VR_START_ROT,
    VR_TARGET,
    VR_TCP,
    VR_TCP_ROT,
    VR_TRUE_HOLE,
    VR_VARIATION0,
    base_parameters,
    variation_vector,
)
from plant.sim.conditions import NONE, World, height_range
from plant.sim.physics import L_DIRECTION, NOMINAL_HOLE
from plant.sim.variation import Variation
from vsdata.camera import Camera
from vsdata.cards import Card, load_card
from vsdata.types import FloatArray


class _Kinematics:
    """The exported turning model compiled here (``resources/model.xml``), for kinematics
    only: the TCP rotation of the hinge angles and the eye-in-hand camera's pose, computed
    as :class:`plant.sim.eye_plant.EyePlant` computes them from its own state (MuJoCo's
    forward kinematics), so that a master gets them bit for bit from the FMU's outputs
    (``tcp.x`` .. and ``tcp.rx`` ..; the export checks that the text compiles to the Python
    plant's model)."""

    def __init__(self, xml: Path) -> None:
        import mujoco

        from plant.sim.eye_in_hand import CAMERA
        from plant.sim.eye_plant import HINGES
        from vsdata.pose import homogeneous

        try:
            self.model = mujoco.MjModel.from_xml_path(str(xml))
        except ValueError as exc:
            raise FmuError(f"the FMU's model does not compile here: {exc}") from None
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.body = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "tcp"))
        self.cam = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA))
        self.hinges = [
            int(m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"tcp_j{n}")])
            for n in HINGES
        ]
        if self.body < 0 or self.cam < 0 or min(self.hinges) < 0:
            raise FmuError("the FMU's model has no turning TCP with the camera 'eye'")
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, np.array(m.cam_quat[self.cam]))
        flip = np.diag([1.0, -1.0, -1.0])  # OpenCV camera axes from MuJoCo's
        self.tcp_T_eye = homogeneous(mat.reshape(3, 3) @ flip, m.cam_pos[self.cam])
        self._mujoco = mujoco

    def _pose(self, angles: FloatArray, position: FloatArray | None = None) -> None:
        mj, m, d = self._mujoco, self.model, self.data
        d.qpos[self.hinges] = angles
        mj.mj_kinematics(m, d)
        if position is not None:  # the FMU's TCP position is the body's (framepos, ipos 0)
            d.xpos[self.body] = position
            mj.mj_camlight(m, d)

    def rotation(self, angles: FloatArray) -> FloatArray:
        """``wRtcp`` of the hinge angles (the TCP body's ``xmat``)."""
        self._pose(angles)
        out: FloatArray = self.data.xmat[self.body].reshape(3, 3).copy()
        return out

    def camera(self, position: FloatArray, angles: FloatArray, width: int, height: int) -> Camera:
        """The eye-in-hand camera with the TCP at ``position`` turned by ``angles``."""
        from plant.sim.eye_in_hand import CAMERA
        from plant.sim.render import camera_from_mujoco

        self._pose(angles, position)
        return camera_from_mujoco(self.model, self.data, CAMERA, width, height)


def _fmu_world(unpacked: Path) -> World:
    """The world an FMU was exported in (``resources/variations.json``; before the conditions:
    the clean world)."""
    import json

    try:
        table = json.loads((unpacked / "resources" / "variations.json").read_text())
    except (OSError, ValueError):
        return NONE
    return World.from_dict(table.get("world")) if isinstance(table, dict) else NONE


class FmuPlant:
    """One FMU instance under fmpy, shaped like the plant :func:`run_controller` drives.

    ``seed`` selects the variation from the FMU's seed table; ``variation``
    (which wins) sets the ``variation.*`` parameters with ``seed = -1``;
    ``start`` is where the TCP rests at time 0 (default the FMU's start) and, of a turning
    eye-in-hand export, ``start_rotation`` (``wRtcp``) how it is turned there (the
    ``start.rx/ry/rz`` parameters, as :meth:`plant.sim.eye_plant.EyePlant.reset`; default
    unturned).  ``mujoco_version`` is the MuJoCo the FMU runs; where it is not this
    process's, opening it warns (:class:`plant.fmu.MujocoVersionWarning`, one line).
    """

    def __init__(
        self,
        fmu: str | os.PathLike[str],
        *,
        seed: int | None = None,
        variation: Variation | None = None,
        start: ArrayLike | None = None,
        start_rotation: ArrayLike | None = None,
        instance_name: str = "pegvs",
        logging: bool = False,
    ) -> None:
        from fmpy import extract, read_model_description

        self.path = Path(fmu)
        if not self.path.is_file():
            raise FmuError(f"no FMU at {self.path}")
        try:
            self.md = read_model_description(str(self.path))
        except Exception as exc:  # fmpy raises plain exceptions for broken archives
            raise FmuError(f"{self.path} is not a readable FMU: {exc}") from None
        self.fmi_version = 3 if self.md.fmiVersion.startswith("3") else 2
        self._dir = Path(extract(str(self.path), tempfile.mkdtemp(prefix="pegvs-fmu-")))
        self._fmu: Any = None
        try:
            import mujoco

            self.mujoco_version = linked_mujoco(self._dir)
            note = mujoco_mismatch(self.mujoco_version, mujoco.__version__)
            if note:
                warnings.warn(f"{self.path.name}: {note}", MujocoVersionWarning, stacklevel=2)
            self.card: Card = load_card(self._dir / "resources" / "card.toml")
            self.world = _fmu_world(self._dir)
            self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
            self.n_variation = sum(
                1 for v in self.md.modelVariables if VR_VARIATION0 <= v.valueReference < VR_CROP0
            )
            # FMI 3.0 FMUs exported with cameras=False (--no-cameras) have no crop outputs
            self.has_cameras = any(name.endswith(".crop_bytes") for name in self.vr)
            # FMUs exported since the covered fractions have camera.camJ.covered outputs
            self.has_covered = "camera.cam0.covered" in self.vr
            # the turning eye-in-hand export (--eye-in-hand): hinges, and the eye's image
            self.has_hinges = "tcp.target.rx" in self.vr
            self.has_eye = "camera.eye.image_bytes" in self.vr
            self.has_eye_covered = "camera.eye.covered" in self.vr
            self.timestep = float(self.md.defaultExperiment.stepSize)
            self._kin: _Kinematics | None = None
            self.model = SimpleNamespace(opt=SimpleNamespace(timestep=self.timestep))
            angles = None if start_rotation is None else self._start_angles(start_rotation)
            self._instantiate(instance_name, logging)
            self._initialize(seed, variation, start, angles)
        except BaseException:
            self.close()
            raise
        self._steps = 0
        self._exposures = 0
        if "camera.expose" in self.vr:  # an FMU made before exposures: crops at mid-exposure
            self.begin_exposure = self._begin_exposure

    # --- set-up ---------------------------------------------------------------

    def _instantiate(self, name: str, logging: bool) -> None:
        from fmpy.fmi2 import FMU2Slave
        from fmpy.fmi3 import FMU3Slave

        common = {
            "unzipDirectory": str(self._dir),
            "modelIdentifier": self.md.coSimulation.modelIdentifier,
            "instanceName": name,
        }
        if self.fmi_version == 2:
            self._fmu = FMU2Slave(guid=self.md.guid, **common)
        else:
            self._fmu = FMU3Slave(guid=self.md.instantiationToken, **common)
        try:
            self._fmu.instantiate(loggingOn=logging)
        except Exception as exc:
            raise FmuError(f"cannot instantiate {self.path.name}: {exc}") from None

    def _start_angles(self, rotation: ArrayLike) -> list[float]:
        """The hinge angles of a start rotation ``wRtcp`` (:func:`plant.sim.eye_plant.euler_xyz`,
        as ``EyePlant.reset`` takes them)."""
        from plant.sim.eye_plant import euler_xyz
        from vsdata.errors import PoseError

        self._require_hinges()
        try:
            return [float(v) for v in euler_xyz(rotation)]
        except PoseError as exc:
            raise FmuError(f"start rotation: {exc}") from None

    def _initialize(
        self,
        seed: int | None,
        variation: Variation | None,
        start: ArrayLike | None,
        angles: list[float] | None,
    ) -> None:
        f = self._fmu
        try:
            if self.fmi_version == 2:
                f.setupExperiment(startTime=0.0)
            else:
                f.enterInitializationMode(startTime=0.0)
            set_int = f.setInteger if self.fmi_version == 2 else f.setInt32
            if variation is not None:
                set_int([VR_SEED], [-1])
                base = base_parameters(self.card)
                clutter = max(self.n_variation - base - CONDITION_PARAMETERS, 0)
                values = variation_vector(variation, clutter)[: self.n_variation]
                self._set_real([VR_VARIATION0 + i for i in range(len(values))], values)
            elif seed is not None:
                set_int([VR_SEED], [int(seed)])
            if start is not None:
                self._set_real(list(VR_START), [float(v) for v in np.asarray(start)])
            if angles is not None:
                self._set_real(list(VR_START_ROT), angles)
            if self.fmi_version == 2:
                f.enterInitializationMode()
            f.exitInitializationMode()
        except Exception as exc:
            raise FmuError(f"initialising {self.path.name} failed: {exc}") from None

    def _set_real(self, vrs: list[int], values: list[float]) -> None:
        if self.fmi_version == 2:
            self._fmu.setReal(vrs, values)
        else:
            self._fmu.setFloat64(vrs, values)

    def _get_real(self, vrs: list[int]) -> list[float]:
        if self.fmi_version == 2:
            return list(self._fmu.getReal(vrs))
        return list(self._fmu.getFloat64(vrs))

    # --- the plant interface of run_controller -----------------------------------

    @property
    def time(self) -> float:
        """MuJoCo's time inside the FMU (bit-identical to :attr:`plant.Plant.time`)."""
        return self._get_real([VR_SIM_TIME])[0]

    @property
    def start_position(self) -> FloatArray:
        """Where the TCP rested at time 0 (the FMU's ``start.*`` parameters)."""
        return np.asarray(self._get_real(list(VR_START)))

    @property
    def timestep_count(self) -> int:
        """MuJoCo steps taken through :meth:`step`."""
        return self._steps

    @property
    def tcp_position(self) -> FloatArray:
        """The TCP position (world, metres)."""
        return np.asarray(self._get_real(list(VR_TCP)))

    @property
    def force_along_l(self) -> float:
        """Force along ``l`` (N)."""
        return self._get_real([VR_FORCE])[0]

    @property
    def insertion_depth(self) -> float:
        """Pin-tip depth below the board top (m)."""
        return self._get_real([VR_DEPTH])[0]

    @property
    def inserted(self) -> bool:
        """The FMU's insertion flag."""
        return bool(self._fmu.getBoolean([VR_INSERTED])[0])

    @property
    def true_hole(self) -> FloatArray:
        """Simulator truth (evaluation only): the hole-pattern centre on the board top."""
        out: FloatArray = NOMINAL_HOLE + np.asarray(self._get_real(list(VR_TRUE_HOLE)))
        return out

    @property
    def nominal_hole(self) -> FloatArray:
        """The hole position ``h`` the cell believes."""
        return NOMINAL_HOLE.copy()

    @property
    def board_height_range(self) -> float:
        """How far the board may sit off its nominal height in the FMU's world."""
        return height_range(self.card, self.world)

    @property
    def l(self) -> FloatArray:  # noqa: E743 - the paper's name
        """Insertion direction (world, unit)."""
        return L_DIRECTION.copy()

    def set_target(self, p: ArrayLike) -> None:
        """Set the TCP target (the FMU rejects NaN and targets outside its workspace)."""
        target = [float(v) for v in np.asarray(p, dtype=np.float64).reshape(3)]
        try:
            self._set_real(list(VR_TARGET), target)
        except Exception as exc:
            raise FmuError(f"the FMU refused target {target}: {exc}") from None

    # --- the turning eye-in-hand export ----------------------------------------------

    def _require_hinges(self) -> None:
        if not self.has_hinges:
            raise FmuError(
                f"{self.path.name} has no TCP rotation (tcp.target.rx ..): export it with"
                " --eye-in-hand"
            )

    def set_rotation_target(self, angles: ArrayLike) -> None:
        """Set the hinge angle targets ``(rx, ry, rz)`` (radians, ``wRtcp = Rx Ry Rz``; the
        FMU rejects NaN and angles beyond its range)."""
        self._require_hinges()
        q = [float(v) for v in np.asarray(angles, dtype=np.float64).reshape(3)]
        try:
            self._set_real(list(VR_ROT_TARGET), q)
        except Exception as exc:
            raise FmuError(f"the FMU refused rotation target {q}: {exc}") from None

    def set_pose_target(self, p: ArrayLike, rotation: ArrayLike) -> None:
        """Set the TCP target pose: position (world, metres) and rotation ``wRtcp``
        (:meth:`plant.sim.eye_plant.EyePlant.set_pose_target`)."""
        from plant.sim.eye_plant import euler_xyz

        self._require_hinges()
        q = euler_xyz(rotation)
        self.set_target(p)
        self.set_rotation_target(q)

    @property
    def start_angles(self) -> FloatArray:
        """The hinge angles the TCP rested at at time 0 (radians; ``start.rx/ry/rz``)."""
        self._require_hinges()
        return np.asarray(self._get_real(list(VR_START_ROT)))

    @property
    def rotation_target(self) -> FloatArray:
        """The hinge angle targets (radians)."""
        self._require_hinges()
        return np.asarray(self._get_real(list(VR_ROT_TARGET)))

    @property
    def tcp_angles(self) -> FloatArray:
        """The measured hinge angles ``(rx, ry, rz)`` (radians; ``EyePlant.data.qpos[3:6]``)."""
        self._require_hinges()
        return np.asarray(self._get_real(list(VR_TCP_ROT)))

    def _kinematics(self) -> _Kinematics:
        """The kinematic mirror of the exported model (built on first use)."""
        self._require_hinges()
        if self._kin is None:
            self._kin = _Kinematics(self._dir / "resources" / "model.xml")
        return self._kin

    @property
    def tcp_rotation(self) -> FloatArray:
        """The measured TCP rotation ``wRtcp = Rx(rx) Ry(ry) Rz(rz)`` of the hinge angles, as
        MuJoCo composes it (bit for bit :attr:`plant.sim.eye_plant.EyePlant.tcp_rotation`)."""
        return self._kinematics().rotation(self.tcp_angles)

    @property
    def tcp_pose(self) -> FloatArray:
        """The measured TCP pose ``wTtcp`` (4x4, metres; as
        :attr:`plant.sim.eye_plant.EyePlant.tcp_pose`)."""
        from vsdata.pose import homogeneous

        return homogeneous(self.tcp_rotation, self.tcp_position)

    @property
    def hand_eye(self) -> FloatArray:
        """``tcpTc``: the eye-in-hand camera (OpenCV axes) in the TCP frame, from the
        exported model's camera ``eye``."""
        return self._kinematics().tcp_T_eye.copy()

    def camera_pose(self, tcp_pose: ArrayLike | None = None) -> FloatArray:
        """``wTc`` of the eye-in-hand camera with the TCP at ``tcp_pose`` (default: the
        measured one)."""
        T = self.tcp_pose if tcp_pose is None else np.asarray(tcp_pose, dtype=np.float64)
        out: FloatArray = T @ self._kinematics().tcp_T_eye
        return out

    def tcp_pose_of_camera(self, wTc: ArrayLike) -> FloatArray:
        """``wTtcp`` that puts the eye-in-hand camera at ``wTc``."""
        from vsdata.pose import inverse

        out: FloatArray = np.asarray(wTc, dtype=np.float64) @ inverse(self._kinematics().tcp_T_eye)
        return out

    def eye_camera(self) -> Camera:
        """The eye-in-hand camera's calibration at the current state (world-from-camera), as
        :meth:`plant.sim.eye_plant.EyePlant.eye_camera` computes it: the mirror's kinematics
        of the FMU's hinge angles, its TCP position the FMU's."""
        eye = self.card.eye_in_hand
        assert eye is not None  # the export requires it
        w, h = eye.image_size
        return self._kinematics().camera(self.tcp_position, self.tcp_angles, w, h)

    def eye_view(self, image: NDArray[np.uint8] | None = None) -> NDArray[np.uint8]:
        """The pose net's input: ``image`` (default a new :meth:`render_eye`) area-averaged to
        the card's ``[eye_in_hand] resolution`` (:meth:`plant.sim.eye_plant.EyePlant.eye_view`)."""
        import cv2

        img = self.render_eye() if image is None else image
        eye = self.card.eye_in_hand
        assert eye is not None
        r = eye.resolution
        return np.asarray(cv2.resize(img, (r, r), interpolation=cv2.INTER_AREA), dtype=np.uint8)

    @property
    def eye_occlusion(self) -> float:
        """The fraction of the eye-in-hand image the occluders cover at the current state's
        capture (``camera.eye.covered``, measured inside the FMU by a segmentation render; 0
        without the eye view's occluder in view), bit for bit
        :attr:`plant.sim.eye_plant.EyePlant.eye_occlusion`.  Read on a new state it makes that
        state a capture, as an image read does.  An FMU without that output (FMI 2.0,
        ``--no-cameras``, or exported before it): 0 in a world without occluders, NaN in one
        with them."""
        self._require_hinges()
        if not self.has_eye_covered:
            return math.nan if "occluders" in self.world.features(self.card) else 0.0
        try:
            (value,) = self._get_real([VR_EYE_COVERED])
        except Exception as exc:
            raise FmuError(f"reading the eye view's covered fraction failed: {exc}") from None
        return float(value)

    def render_eye(self, via: str = "binary") -> NDArray[np.uint8]:
        """The eye-in-hand image ``uint8 [H, W, 3]`` of the current state, rendered inside the
        FMU (``camera.eye.image_bytes``, or ``camera.eye.image`` with ``via="array"``)."""
        if not self.has_eye:
            raise FmuError(
                f"{self.path.name} has no eye-in-hand image output: export it with"
                " --eye-in-hand --fmi 3 and cameras"
            )
        if via not in ("binary", "array"):
            raise FmuError(f"via must be 'binary' or 'array', got {via!r}")
        eye = self.card.eye_in_hand
        assert eye is not None  # the export requires it
        w, h = eye.image_size
        n = w * h * 3
        try:
            if via == "binary":
                (raw,) = self._fmu.getBinary([VR_EYE_BINARY])
                return np.frombuffer(raw, dtype=np.uint8, count=n).reshape(h, w, 3).copy()
            values = self._fmu.getUInt8([VR_EYE], nValues=n)
            return np.asarray(values, dtype=np.uint8).reshape(h, w, 3)
        except Exception as exc:
            raise FmuError(f"reading the eye-in-hand image failed: {exc}") from None

    def step(self, n: int = 1) -> None:
        """One communication step of ``n`` MuJoCo timesteps."""
        if n < 0:
            raise FmuError(f"cannot step a negative number of steps ({n})")
        if n == 0:
            return
        t = self._steps * self.timestep
        try:
            self._fmu.doStep(currentCommunicationPoint=t, communicationStepSize=n * self.timestep)
        except Exception as exc:
            raise FmuError(f"doStep at t = {t:.6f} s failed: {exc}") from None
        self._steps += n

    def _begin_exposure(self) -> None:
        """Trigger an exposure at the current state (the FMU's ``camera.expose``): the FMU
        renders the card's ``subframes`` along the TCP as it steps and averages them
        (:meth:`plant.sim.physics.Plant.begin_exposure` does the same)."""
        self._exposures += 1
        try:
            self._fmu.setInt32([VR_EXPOSE], [self._exposures])
        except Exception as exc:
            raise FmuError(f"the FMU refused an exposure: {exc}") from None

    def add_subframe(self) -> None:
        """Nothing: the FMU takes its sub-frames itself while it steps."""

    def end_exposure(self) -> NDArray[np.uint8]:
        """The crops of the last finished exposure."""
        return self.crops()

    @property
    def capture_time(self) -> float:
        """The FMU's mid-exposure time of its last finished exposure (-1: none yet)."""
        (value,) = self._fmu.getFloat64([VR_CAPTURE_TIME])
        return float(value)

    def crops(self, via: str = "binary") -> NDArray[np.uint8]:
        """Every camera's crop ``uint8 [cams, r, r, 3]``, rendered inside the FMU (FMI 3.0).

        ``via`` reads the ``camera.camJ.crop_bytes`` Binary outputs (fast) or the
        ``camera.camJ.crop`` UInt8 array outputs (``"array"``); both carry the same
        bytes.  A crop is rendered once per state: reading it again is a copy.
        """
        if self.fmi_version != 3:
            raise FmuError(
                f"{self.path.name} is an FMI 2.0 FMU without cameras; export with --fmi 3"
            )
        if not self.has_cameras:
            raise FmuError(f"{self.path.name} was exported without camera outputs (--no-cameras)")
        if via not in ("binary", "array"):
            raise FmuError(f"via must be 'binary' or 'array', got {via!r}")
        r = self.card.cameras.resolution
        n = r * r * 3
        out = np.empty((self.card.cameras.count, r, r, 3), dtype=np.uint8)
        for j in range(self.card.cameras.count):
            try:
                if via == "binary":
                    (raw,) = self._fmu.getBinary([VR_CROP_BINARY0 + j])
                    out[j] = np.frombuffer(raw, dtype=np.uint8, count=n).reshape(r, r, 3)
                else:
                    values = self._fmu.getUInt8([VR_CROP0 + j], nValues=n)
                    out[j] = np.asarray(values, dtype=np.uint8).reshape(r, r, 3)
            except Exception as exc:
                raise FmuError(f"reading the crop of cam{j} failed: {exc}") from None
        return out

    @property
    def occlusion(self) -> NDArray[np.float32]:
        """Per camera, the fraction of its crop an occluder covers at the capture the crops
        show (the ``camera.camJ.covered`` outputs, measured inside the FMU by a segmentation
        render; zeros without occluders in view), as float32 like
        :attr:`plant.sim.physics.Plant.occlusion`.  Read on a new state it makes that state
        a capture, as a crop read does; after an exposure, the exposure's (where it began)."""
        if not self.has_covered:
            raise FmuError(
                f"{self.path.name} has no covered-fraction outputs (camera.camJ.covered):"
                " export it again with --fmi 3 and cameras"
            )
        n = self.card.cameras.count
        try:
            values = self._fmu.getFloat64([VR_COVERED0 + j for j in range(n)])
        except Exception as exc:
            raise FmuError(f"reading the covered fractions failed: {exc}") from None
        return np.asarray(values, dtype=np.float64).astype(np.float32)

    def get_state(self) -> bytes:
        """The FMU state, serialized (self-contained: variation, time, physics, targets)."""
        f = self._fmu
        try:
            state = f.getFMUstate() if self.fmi_version == 2 else f.getFMUState()
            try:
                raw = (
                    f.serializeFMUstate(state)
                    if self.fmi_version == 2
                    else f.serializeFMUState(state)
                )
            finally:
                if self.fmi_version == 2:
                    f.freeFMUstate(state)
                else:
                    f.freeFMUState(state)
        except Exception as exc:
            raise FmuError(f"getting the FMU state failed: {exc}") from None
        return bytes(raw) + self._steps.to_bytes(8, "little")

    def set_state(self, state: bytes) -> None:
        """Restore a state from :meth:`get_state` (of this or another instance of the FMU)."""
        f = self._fmu
        raw, steps = state[:-8], int.from_bytes(state[-8:], "little")
        try:
            if self.fmi_version == 2:
                s = f.deSerializeFMUstate(raw)
                try:
                    f.setFMUstate(s)
                finally:
                    f.freeFMUstate(s)
            else:
                s = f.deserializeFMUState(raw)
                try:
                    f.setFMUState(s)
                finally:
                    f.freeFMUState(s)
        except Exception as exc:
            raise FmuError(f"restoring the FMU state failed: {exc}") from None
        self._steps = steps
        if "camera.expose" in self.vr:  # the trigger counter is the state's: count on from it
            (self._exposures,) = self._fmu.getInt32([VR_EXPOSE])

    def close(self) -> None:
        """Terminate and free the instance, remove the unpacked FMU."""
        if self._fmu is not None:
            with contextlib.suppress(Exception):  # in an error state freeing is what matters
                self._fmu.terminate()
            self._fmu.freeInstance()
            self._fmu = None
        shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self) -> FmuPlant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class CosimResult:
    """What :func:`run_cosim` did."""

    controller: str
    fmu: str
    fmi_version: int
    seed: int | None
    start: FloatArray
    outcome: Outcome
    true_hole_offset: FloatArray  # evaluation only

    def as_dict(self, with_trajectory: bool = True) -> dict[str, Any]:
        """JSON-ready form (outcome, trajectory, truth)."""
        return {
            "controller": self.controller,
            "fmu": self.fmu,
            "fmi_version": self.fmi_version,
            "seed": self.seed,
            "start": self.start.tolist(),
            "outcome": self.outcome.as_dict(with_trajectory=with_trajectory),
            "true_hole_offset": self.true_hole_offset.tolist(),
        }


CONTROLLERS = ("spiral", "servo", "continuous")
"""The controllers :func:`run_cosim` runs."""


def run_cosim(
    fmu: str | os.PathLike[str],
    controller: str,
    *,
    model: str | None = None,
    registry: str | os.PathLike[str] | None = None,
    seed: int | None = None,
    offset: ArrayLike = (0.0, 0.0),
    control_period: float | None = None,
    max_time: float = DEFAULT_MAX_TIME,
) -> CosimResult:
    """Run ``controller`` (``spiral``, ``servo`` or ``continuous``) against the FMU from its
    start position.

    ``offset`` (metres, in the board plane) moves the start away from the
    approach point above the nominal hole — an initial error for the
    controller to remove.  ``servo`` (stop-and-go) and ``continuous`` load ``model``
    (default ``<card>@deployed``) from the model registry and need an FMI 3.0 FMU; the
    continuous servo's captures while moving are the FMU's own exposures (its sub-frames
    averaged: blur), or the crops at mid-exposure of an FMU exported before exposures.
    """
    if controller not in CONTROLLERS:
        raise FmuError(f"unknown controller {controller!r} ({', '.join(CONTROLLERS)})")
    off = np.asarray(offset, dtype=np.float64).reshape(-1)
    if off.shape != (2,) or not np.all(np.isfinite(off)):
        raise FmuError(f"offset must be two finite numbers, got {offset!r}")
    card = read_card(fmu)
    start = (
        NOMINAL_HOLE - card.robot.approach_height * L_DIRECTION + np.array([off[0], off[1], 0.0])
    )
    with FmuPlant(fmu, seed=seed, start=start) as plant:
        if controller != "spiral" and plant.fmi_version != 3:
            raise FmuError(
                f"the servo needs camera crops: {plant.path.name} is FMI 2.0; export with --fmi 3"
            )
        if controller != "spiral" and not plant.has_cameras:
            raise FmuError(
                f"the servo needs camera crops: {plant.path.name} was exported with --no-cameras"
            )
        driven = cast(Any, plant)
        if controller == "spiral":
            outcome = spiral_insert(
                driven, card, start, record=True, control_period=control_period, max_time=max_time
            )
        else:
            servo = _servo_controller(
                card, model or f"{card.name}@deployed", registry, controller == "continuous"
            )
            outcome = run_controller(
                driven, servo, start=start, control_period=control_period, max_time=max_time
            )
        truth = plant.true_hole - plant.nominal_hole
        return CosimResult(controller, str(fmu), plant.fmi_version, seed, start, outcome, truth)


def read_card(fmu: str | os.PathLike[str]) -> Card:
    """The card an FMU was exported from (its ``resources/card.toml``), without instantiating it."""
    import zipfile

    path = Path(fmu)
    if not path.is_file():
        raise FmuError(f"no FMU at {path}")
    try:
        with zipfile.ZipFile(path) as zf:
            data = zf.read("resources/card.toml")
    except (zipfile.BadZipFile, KeyError, OSError) as exc:
        raise FmuError(f"{path} is not a pegvs FMU (resources/card.toml): {exc}") from None
    with tempfile.TemporaryDirectory(prefix="pegvs-card-") as tmp:
        card_path = Path(tmp) / "card.toml"
        card_path.write_bytes(data)
        return load_card(card_path)


def _servo_controller(
    card: Card, ref: str, registry: str | os.PathLike[str] | None, continuous: bool = False
) -> Any:
    """Visual servo (Algorithm 1; stop-and-go, or :class:`ContinuousServo`) with the
    registry's model, then the spiral where it ends."""
    from plant.cell.controllers import SpiralSearch
    from plant.cell.controllers.chain import Chain
    from plant.cell.controllers.continuous import ContinuousServo
    from plant.cell.controllers.servo import ServoThenSpiral, VisualServo
    from plant.cell.servo_model import load_servo

    model = load_servo(ref, registry)  # ServoModelError: vsplant prints it, exit 2
    model.require_card(card)
    l = L_DIRECTION  # noqa: E741
    if continuous:
        stage = ContinuousServo.from_regressor(
            model.regressor, model.geometry, card, l=l, contact_plane=NOMINAL_HOLE
        )
        return Chain(
            [("continuous", stage)],
            lambda centre: SpiralSearch.from_card(card, centre, l),
            l,
            NOMINAL_HOLE,
        )
    servo = VisualServo.from_regressor(
        model.regressor, model.geometry, card, l=l, contact_plane=NOMINAL_HOLE
    )
    return ServoThenSpiral(servo, lambda centre: SpiralSearch.from_card(card, centre, l))


@dataclass(frozen=True)
class PbvsCosimResult:
    """What :func:`run_pbvs_cosim` did."""

    fmu: str
    seed: int | None
    estimator: str
    start: FloatArray  # the start's c0Tc as (x, y, z, θu)
    outcome: Any  # plant.cell.pbvs_loop.PbvsOutcome

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (the outcome's summary and each tick's estimate and screw)."""
        return {
            "fmu": self.fmu,
            "seed": self.seed,
            "estimator": self.estimator,
            "start": self.start.tolist(),
            "outcome": self.outcome.as_dict(),
            "ticks": [
                {
                    "t": k.t,
                    "status": k.step.status,
                    "estimate": k.estimate.tolist(),
                    "true_c0Tc": k.true_c0Tc.tolist(),
                    "v": k.step.v.tolist(),
                    "w": k.step.w.tolist(),
                }
                for k in self.outcome.ticks
            ],
        }


def run_pbvs_cosim(
    fmu: str | os.PathLike[str],
    regressor: Any | None,
    start: ArrayLike,
    *,
    dof: int = 4,
    seed: int | None = None,
    settings: Any | None = None,
    inference_time: float = 0.005,
    max_time: float = 120.0,
    estimator: str = "pose net",
    refine: bool = False,
) -> PbvsCosimResult:
    """PBVS (:func:`plant.cell.pbvs_loop.run_pbvs`) through a turning eye-in-hand FMU
    (``--eye-in-hand``): the pose net ``regressor`` (None: the simulator's truth, the check
    of the loop) servos the camera from ``start`` (its ``c0Tc`` as x, y, z, θu) back to the
    desired pose ``net(I*)``.  ``r0`` and ``I*`` are the FMU's own at rest at its start
    position, unturned; the run's instance starts at rest at the start pose (``start.*`` and
    ``start.rx/ry/rz``), as ``EyePlant.reset(p, rotation)`` starts the Python plant.
    ``refine``: the net's estimates refined by aligning the FMU's eye image to ``I*``
    (:class:`plant.cell.refine.PhotometricRefiner`, the nominal board's plane)."""
    from plant.cell.controllers.pbvs import PbvsLimits, PbvsSettings, PoseServo
    from plant.cell.pbvs_loop import (
        NetEstimator,
        PoseEstimator,
        SimulatorTruthEstimator,
        camera_truth,
        run_pbvs,
    )
    from plant.cell.refine import PhotometricRefiner
    from plant.sim.eye_in_hand import board_plane
    from vsdata.pose import inverse, pose_from_vector

    vector = np.asarray(start, dtype=np.float64).reshape(-1)
    if vector.shape != (6,) or not np.all(np.isfinite(vector)):
        raise FmuError(f"start must be 6 finite numbers (x, y, z, θu), got {start!r}")
    if refine and regressor is None:
        raise FmuError("the refinement refines a pose net's estimates: give a pose model")
    net: PoseEstimator | None = None if regressor is None else NetEstimator(regressor, dof)
    with FmuPlant(fmu, seed=seed) as ref:
        if not (ref.has_hinges and ref.has_eye):
            raise FmuError(
                f"PBVS needs the turning eye-in-hand FMU: export {ref.path.name} with"
                " --eye-in-hand --fmi 3"
            )
        wTc0 = camera_truth(ref)
        hand_eye = ref.hand_eye
        reference = ref.render_eye()  # I*
        desired = np.eye(4) if net is None else net(reference)  # net(I*)
        if net is not None and refine:
            camera = ref.eye_camera()
            net = PhotometricRefiner(net, reference, desired, camera.K, board_plane(camera))
        tcp = ref.tcp_pose_of_camera(wTc0 @ pose_from_vector(vector))
        card = ref.card
    cfg = settings or PbvsSettings(gain=5.0, period=0.1, max_steps=100)
    with FmuPlant(fmu, seed=seed, start=tcp[:3, 3], start_rotation=tcp[:3, :3]) as plant:
        servo = PoseServo(desired, PbvsLimits.from_card(card), cfg, hand_eye=inverse(hand_eye))
        estimate = net or SimulatorTruthEstimator(plant, wTc0)
        outcome = run_pbvs(
            plant, servo, estimate, wTc0, inference_time=inference_time, max_time=max_time
        )
    name = "simulator truth" if net is None else estimator
    return PbvsCosimResult(str(fmu), seed, name, vector, outcome)
