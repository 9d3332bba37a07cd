"""The insertion-event topic: ``std_msgs/msg/String`` messages carrying one JSON object each.

Any ROS tool decodes them (``ros2 topic echo``, Foxglove, rosbags); the JSON
object always has ``"event"`` and, except for ``session``, ``"insertion"`` (a
stable insertion id).  The event's time is the message's bag timestamp (ns).

=================  ==========================================================================
event              fields besides ``event`` and ``insertion``
=================  ==========================================================================
``session``        ``component``, ``cameras`` (names, in dataset order), ``l`` [3],
                   ``crop_side`` (m), ``resolution``, ``card_fingerprint``, ``controller``,
                   ``model``, ``seed`` (the build seed; the split seed), ``samples`` — once, first
``insertion_start``  ``source`` (JSON object, e.g. the sim seed) — optional
``attempt_start``  ``attempt`` (1-based), ``target`` [3] (m, world)
``attempt_failure``  ``attempt``: the attempt ended without insertion
``success``        ``attempt``, ``attempts`` (used by the search), ``tcp`` [3] (m, world: the
                   label position p*, the success position centred by probing), ``extras``
                   (evaluation-only values, e.g. ``true_hole``)
``failure``        ``attempts``, ``reason``: the search (or the sampling after it) gave up;
                   the insertion yields no samples
``sample_start``   ``sample`` (0-based index), ``target`` [3]: the TCP moves to a sample pose
``sample_end``     ``sample``: its images are taken (between start and end); ``occlusion``
                   [cams] (optional: the fraction of each crop an occluder covered, in a
                   world of conditions; the dataset's extra ``occlusion``)
``servo_iteration``  ``iteration`` (1-based), ``correction`` [3] (m, world: the commanded
                   in-plane correction ``e``), ``capture_stamp`` (ns: the images it used),
                   ``tcp`` [3] (the TCP at that capture)
``insertion_end``  ``success`` (bool) — optional
``pbvs_start``     a PBVS run (:mod:`plant.bags.pbvs`): ``reference`` (4x4 ``wTc0``),
                   ``hand_eye`` (4x4 ``tcpTc``), ``desired`` (4x4 ``c0Tc*``), ``reference_stamp``
                   (ns of the eye image ``I*``), ``resolution``, ``dof``, ``settings``,
                   ``limits``, ``start`` [6] (the start's ``c0Tc`` as x, y, z, θu: truth),
                   ``refine`` (null, or the refinement's ``settings``, ``K`` and ``plane``)
``pbvs_step``      ``iteration`` (1-based), ``capture_stamp`` (ns of the eye image),
                   ``measured_stamp`` (ns of the TCP pose the servo was given), ``estimate``
                   (4x4 ``c0Tc``), ``v`` [3], ``w`` [3], ``status``, ``reason``,
                   ``error_translation``, ``error_rotation``, ``clamped``, ``true_c0Tc``
                   (4x4, truth), ``covered``, ``refined`` (null without a refinement)
``pbvs_end``       ``status``, ``reason``, ``iterations``, ``time``, ``true_c0Tc`` (4x4, truth)
=================  ==========================================================================

Only ``success`` and ``sample_start``/``sample_end`` are needed to build a
dataset; ``tcp`` and ``attempts`` may be left out (the pose nearest the success
event and the count of ``attempt_start`` are used instead).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

from plant.errors import BagError

SESSION = "session"
INSERTION_START = "insertion_start"
ATTEMPT_START = "attempt_start"
ATTEMPT_FAILURE = "attempt_failure"
SUCCESS = "success"
FAILURE = "failure"
SAMPLE_START = "sample_start"
SAMPLE_END = "sample_end"
SERVO_ITERATION = "servo_iteration"
INSERTION_END = "insertion_end"
PBVS_START = "pbvs_start"
PBVS_STEP = "pbvs_step"
PBVS_END = "pbvs_end"

EVENT_KINDS = (
    SESSION,
    INSERTION_START,
    ATTEMPT_START,
    ATTEMPT_FAILURE,
    SUCCESS,
    FAILURE,
    SAMPLE_START,
    SAMPLE_END,
    SERVO_ITERATION,
    INSERTION_END,
    PBVS_START,
    PBVS_STEP,
    PBVS_END,
)


@dataclass(frozen=True)
class Event:
    """One insertion event: its kind, time (ns), insertion id and the rest of its JSON fields."""

    kind: str
    stamp: int
    insertion: str | None
    fields: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> str:
        """The message text (compact JSON, keys in a fixed order)."""
        body: dict[str, Any] = {"event": self.kind}
        if self.insertion is not None:
            body["insertion"] = self.insertion
        body.update(self.fields)
        return json.dumps(body, allow_nan=False, separators=(",", ":"))


def make_event(kind: str, stamp: int, insertion: str | None = None, **fields: Any) -> Event:
    """An :class:`Event`, refusing unknown kinds and a missing insertion id."""
    if kind not in EVENT_KINDS:
        raise BagError(f"unknown event kind {kind!r}; known: {', '.join(EVENT_KINDS)}")
    if kind != SESSION and not insertion:
        raise BagError(f"event {kind!r} needs an insertion id")
    return Event(kind, int(stamp), insertion, dict(fields))


def parse_event(text: str, stamp: int, where: str) -> Event | None:
    """Parse one event message; ``None`` for a kind this version does not know (ignored).

    Malformed JSON or a known event lacking its insertion id raises :class:`BagError`
    naming ``where`` (topic and time).
    """
    try:
        body = json.loads(text)
    except json.JSONDecodeError as exc:
        raise BagError(f"{where}: event is not JSON ({exc.msg}): {text[:80]!r}") from None
    if not isinstance(body, dict) or not isinstance(body.get("event"), str):
        raise BagError(f'{where}: event is not a JSON object with an "event" field: {text[:80]!r}')
    kind = body.pop("event")
    if kind not in EVENT_KINDS:
        return None
    insertion = body.pop("insertion", None)
    if kind != SESSION and (not isinstance(insertion, str) or not insertion):
        raise BagError(f'{where}: event {kind!r} has no "insertion" id')
    return Event(kind, stamp, insertion, body)
