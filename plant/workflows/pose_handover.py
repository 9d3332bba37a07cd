"""The coarse stage's hand-over: from where PBVS left the TCP to a corrected hole estimate.

The pose model's desired pose is ``r0``: the TCP over the *nominal* hole at the
eye-in-hand reference height, the camera ``r0``'s view ``I*`` of the board in its nominal
place.  PBVS drives the camera until its view matches ``I*``, that is to ``r0`` relative to
the *real* board.  So where the TCP ends, composed with the hole's place in the TCP frame
at ``r0``, is where the hole is:

    ``h_pbvs = wTtcp_end · (wTtcp_r0⁻¹ · h_nominal)``

and the TCP's rotation at the end is the board's (the part turned as at ``r0``).  The
hand-over (:func:`handover_from_pbvs`) keeps only the in-plane part of that correction:
``h = h_believed + P(h_pbvs − h_believed)`` with ``P`` the projection on the plane
orthogonal to ``l``.  The depth of a one-image pose is its weakest DOF (issue 12 §1), while
the board's height along ``l`` is the fixture's, which the in-plane stage and the spiral
already allow for (their contact plane and the card's height range).  A PBVS run that did
not converge hands over nothing: the believed hole and the TCP's rotation as it stands
(the cell falls back to its search, issue 12 §5).

:class:`Descend` is the positioning stage that takes the TCP from the end of PBVS to the
approach height above the corrected hole, the start of the in-plane stage.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from plant.cell.controllers._base import Command, Observation
from plant.cell.motion import MotionLimits, Move
from plant.errors import ControllerError
from vsdata.labels import project_to_plane, unit
from vsdata.pose import check_pose, inverse
from vsdata.types import FloatArray


@dataclass(frozen=True)
class Handover:
    """What the coarse stage hands the in-plane stage."""

    hole: FloatArray  # the corrected hole estimate (world, metres): the new contact plane
    rotation: FloatArray  # wRtcp the in-plane stage keeps
    correction: FloatArray  # hole - believed hole (in the plane)
    trusted: bool  # False: PBVS did not converge, the believed hole is handed over

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (metres)."""
        return {
            "hole": [float(v) for v in self.hole],
            "correction_mm": [float(v) * 1e3 for v in self.correction],
            "trusted": self.trusted,
        }


def handover_from_pbvs(
    tcp_end: ArrayLike,
    tcp_r0: ArrayLike,
    nominal_hole: ArrayLike,
    believed_hole: ArrayLike,
    l: ArrayLike,  # noqa: E741 - the paper's name
    converged: bool,
) -> Handover:
    """The hand-over of a PBVS run (see the module): ``tcp_end`` the TCP pose ``wTtcp`` where
    it stopped, ``tcp_r0`` the TCP pose at ``r0``, the nominal and believed holes, the
    insertion direction ``l`` and whether the run converged."""
    end = check_pose(tcp_end, "TCP pose at the end of PBVS")
    r0 = check_pose(tcp_r0, "TCP pose at r0")
    h_nom = np.asarray(nominal_hole, dtype=np.float64)
    h_bel = np.asarray(believed_hole, dtype=np.float64)
    if h_nom.shape != (3,) or h_bel.shape != (3,):
        raise ControllerError("nominal and believed holes must be 3-vectors")
    if not converged:
        return Handover(h_bel.copy(), end[:3, :3].copy(), np.zeros(3), False)
    in_tcp = inverse(r0) @ np.append(h_nom, 1.0)
    h_pbvs = (end @ in_tcp)[:3]
    correction = project_to_plane(h_pbvs - h_bel, unit(l))
    return Handover(h_bel + correction, end[:3, :3].copy(), correction, True)


class Descend:
    """A positioning stage: one rest-to-rest move to ``target`` under ``motion``, then done
    (its final target, the hand-over point, is ``target``)."""

    def __init__(self, target: ArrayLike, motion: MotionLimits) -> None:
        t = np.asarray(target, dtype=np.float64)
        if t.shape != (3,) or not np.isfinite(t).all():
            raise ControllerError(f"descent target must be a finite 3-vector, got {target!r}")
        self.target: FloatArray = t
        self.motion = motion
        self._move: Move | None = None
        self._t0: float | None = None

    def reset(self, start: ArrayLike) -> None:
        """Begin the move from ``start``."""
        self._move = Move(np.asarray(start, dtype=np.float64), self.target, self.motion)
        self._t0 = None

    def step(self, obs: Observation) -> Command:
        """The move's setpoint; done once it has arrived."""
        if self._move is None:
            raise ControllerError("Descend.step() called before reset()")
        if self._t0 is None:
            self._t0 = obs.t
        tau = obs.t - self._t0
        if tau >= self._move.duration:
            info = {"descended_to": [float(v) for v in self.target], "seconds": tau}
            return Command(self.target, done=True, info=info)
        return Command(self._move.position(tau), activity="motion")


__all__ = ["Descend", "Handover", "handover_from_pbvs"]
