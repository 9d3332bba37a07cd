"""PBVS against bags (issue 12 §5): record a PBVS run's eye-in-hand captures, TCP poses and
steps; replay the same :class:`~plant.cell.controllers.pbvs.PoseServo` on them.

:func:`record_pbvs` (``vsplant record --controller pbvs``) runs
:func:`plant.cell.pbvs_loop.run_pbvs` with the pose net on the Python
:class:`~plant.sim.eye_plant.EyePlant` through :class:`RecordingEyePlant`, a transparent
wrapper that only watches, and logs:

* every capture of the eye-in-hand camera, full size, on ``/pegvs/eye/image_raw`` (with
  ``/pegvs/eye/camera_info``), stamped at the capture;
* the measured TCP pose on ``/pegvs/tcp/pose`` with its rotation: at the log rate, at every
  capture and at the instant the servo reads the robot's pose (``measured_stamp``).  The
  orientation is MuJoCo's own quaternion of the TCP body (``xquat``), whose
  ``mju_quat2Mat`` is bit for bit the rotation the servo was given;
* the commanded pose targets on ``/pegvs/tcp/target`` (rate-limited);
* ``tcp -> eye_optical_frame`` on ``/tf_static`` (the hand-eye transform);
* the events ``pbvs_start`` (the reference ``wTc0``, the hand-eye transform, the desired
  pose ``c0Tc* = net(I*)`` and the stamp of ``I*``, the servo's settings and limits),
  one ``pbvs_step`` per servo tick (the estimate, the screw, the status, the stamps of the
  image and the pose it used, the truth) and ``pbvs_end``, inside ``insertion_start`` ..
  ``insertion_end`` (one "insertion" per PBVS run; there is no insertion after it).

:func:`replay_pbvs` (``vsplant replay --controller pbvs``) reads the bag back, area-averages
each logged capture to the ``resolution`` of ``pbvs_start`` as the plant does, gives it to
the pose net, composes the robot's pose from the logged TCP pose at ``measured_stamp`` and
the logged hand-eye transform, and steps a fresh :class:`PoseServo` of the logged settings:
with the same model every estimate, screw and status equals the logged one bit for bit.

Stamps are simulated time (run ``k`` offset so the bag's clock runs on, as
:mod:`plant.bags.record` does).  A PBVS bag has no fixed-camera images and no samples: it is
not a dataset source.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any, cast

import cv2
import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant.bags import _events as ev
from plant.bags import _messages as m
from plant.bags._topics import EYE, TCP_POSE_TOPIC, image_topic
from plant.bags.reader import _deserialize, _messages, open_bag, seconds
from plant.bags.writer import BagWriter
from plant.cell.controllers.pbvs import PbvsLimits, PbvsSettings, PoseServo
from plant.cell.pbvs_loop import (
    EyeInHandPlant,
    NetEstimator,
    PbvsOutcome,
    PoseEstimator,
    camera_truth,
    run_pbvs,
)
from plant.cell.refine import PhotometricRefiner, RefineSettings
from plant.errors import BagError, ControllerError
from plant.sim.conditions import NONE, World, parse_world
from plant.sim.eye_in_hand import board_plane
from plant.sim.eye_plant import EyePlant
from plant.sim.render import close_shared_renderers
from vsdata.camera import Camera
from vsdata.cards import Card
from vsdata.pose import check_pose, homogeneous, inverse, pose_from_vector
from vsdata.types import FloatArray

NS = 1_000_000_000
DEFAULT_RATE = 100.0
"""Hz at which the TCP pose and target are logged between captures."""
GAP = 1.0
"""Seconds of bag time between two runs."""
START_SIGMA = (2e-3, 2e-3, 1e-3, math.radians(1.0), math.radians(1.0), math.radians(3.0))
"""Standard deviations of the drawn starts' ``c0Tc`` (x, y, z m; θu rad; a 4-DOF run draws
no tilt)."""


def to_ns(t: float) -> int:
    """Simulated seconds as integer nanoseconds."""
    return round(t * NS)


def _matrix(T: ArrayLike) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.asarray(T, dtype=np.float64)]


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def tcp_quaternion(plant: EyePlant) -> tuple[FloatArray, FloatArray]:
    """The measured TCP pose ``wTtcp`` (as :attr:`EyePlant.tcp_pose`) and its rotation as
    MuJoCo's quaternion of the TCP body in ROS order ``(x, y, z, w)``: ``mju_quat2Mat`` of it
    is bit for bit the pose's rotation."""
    T = plant.tcp_pose  # syncs the kinematics
    body = int(mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_BODY, "tcp"))
    w, x, y, z = (float(v) for v in plant.data.xquat[body])
    return T, np.array([x, y, z, w])


