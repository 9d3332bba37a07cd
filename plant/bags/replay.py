"""``vsplant replay``: the pure servo controller run against a logged bag.

For every logged servo iteration (``servo_iteration`` events, with the images
of the capture they used) the replay cuts the crops from the logged images
with the bag's nominal calibration, hands them to a fresh
:class:`~plant.cell.controllers.servo.VisualServo` at the capture it asks for, and
reports what it commands against two references: the correction the cell
logged, and the offset known afterwards from where the spiral search
succeeded (``p* - tcp`` in the plane, tcp the logged pose at the capture).
Between captures the replayed servo sees an ideal robot (its own setpoint):
its correction depends only on the crops, so this does not change what it
commands.  The continuous servo (``controller="continuous"``, for a bag recorded with
it: captures while moving, stamped at mid-exposure) instead runs along the logged
robot, since its latency compensation reads where the TCP was at each capture.

A bag without servo iterations (a spiral-only recording) can be replayed on
its samples instead (``on_samples=True``): each sampled pose is one servo
iteration whose true correction is known from the success; there is no
logged one.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant.bags import _events as ev
from plant.bags.reader import BagLog, LoggedInsertion, image_near, iter_images, read_bag, seconds
from plant.cell.controllers import Observation
from plant.cell.controllers.continuous import ContinuousServo
from plant.cell.controllers.servo import ServoGeometry, VisualServo
from plant.cell.loop import DEFAULT_CONTROL_PERIOD
from plant.errors import BagError
from vsdata import crop_geometry, extract_crop
from vsdata.cards import Card
from vsdata.types import FloatArray

Regressor = Callable[[NDArray[np.uint8]], ArrayLike]

TICK = 1e-3
"""Seconds between the replayed stop-and-go servo's observations (its own clock)."""
CONTROLLERS = ("servo", "continuous")
"""What a replay runs: the stop-and-go servo, or the continuous servo on the logged robot."""


@dataclass(frozen=True)
class Capture:
    """One logged capture to replay: where it was taken and what is known about it."""

    insertion_id: str
    iteration: int
    stamp: int  # ns
    tcp: FloatArray  # logged TCP at the capture
    success_tcp: FloatArray | None  # p* of the insertion's later success
    logged: FloatArray | None  # the correction the cell commanded then, if logged
    image_refs: tuple[tuple[int, int], ...]  # per camera: (ordinal, stamp)


def _vector(value: Any, where: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64) if isinstance(value, list) else None
    if arr is None or arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise BagError(f"{where}: expected 3 finite numbers, got {value!r}")
    return arr


def _servo_captures(log: BagLog, ins: LoggedInsertion) -> list[Capture]:
    out: list[Capture] = []
    for e in ins.events:
        if e.kind != ev.SERVO_ITERATION:
            continue
        where = (
            f"bag {log.path}: insertion {ins.insertion_id!r} servo iteration at {seconds(e.stamp)}"
        )
        stamp = e.fields.get("capture_stamp")
        if not isinstance(stamp, int):
            # no stamp logged: the last capture of the first camera before the event
            stamps = log.streams[0].stamps
            k = int(np.searchsorted(stamps, e.stamp, side="right")) - 1
            if k < 0:
                raise BagError(f"{where}: no image before it")
            stamp = int(stamps[k])
        refs = tuple(image_near(log, c, stamp, where) for c in range(len(log.streams)))
        if "tcp" in e.fields:
            tcp = _vector(e.fields["tcp"], f"{where}: field 'tcp'")
        else:
            tcp, got = log.pose_near(stamp)
            if abs(got - stamp) > round(log.topic_map.tolerance * 1e9):
                raise BagError(f"{where}: no TCP pose near the capture at {seconds(stamp)}")
        iteration = e.fields.get("iteration")
        out.append(
            Capture(
                ins.insertion_id,
                int(iteration) if isinstance(iteration, int) else len(out) + 1,
                stamp,
                tcp,
                ins.success_tcp,
                _vector(e.fields.get("correction"), f"{where}: field 'correction'"),
                refs,
            )
        )
    return out


def _sample_captures(ins: LoggedInsertion) -> list[Capture]:
    return [
        Capture(ins.insertion_id, 1, s.image_refs[0][1], s.tcp, ins.success_tcp, None, s.image_refs)
        for s in ins.samples
    ]


def _drive(
    servo: VisualServo, start: FloatArray, crops: list[NDArray[np.uint8]]
) -> list[FloatArray]:
    """Run ``servo`` from ``start`` with the logged crops at its captures; its corrections."""
    servo.reset(start)
    t, tcp, pending = 0.0, start.copy(), None
    given, out = 0, []
    for _ in range(1_000_000):
        command = servo.step(Observation(t=t, tcp=tcp, force=0.0, inserted=False, crops=pending))
        pending = None
        if command.info.get("phase") == "infer":
            out.append(np.asarray(command.info["e"], dtype=np.float64))
        if command.done or (command.capture and given == len(crops)):
            return out
        if command.capture:
            pending = crops[given]
            given += 1
        tcp = command.target
        t += TICK + command.compute_time
    raise BagError("the replayed servo did not finish")  # pragma: no cover - bounded moves