def rotation_of_quaternion(quat: ArrayLike) -> FloatArray:
    """The rotation of a unit quaternion ``(x, y, z, w)`` as MuJoCo computes it
    (``mju_quat2Mat``; :func:`tcp_quaternion`'s inverse, bit for bit)."""
    x, y, z, w = (float(v) for v in np.asarray(quat, dtype=np.float64).reshape(4))
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not (math.isfinite(norm) and abs(norm - 1.0) < 1e-6):
        raise BagError(f"TCP orientation {[x, y, z, w]} is not a unit quaternion")
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.array([w, x, y, z]))
    return mat.reshape(3, 3)


class PbvsLog:
    """The messages of one PBVS run, buffered and written in stamp order when it ends."""

    def __init__(self, bag: BagWriter, run_id: str, base: int, rate: float) -> None:
        self.bag, self.run_id, self.base = bag, run_id, base
        self.period = 1.0 / rate
        self._items: list[tuple[int, int, Any]] = []
        self._next_state = -math.inf
        self._next_target = -math.inf
        self.end = base

    def stamp(self, t: float) -> int:
        """Bag stamp (ns) of simulated time ``t``."""
        return self.base + to_ns(t)

    def _add(self, stamp: int, write: Any) -> None:
        self._items.append((stamp, len(self._items), write))
        self.end = max(self.end, stamp)

    def event(self, t: float, kind: str, **fields: Any) -> None:
        """An event of the run at simulated time ``t``."""
        self.event_at(self.stamp(t), kind, **fields)

    def event_at(self, s: int, kind: str, **fields: Any) -> None:
        """An event of the run at bag stamp ``s`` (ns)."""
        self._add(s, lambda: self.bag.write_event(s, kind, self.run_id, **fields))

    def state_due(self, t: float) -> bool:
        """Whether the rate-limited TCP pose is due at ``t``."""
        return t >= self._next_state

    def pose(self, t: float, T: FloatArray, quat: FloatArray, rate_limited: bool = True) -> int:
        """The measured TCP pose at ``t``; its stamp."""
        if rate_limited:
            self._next_state = t + self.period - 1e-12
        s, p, q = self.stamp(t), T[:3, 3].copy(), quat.copy()
        self._add(s, lambda: self.bag.write_pose(s, p, q))
        return s

    def target(self, t: float, p: ArrayLike, rotation: ArrayLike) -> None:
        """The commanded TCP pose (rate-limited)."""
        if t < self._next_target:
            return
        self._next_target = t + self.period - 1e-12
        s = self.stamp(t)
        pos = np.asarray(p, dtype=np.float64).copy()
        quat = m.quaternion_from_matrix(rotation)
        self._add(s, lambda: self.bag.write_target(s, pos, quat))

    def image(self, t: float, camera: Camera, rgb: NDArray[np.uint8]) -> int:
        """One eye-in-hand capture; its stamp."""
        s, img = self.stamp(t), rgb.copy()
        self._add(s, lambda: self.bag.write_camera_image(s, camera, img))
        return s

    def flush(self) -> None:
        """Write everything, in stamp order (ties in the order logged)."""
        for _stamp, _seq, write in sorted(self._items, key=lambda x: (x[0], x[1])):
            write()
        self._items.clear()


class RecordingEyePlant:
    """An :class:`EyePlant` that logs what the cell's eye-in-hand camera and robot would.

    Every attribute is the real plant's; ``step``, ``set_pose_target``, ``render_eye`` and
    ``camera_pose`` (of the measured TCP) are forwarded unchanged and logged: the full
    capture is logged as it is rendered, the robot's pose as it is read."""

    def __init__(self, plant: EyePlant, log: PbvsLog) -> None:
        self._plant = plant
        self._log = log
        self.captures: list[int] = []  # stamps of the eye images, in order
        self.measured: list[int] = []  # stamps of the TCP poses the servo was given

    def __getattr__(self, name: str) -> Any:
        return getattr(self._plant, name)

    def _pose_now(self, rate_limited: bool) -> tuple[FloatArray, int]:
        T, quat = tcp_quaternion(self._plant)
        return T, self._log.pose(self._plant.time, T, quat, rate_limited)

    def step(self, n: int = 1) -> None:
        """Forwarded; the TCP pose is logged at the log rate."""
        self._plant.step(n)
        if self._log.state_due(self._plant.time):
            self._pose_now(rate_limited=True)

    def set_pose_target(self, p: ArrayLike, rotation: ArrayLike) -> None:
        """Forwarded; the target is logged."""
        self._plant.set_pose_target(p, rotation)
        self._log.target(self._plant.time, p, rotation)

    def render_eye(self) -> NDArray[np.uint8]:
        """The plant's capture; it and the TCP pose are logged."""
        image = self._plant.render_eye()
        self._pose_now(rate_limited=False)
        self.captures.append(self._log.image(self._plant.time, self._plant.eye_camera(), image))
        return image

    def camera_pose(self, tcp_pose: ArrayLike | None = None) -> FloatArray:
        """Forwarded; of the measured TCP (no argument), that pose is logged."""
        if tcp_pose is not None:
            return self._plant.camera_pose(tcp_pose)
        T, stamp = self._pose_now(rate_limited=False)
        self.measured.append(stamp)
        return self._plant.camera_pose(T)


CONTROLLER = "pbvs"


def _settings_dict(settings: PbvsSettings) -> dict[str, Any]:
    out = dataclasses.asdict(settings)
    if out["sigma"] is not None:
        out["sigma"] = list(out["sigma"])
    return out


def draw_start(seed: int, index: int, dof: int) -> FloatArray:
    """The start ``c0Tc`` (x, y, z, θu) of run ``index``: normal with :data:`START_SIGMA`
    (no tilt for ``dof=4``), from the generator of ``(seed, index)``."""
    rng = np.random.default_rng([int(seed), int(index)])
    v = rng.normal(0.0, 1.0, 6) * np.asarray(START_SIGMA)
    if dof == 4:
        v[3:5] = 0.0
    return v