def _drive_continuous(
    servo: ContinuousServo,
    log: BagLog,
    ins: LoggedInsertion,
    caps: list[Capture],
    crops: list[NDArray[np.uint8]],
    exposure: float,
) -> list[FloatArray | None]:
    """Run ``servo`` along the logged robot of ``ins``; its estimate ``e`` per logged capture.

    The servo ticks every :data:`~plant.cell.loop.DEFAULT_CONTROL_PERIOD` from the
    insertion's start and sees the TCP of the bag's pose stream there (linearly
    interpolated), so its latency compensation reads the robot as it moved.  A capture it
    asks for is answered by the next logged capture whose exposure (``exposure`` seconds
    around its mid-exposure stamp) began no earlier than one tick before the request; its
    crops come at the first tick after that exposure ended, with the logged mid-exposure
    time.  It ends when the servo is done, when it asks for a capture the bag does not
    hold, or at the insertion's end.  A logged capture it did not use gives None.
    """
    lo, hi = np.searchsorted(log.pose_stamps, [ins.start, ins.end], side="left")
    stamps = (log.pose_stamps[lo : hi + 1] - ins.start) / 1e9
    poses = log.poses[lo : hi + 1]
    if len(stamps) == 0:
        raise BagError(f"bag {log.path}: no TCP pose logged during {ins.insertion_id!r}")

    def tcp_at(t: float) -> FloatArray:
        return np.array([np.interp(t, stamps, poses[:, k]) for k in range(3)])

    def mid(k: int) -> float:
        return (caps[k].stamp - ins.start) / 1e9

    out: list[FloatArray | None] = [None] * len(caps)
    servo.reset(tcp_at(0.0))
    period, end = DEFAULT_CONTROL_PERIOD, (ins.end - ins.start) / 1e9
    waiting: int | None = None  # the logged capture answering the open request
    used = 0  # logged captures answered or passed over
    for i in range(round(end / period) + 1):
        t = i * period
        given = waiting is not None and t >= mid(waiting) + 0.5 * exposure - 1e-9
        obs = Observation(
            t=t,
            tcp=tcp_at(t),
            force=0.0,
            inserted=False,
            crops=crops[waiting] if given and waiting is not None else None,
            capture_time=mid(waiting) if given and waiting is not None else None,
        )
        command = servo.step(obs)
        if given and waiting is not None:
            if "e" in command.info:
                out[waiting] = np.asarray(command.info["e"], dtype=np.float64)
            waiting = None
        if command.done:
            break
        if command.capture:
            while used < len(caps) and mid(used) - 0.5 * exposure < t - period - 1e-9:
                used += 1
            if used == len(caps):
                break
            waiting, used = used, used + 1
    return out


def _mm(v: FloatArray | None) -> list[float] | None:
    return None if v is None else [float(x) * 1e3 for x in v]


def _norm_mm(v: FloatArray | None) -> float | None:
    return None if v is None else float(np.linalg.norm(v)) * 1e3