def record_pbvs(
    card: Card,
    out: str | Path,
    fmt: str,
    regressor: Any,
    *,
    model: str,
    runs: int = 1,
    seed: int = 0,
    dof: int = 4,
    settings: PbvsSettings | None = None,
    inference_time: float = 0.005,
    compressed_images: bool = False,
    rate: float = DEFAULT_RATE,
    world: World | str = NONE,
    refine: bool = False,
) -> dict[str, Any]:
    """Record ``runs`` PBVS runs of the pose net ``regressor`` (registry ref ``model``) into a
    bag; returns a JSON-ready summary.  ``refine``: the net's estimates refined by aligning
    each capture to ``I*`` (:class:`plant.cell.refine.PhotometricRefiner`); its settings,
    intrinsics and plane are logged with every run, so a replay refines alike.

    As :func:`plant.workflows.pbvs_alone.run_starts` does, ``r0`` and ``net(I*)`` come from
    the clean plant (world ``none``, seed 0); run ``k`` servos in ``world`` on the plant of
    variation seed ``seed + k`` from :func:`draw_start`, with ``inference_time`` seconds
    charged per estimate (reproducible).
    """
    if card.eye_in_hand is None:
        raise BagError(f"card {card.name!r} has no [eye_in_hand] section: PBVS needs it")
    if runs < 1:
        raise BagError(f"need at least 1 run, got {runs}")
    if dof not in (4, 6):
        raise BagError(f"dof must be 4 or 6, got {dof}")
    if not (math.isfinite(rate) and rate > 0):
        raise BagError(f"--rate must be positive, got {rate}")
    if not (math.isfinite(inference_time) and inference_time >= 0):
        raise BagError(f"the inference time must be >= 0 s, got {inference_time}")
    cfg = settings or PbvsSettings(gain=5.0, period=0.1, max_steps=100)
    limits = PbvsLimits.from_card(card)
    w = parse_world(world)
    net = NetEstimator(regressor, dof)
    began = time.perf_counter()
    rows: list[dict[str, Any]] = []
    clean = EyePlant(card, world=NONE)
    try:
        wTc0 = camera_truth(clean)
        hand_eye = clean.hand_eye
        reference_image = clean.render_eye()
        desired = net(reference_image)  # net(I*)
        eye_camera = clean.eye_camera()
        estimator: PoseEstimator = net
        refinement = None
        if refine:
            n, d = board_plane(eye_camera)
            estimator = PhotometricRefiner(net, reference_image, desired, eye_camera.K, (n, d))
            refinement = {
                "settings": estimator.settings.to_dict(),
                "K": eye_camera.K.tolist(),
                "plane": [*(float(v) for v in n), d],
            }
        with BagWriter(out, fmt, compressed_images=compressed_images) as bag:
            t0 = NS
            bag.write_event(
                t0,
                ev.SESSION,
                component=card.name,
                cameras=[],
                eye=EYE,
                card_fingerprint=card.fingerprint(),
                controller=CONTROLLER,
                model=model,
                seed=int(seed),
                world=w.name,
            )
            bag.write_hand_eye(t0, EYE, hand_eye)
            bag.write_camera_image(t0, dataclasses.replace(eye_camera, name=EYE), reference_image)
            base = t0 + NS
            for k in range(runs):
                run_id = f"{card.name}-pbvs-s{seed}-{k:05d}"
                start = draw_start(seed, k, dof)
                plant = EyePlant(card, seed=seed + k, world=w)
                try:
                    tcp = plant.tcp_pose_of_camera(wTc0 @ pose_from_vector(start))
                    plant.reset(tcp[:3, 3], tcp[:3, :3])
                    log = PbvsLog(bag, run_id, base, rate)
                    log.event(0.0, ev.INSERTION_START, source={"seed": seed + k, "pbvs": True})
                    log.event(
                        0.0,
                        ev.PBVS_START,
                        reference=_matrix(wTc0),
                        hand_eye=_matrix(hand_eye),
                        desired=_matrix(desired),
                        reference_stamp=t0,
                        resolution=card.eye_in_hand.resolution,
                        dof=dof,
                        settings=_settings_dict(cfg),
                        limits=dataclasses.asdict(limits),
                        start=[float(v) for v in start],
                        inference_time=inference_time,
                        refine=refinement,
                    )
                    recording = RecordingEyePlant(plant, log)
                    recording._pose_now(rate_limited=False)
                    servo = PoseServo(desired, limits, cfg, hand_eye=inverse(hand_eye))
                    outcome = run_pbvs(
                        cast(EyeInHandPlant, recording),
                        servo,
                        estimator,
                        wTc0,
                        inference_time=inference_time,
                    )
                    _log_steps(log, recording, outcome)
                    log.event(
                        plant.time,
                        ev.PBVS_END,
                        status=outcome.status,
                        reason=outcome.reason,
                        iterations=outcome.iterations,
                        time=outcome.time.as_dict(),
                        true_c0Tc=_matrix(outcome.true_c0Tc),
                    )
                    log.event(plant.time, ev.INSERTION_END, success=outcome.converged)
                    log.flush()
                finally:
                    plant.close()
                rows.append({"run": run_id, **outcome.as_dict()})
                base = log.end + to_ns(GAP)
            images, messages = bag.images_written, bag.messages_written
    finally:
        clean.close()
        close_shared_renderers()
    wall = time.perf_counter() - began
    return {
        "bag": str(out),
        "format": fmt,
        "card": card.name,
        "controller": CONTROLLER,
        "model": model,
        "seed": int(seed),
        "world": w.name,
        "runs": rows,
        "images": images,
        "messages": messages,
        "wall_seconds": wall,
    }


def _log_steps(log: PbvsLog, recording: RecordingEyePlant, outcome: PbvsOutcome) -> None:
    if not (len(recording.captures) == len(recording.measured) == outcome.iterations):
        raise BagError(  # pragma: no cover - run_pbvs reads the view and the pose once a tick
            f"{len(recording.captures)} captures and {len(recording.measured)} poses logged"
            f" for {outcome.iterations} servo ticks"
        )
    for k, (tick, capture, measured) in enumerate(
        zip(outcome.ticks, recording.captures, recording.measured, strict=True)
    ):
        step = tick.step
        estimate = tick.estimate
        log.event_at(
            measured,
            ev.PBVS_STEP,
            iteration=k + 1,
            capture_stamp=capture,
            measured_stamp=measured,
            estimate=_matrix(estimate) if np.all(np.isfinite(estimate)) else None,
            v=[float(x) for x in step.v],
            w=[float(x) for x in step.w],
            status=step.status,
            reason=step.reason,
            error_translation=_finite_or_none(step.error_translation),
            error_rotation=_finite_or_none(step.error_rotation),
            clamped=bool(step.clamped),
            true_c0Tc=_matrix(tick.true_c0Tc),
            covered=float(tick.covered),
            refined=None if tick.refinement is None else tick.refinement.accepted,
        )


# --- replay -----------------------------------------------------------------------


def _refiner(
    logged: Any, net: NetEstimator, reference: NDArray[np.uint8], desired: FloatArray, where: str
) -> PhotometricRefiner | None:
    """The refiner a run was recorded with (its ``pbvs_start`` field ``refine``: settings,
    intrinsics, plane), around ``net``, with the logged ``I*``; None for a run without."""
    if logged is None:
        return None
    try:
        cfg = dict(logged["settings"])
        cfg["levels"] = tuple(cfg["levels"])
        plane = [float(v) for v in logged["plane"]]
        return PhotometricRefiner(
            net,
            reference,
            desired,
            np.asarray(logged["K"], dtype=np.float64),
            (np.asarray(plane[:3]), plane[3]),
            RefineSettings(**cfg),
        )
    except (KeyError, TypeError, ValueError, IndexError, ControllerError) as exc:
        raise BagError(f"{where}: field 'refine': {exc}") from None


def _pose_field(fields: dict[str, Any], key: str, where: str) -> FloatArray:
    try:
        return check_pose(np.asarray(fields[key], dtype=np.float64), key)
    except (KeyError, TypeError, ValueError) as exc:
        raise BagError(f"{where}: field {key!r}: {exc}") from None


def _same(a: ArrayLike | None, b: ArrayLike | None) -> tuple[bool, float | None]:
    """Whether two arrays are equal bit for bit, and their largest difference."""
    if a is None or b is None:
        return a is None and b is None, None
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if x.shape != y.shape:
        return False, math.inf
    diff = float(np.max(np.abs(x - y))) if np.all(np.isfinite(x - y)) else math.inf
    return bool(np.array_equal(x, y)), diff