def replay(
    bag: str | Path,
    card: Card,
    regressor: Regressor,
    U: ArrayLike,
    f: ArrayLike,
    z: ArrayLike,
    r: int,
    *,
    model: str = "",
    topic_map: Any = None,
    on_samples: bool = False,
    controller: str = "servo",
) -> dict[str, Any]:
    """Replay the servo on the logged captures of ``bag``; returns the JSON report.

    ``U, f, z, r`` are the geometry the regressor was trained with (what the
    servo solves with); the crops are cut with the bag's nominal calibration,
    the card's crop side and oversampling, at the regressor's resolution ``r``.
    ``controller`` ``continuous`` replays the continuous servo on the logged robot
    (:func:`_drive_continuous`; a bag recorded with it has the captures while moving).
    """
    if controller not in CONTROLLERS:
        raise BagError(f"unknown controller {controller!r} (known: {', '.join(CONTROLLERS)})")
    if controller == "continuous" and on_samples:
        raise BagError("the continuous servo replays servo iterations, not samples")
    log = read_bag(bag, topic_map)
    hole = log.hole
    if hole is None:
        raise BagError(f"bag {log.path}: no nominal hole (topic {log.topic_map.hole})")
    l_vec = np.asarray(log.session.get("l", [0.0, 0.0, -1.0]), dtype=np.float64)
    groups: list[list[Capture]] = []
    for ins in log.insertions:
        caps = _sample_captures(ins) if on_samples else _servo_captures(log, ins)
        if caps:
            groups.append(caps)
    if not groups:
        what = "sampled poses" if on_samples else "servo iterations (servo_iteration events)"
        hint = "" if on_samples else "; replay a spiral-only recording on its samples instead"
        raise BagError(f"bag {log.path} has no {what} to replay{hint}")
    geometry = [crop_geometry(cam, hole, l_vec, card.cameras.crop_side, r) for cam in log.cameras]
    n_cams = len(log.cameras)
    crops: dict[tuple[int, int], NDArray[np.uint8]] = {}
    wanted: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for g, caps in enumerate(groups):
        for k, cap in enumerate(caps):
            crops[(g, k)] = np.zeros((n_cams, r, r, 3), dtype=np.uint8)
            for c, (ordinal, _s) in enumerate(cap.image_refs):
                wanted.setdefault((c, ordinal), []).append((g, k))
    for (g, k), c, rgb in iter_images(log, wanted):
        crops[(g, k)][c] = extract_crop(rgb, geometry[c], r, card.cameras.oversample)

    servo_geometry = ServoGeometry(
        np.asarray(U, dtype=np.float64),
        np.asarray(f, dtype=np.float64),
        np.asarray(z, dtype=np.float64),
        int(r),
    )

    def make_servo(n_iters: int) -> VisualServo:
        return VisualServo.from_regressor(
            regressor, servo_geometry, card, l=l_vec, contact_plane=hole, n_iters=n_iters
        )

    by_id = {ins.insertion_id: ins for ins in log.insertions}
    rows: list[dict[str, Any]] = []
    for g, caps in enumerate(groups):
        corrections: list[FloatArray | None]
        if on_samples:  # every sample is a one-iteration servo run from its own pose
            corrections = [
                _drive(make_servo(1), cap.tcp, [crops[(g, k)]])[0] for k, cap in enumerate(caps)
            ]
        elif controller == "continuous":
            continuous = ContinuousServo.from_regressor(
                regressor, servo_geometry, card, l=l_vec, contact_plane=hole
            )
            corrections = _drive_continuous(
                continuous,
                log,
                by_id[caps[0].insertion_id],
                caps,
                [crops[(g, k)] for k in range(len(caps))],
                card.robot.exposure_time,
            )
        else:
            corrections = list(
                _drive(
                    make_servo(len(caps)), caps[0].tcp, [crops[(g, k)] for k in range(len(caps))]
                )
            )
        for cap, commanded in zip(caps, corrections, strict=False):
            known = None
            if cap.success_tcp is not None:
                d = cap.success_tcp - cap.tcp
                known = d - float(d @ l_vec) * l_vec
            rows.append(
                {
                    "insertion": cap.insertion_id,
                    "iteration": cap.iteration,
                    "stamp": cap.stamp,
                    "tcp_mm": _mm(cap.tcp),
                    "commanded_mm": _mm(commanded),
                    "logged_mm": _mm(cap.logged),
                    "known_mm": _mm(known),
                    "commanded_vs_logged_mm": _norm_mm(
                        None if cap.logged is None or commanded is None else commanded - cap.logged
                    ),
                    "commanded_vs_known_mm": _norm_mm(
                        None if known is None or commanded is None else commanded - known
                    ),
                    "logged_vs_known_mm": _norm_mm(
                        None if known is None or cap.logged is None else cap.logged - known
                    ),
                }
            )

    def rms(key: str) -> float | None:
        values = [row[key] for row in rows if row[key] is not None]
        return float(math.sqrt(np.mean(np.square(values)))) if values else None

    return {
        "bag": str(log.path),
        "storage": log.storage,
        "model": model,
        "controller": controller,
        "mode": "samples" if on_samples else "servo iterations",
        "insertions": len(groups),
        "iterations": len(rows),
        "replayed": sum(1 for row in rows if row["commanded_mm"] is not None),
        "rms_mm": {
            "commanded_vs_logged": rms("commanded_vs_logged_mm"),
            "commanded_vs_known": rms("commanded_vs_known_mm"),
            "logged_vs_known": rms("logged_vs_known_mm"),
        },
        "rows": rows,
    }


def plot_replay(report: dict[str, Any], path: Path) -> None:
    """A PNG: per replayed iteration, the distances between commanded, logged and known e."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = report["rows"]
    x = np.arange(1, len(rows) + 1)
    fig, ax = plt.subplots(figsize=(max(6.0, 0.25 * len(rows) + 3), 4.0))
    series = [
        ("commanded_vs_known_mm", "|commanded − known from success|", "o-"),
        ("logged_vs_known_mm", "|logged − known from success|", "s--"),
        ("commanded_vs_logged_mm", "|commanded − logged|", "^:"),
    ]
    for key, label, style in series:
        values = [np.nan if row[key] is None else row[key] for row in rows]
        if not np.all(np.isnan(values)):
            ax.plot(x, values, style, label=label, markersize=4)
    ax.set_xlabel(f"replayed {'sample' if report['mode'] == 'samples' else 'servo iteration'}")
    ax.set_ylabel("in-plane distance (mm)")
    ax.set_title(f"replay of {Path(report['bag']).name} with {report['model'] or 'the servo'}")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=120)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_report(report: dict[str, Any], out: Path) -> tuple[Path, Path]:
    """``replay.json`` and ``replay.png`` in directory ``out`` (created), written atomically."""
    out.mkdir(parents=True, exist_ok=True)
    json_path, png_path = out / "replay.json", out / "replay.png"
    fd, tmp = tempfile.mkstemp(prefix=".replay.", suffix=".json", dir=out)
    with os.fdopen(fd, "w") as fh:
        json.dump(report, fh, indent=2)
    os.replace(tmp, json_path)
    plot_replay(report, png_path)
    return json_path, png_path