def replay_pbvs(bag: str | Path, regressor: Any, *, model: str = "") -> dict[str, Any]:
    """Run the PBVS of each logged run of ``bag`` again with the pose net ``regressor`` on
    the logged captures and TCP poses; the JSON report (per step: the replayed estimate,
    screw and status against the logged ones, and whether they are equal bit for bit)."""
    p = Path(bag)
    if not p.exists():
        raise BagError(f"bag {p}: no such file or directory")
    with open_bag(p) as reader:
        topics = {name: info.msgtype or "" for name, info in reader.topics.items()}

        def parse(msg: Any, stamp: int) -> ev.Event | None:
            return ev.parse_event(str(msg.data), stamp, f"bag {p}: events at {seconds(stamp)}")

        events = [e for e in _messages(reader, "/pegvs/events", parse) if e is not None]
        if TCP_POSE_TOPIC not in topics:
            raise BagError(f"bag {p} has no TCP poses ({TCP_POSE_TOPIC})")
        poses: dict[int, tuple[FloatArray, FloatArray]] = {}
        for stamp, position, quat in _messages(
            reader,
            TCP_POSE_TOPIC,
            lambda msg, _s: (
                m.stamp_of(msg.header),
                m.vector_of(msg.pose.position),
                np.array(
                    [
                        msg.pose.orientation.x,
                        msg.pose.orientation.y,
                        msg.pose.orientation.z,
                        msg.pose.orientation.w,
                    ],
                    dtype=np.float64,
                ),
            ),
        ):
            poses.setdefault(stamp, (position, quat))
        starts = [e for e in events if e.kind == ev.PBVS_START]
        if not starts:
            raise BagError(
                f"bag {p} has no PBVS runs (pbvs_start events): record --controller pbvs"
            )
        wanted = {int(e.fields.get("reference_stamp", -1)) for e in starts}
        wanted |= {int(e.fields.get("capture_stamp", -1)) for e in events if e.kind == ev.PBVS_STEP}
        candidates = [
            t for t in (image_topic(EYE), image_topic(EYE, compressed=True)) if t in topics
        ]
        if not candidates:
            raise BagError(f"bag {p} has no eye-in-hand images ({image_topic(EYE)})")
        topic = candidates[0]
        images: dict[int, NDArray[np.uint8]] = {}
        conns = [c for c in reader.connections if c.topic == topic]
        for conn, stamp, raw in reader.messages(connections=conns):
            header = m.header_stamp_from_raw(raw, not reader.is2)
            if header in wanted and header not in images:
                msg = _deserialize(reader, raw, conn, stamp)
                images[header] = m.decode_image(
                    msg, topics[topic], f"bag {p}: {topic} at {seconds(stamp)}"
                )

    def image_at(stamp: Any, where: str) -> NDArray[np.uint8]:
        if not isinstance(stamp, int) or stamp not in images:
            raise BagError(f"{where}: no eye-in-hand image stamped {stamp!r} on {topic}")
        return images[stamp]

    runs: list[dict[str, Any]] = []
    all_exact = True
    for start in starts:
        iid = start.insertion
        where = f"bag {p}: run {iid!r}"
        f = start.fields
        wTc0 = _pose_field(f, "reference", where)
        hand_eye = _pose_field(f, "hand_eye", where)
        logged_desired = _pose_field(f, "desired", where)
        r = int(f["resolution"])
        net = NetEstimator(regressor, int(f.get("dof", 6)))

        def view(img: NDArray[np.uint8], r: int = r) -> NDArray[np.uint8]:
            return np.asarray(cv2.resize(img, (r, r), interpolation=cv2.INTER_AREA), dtype=np.uint8)

        reference = image_at(f.get("reference_stamp"), f"{where}: I*")
        desired = net(view(reference))
        desired_exact, desired_diff = _same(desired, logged_desired)
        refiner = _refiner(f.get("refine"), net, reference, desired, where)
        s = dict(f["settings"])
        if s.get("sigma") is not None:
            s["sigma"] = tuple(s["sigma"])
        servo = PoseServo(
            desired, PbvsLimits(**f["limits"]), PbvsSettings(**s), hand_eye=inverse(hand_eye)
        )
        c0Tw = inverse(wTc0)
        steps = [e for e in events if e.kind == ev.PBVS_STEP and e.insertion == iid]
        rows: list[dict[str, Any]] = []
        for e in steps:
            g = e.fields
            at = f"{where}: pbvs_step {g.get('iteration')}"
            if servo.status != "running":
                rows.append({"iteration": g.get("iteration"), "replayed": False, "exact": False})
                continue
            capture = image_at(g.get("capture_stamp"), at)
            est = net(view(capture)) if refiner is None else refiner(capture)
            pose = poses.get(g.get("measured_stamp"))  # type: ignore[arg-type]
            if pose is None:
                raise BagError(f"{at}: no TCP pose stamped {g.get('measured_stamp')!r}")
            T = homogeneous(rotation_of_quaternion(pose[1]), pose[0])
            step = servo.step(est, c0Tw @ (T @ hand_eye))
            finite = bool(np.all(np.isfinite(est)))
            same_est, d_est = _same(est if finite else None, g.get("estimate"))
            same_v, d_v = _same(step.v, g.get("v"))
            same_w, d_w = _same(step.w, g.get("w"))
            same_status = (step.status, step.reason) == (g.get("status"), g.get("reason"))
            same_err = (
                _finite_or_none(step.error_translation),
                _finite_or_none(step.error_rotation),
            ) == (g.get("error_translation"), g.get("error_rotation"))
            exact = same_est and same_v and same_w and same_status and same_err
            rows.append(
                {
                    "iteration": g.get("iteration"),
                    "replayed": True,
                    "exact": exact,
                    "status": step.status,
                    "logged_status": g.get("status"),
                    "estimate_max_diff": d_est,
                    "v_max_diff": d_v,
                    "w_max_diff": d_w,
                    "error_translation_mm": _mm(step.error_translation),
                    "logged_error_translation_mm": _mm(g.get("error_translation")),
                }
            )
        ends = [e for e in events if e.kind == ev.PBVS_END and e.insertion == iid]
        logged_status = ends[0].fields.get("status") if ends else None
        run_exact = desired_exact and bool(rows) and all(row["exact"] for row in rows)
        run_exact = run_exact and servo.status == logged_status
        all_exact = all_exact and run_exact
        runs.append(
            {
                "run": iid,
                "desired_exact": desired_exact,
                "desired_max_diff": desired_diff,
                "steps": len(rows),
                "exact_steps": sum(bool(row["exact"]) for row in rows),
                "status": servo.status,
                "logged_status": logged_status,
                "exact": run_exact,
                "rows": rows,
            }
        )

    def worst(key: str) -> float | None:
        values = [row[key] for run in runs for row in run["rows"] if row.get(key) is not None]
        return max(values) if values else None

    return {
        "bag": str(p),
        "controller": CONTROLLER,
        "model": model,
        "runs": runs,
        "steps": sum(run["steps"] for run in runs),
        "exact": all_exact,
        "max_diff": {k: worst(f"{k}_max_diff") for k in ("estimate", "v", "w")},
    }


def _mm(value: Any) -> float | None:
    return None if not isinstance(value, int | float) or not math.isfinite(value) else value * 1e3


def write_pbvs_report(report: dict[str, Any], out: Path) -> Path:
    """``replay.json`` in directory ``out`` (created)."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "replay.json"
    path.write_text(json.dumps(report, indent=2) + "\n")
    return path


__all__ = [
    "CONTROLLER",
    "PbvsLog",
    "RecordingEyePlant",
    "draw_start",
    "record_pbvs",
    "replay_pbvs",
    "rotation_of_quaternion",
    "tcp_quaternion",
    "write_pbvs_report",
]
