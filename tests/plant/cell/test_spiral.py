"""The spiral search: the covering guarantee, the (|e|/eps)^2 law, the state machine, the plant.

The pure-controller tests drive :class:`SpiralSearch` against a kinematic point
(a flat surface with one round hole): they check the controller's logic only.
What the search does on the physics is tested on the real :class:`plant.Plant`
at the end of this file.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant.cell.controllers import (
    Command,
    Observation,
    SpiralSearch,
    attempts_bound,
    coverage_radius,
    hex_spacing,
    hex_spiral_nodes,
    plane_basis,
)
from plant.cell.motion import MotionLimits
from plant.errors import ControllerError

EPS = 1e-4  # the paper's 0.1 mm tolerance
LIMITS = MotionLimits(max_speed=0.05, max_acceleration=0.5)
L = np.array([0.0, 0.0, -1.0])


def _disc_points(radius: float, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rho = radius * np.sqrt(rng.uniform(0, 1, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    pts = np.stack([rho * np.cos(phi), rho * np.sin(phi)], axis=1)
    # The boundary circle too, where coverage is tightest.
    ring = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    return np.concatenate([pts, radius * np.stack([np.cos(ring), np.sin(ring)], axis=1)])


def _nearest(nodes: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance to the nearest node, and every distance ``[points, nodes]``."""
    d = np.sqrt(
        np.maximum((pts**2).sum(1)[:, None] + (nodes**2).sum(1)[None, :] - 2 * pts @ nodes.T, 0.0)
    )
    return d.min(axis=1), d


# --- the grid -----------------------------------------------------------------


def test_spacing_gives_an_empty_circle_of_the_tolerance() -> None:
    a = hex_spacing(EPS)
    assert a == pytest.approx(EPS * math.sqrt(3) / 2)
    # The circumradius of the lattice triangle is the radius of the largest empty circle.
    assert a / math.sqrt(3) == pytest.approx(EPS / 2)


@pytest.mark.parametrize("radius", [1e-4, 5e-4, 1.6e-3])
def test_covering_guarantee(radius: float) -> None:
    nodes = hex_spiral_nodes(EPS, radius)
    pts = _disc_points(radius, 20000)
    dmin, _ = _nearest(nodes, pts)
    # Every point of the search disc lies within tolerance/2 of a visited node ...
    assert dmin.max() <= EPS / 2 * (1 + 1e-9)
    # ... and the bound is tight: the grid is not denser than needed.
    assert dmin.max() > 0.95 * EPS / 2
    # Only the nodes the guarantee needs are visited.
    assert np.linalg.norm(nodes, axis=1).max() <= coverage_radius(EPS, radius) * (1 + 1e-9)


def test_nodes_spiral_outwards_between_neighbours() -> None:
    nodes = hex_spiral_nodes(EPS, 1e-3)
    a = hex_spacing(EPS)
    np.testing.assert_array_equal(nodes[0], [0.0, 0.0])
    steps = np.linalg.norm(np.diff(nodes, axis=0), axis=1)
    # Nearly every step goes to a neighbouring node; none jumps far.
    assert np.mean(np.isclose(steps, a)) > 0.9
    assert steps.max() < 5 * a
    # No node is visited twice.
    assert len(np.unique(np.round(nodes / a, 6), axis=0)) == len(nodes)
    # Outwards: the distance from the centre never falls back by more than one grid step.
    radius = np.linalg.norm(nodes, axis=1)
    assert np.all(radius >= np.maximum.accumulate(radius) - a * (1 + 1e-9))


def test_points_are_covered_before_the_attempts_bound() -> None:
    radius = 1.2e-3
    nodes = hex_spiral_nodes(EPS, radius)
    pts = _disc_points(radius, 3000, seed=1)
    _, d = _nearest(nodes, pts)
    first = np.argmax(d <= EPS / 2 * (1 + 1e-9), axis=1)  # first covering node in visiting order
    bounds = np.array([attempts_bound(EPS, float(np.linalg.norm(p))) for p in pts])
    assert np.all(first + 1 <= bounds)


def test_attempts_grow_like_error_over_tolerance_squared() -> None:
    nodes = hex_spiral_nodes(EPS, 2e-3)
    errors = np.geomspace(2e-4, 1.6e-3, 8)
    rng = np.random.default_rng(2)
    means = []
    for e in errors:
        phi = rng.uniform(0, 2 * np.pi, 400)
        pts = e * np.stack([np.cos(phi), np.sin(phi)], axis=1)
        _, d = _nearest(nodes, pts)
        means.append(np.mean(np.argmax(d <= EPS / 2 * (1 + 1e-9), axis=1) + 1))
    slope = np.polyfit(np.log(errors / EPS), np.log(means), 1)[0]
    assert 1.8 < slope < 2.2
    ratio = np.asarray(means) / (errors / EPS) ** 2
    # A hex spiral needs about pi / (3 sqrt(3) / 8) = 4.8 nodes per (|e|/eps)^2.
    assert np.all((ratio > 3.0) & (ratio < 6.5))


def test_plane_basis_is_orthonormal_and_in_plane() -> None:
    for l_vec in ([0, 0, -1], [1, 0, 0], [0.3, -0.2, -0.9]):
        basis = plane_basis(l_vec)
        lv = np.asarray(l_vec, dtype=float) / np.linalg.norm(l_vec)
        np.testing.assert_allclose(basis @ basis.T, np.eye(2), atol=1e-12)
        np.testing.assert_allclose(basis @ lv, 0.0, atol=1e-12)
    np.testing.assert_allclose(plane_basis([0, 0, -1]), [[1, 0, 0], [0, 1, 0]], atol=1e-12)


def test_bad_grid_arguments_are_refused() -> None:
    with pytest.raises(ControllerError, match="tolerance"):
        hex_spiral_nodes(0.0, 1e-3)
    with pytest.raises(ControllerError, match="search radius"):
        hex_spiral_nodes(EPS, -1.0)
    with pytest.raises(ControllerError, match="too many nodes"):
        hex_spiral_nodes(EPS, 1.0)


# --- the state machine against a kinematic point -----------------------------


class _PointWithHole:
    """A TCP that follows its setpoint exactly, above a flat surface (z = 0) with a round hole.

    Inside the hole (in-plane distance < ``radius``) the TCP descends freely and the
    detector fires past ``inserted_depth``; elsewhere the surface stops it and
    pushes back with stiffness ``k``.
    """

    def __init__(self, hole_xy: np.ndarray, radius: float, k: float = 5e4) -> None:
        self.hole_xy = hole_xy
        self.radius = radius
        self.k = k
        self.inserted_depth = 3e-4

    def observe(self, t: float, setpoint: np.ndarray) -> Observation:
        depth = -setpoint[2]
        in_hole = float(np.hypot(*(setpoint[:2] - self.hole_xy))) < self.radius
        tcp = setpoint.copy()
        force = 0.0
        if depth > 0 and not in_hole:
            tcp[2] = 0.0
            force = self.k * depth
        inserted = bool(depth > self.inserted_depth and in_hole)
        return Observation(t=t, tcp=tcp, force=force, inserted=inserted)


def _run(
    search: SpiralSearch, point: _PointWithHole, start: np.ndarray, dt: float = 1e-3
) -> tuple[Command, list[Command], float]:
    search.reset(start)
    t, setpoint, commands = 0.0, start.copy(), []
    while True:
        cmd = search.step(point.observe(t, setpoint))
        commands.append(cmd)
        if cmd.done:
            return cmd, commands, t
        setpoint = cmd.target
        t += dt
        assert t < 600.0, "the search did not end"


def _search(radius: float = 5e-4, **kw: float) -> SpiralSearch:
    return SpiralSearch(np.zeros(3), L, EPS, radius, LIMITS, approach_height=1.5e-3, **kw)


@pytest.mark.parametrize(
    ("hole_xy", "hole_radius"),
    [((0.0, 0.0), EPS / 2), ((2.3e-4, -1.1e-4), EPS / 2 * (1 + 1e-9)), ((-3e-4, 2e-4), 1.5e-4)],
)
def test_search_inserts_at_the_first_covering_node(
    hole_xy: tuple[float, float], hole_radius: float
) -> None:
    search = _search()
    hole = np.asarray(hole_xy)
    point = _PointWithHole(hole, hole_radius)
    start = np.array([4e-4, -2e-4, 3e-3])  # not yet above the centre: there is an approach
    final, commands, _ = _run(search, point, start)
    expected = int(np.argmax(np.linalg.norm(search.nodes_plane - hole, axis=1) < hole_radius))
    assert final.info["success"] is True
    assert final.info["attempts"] == expected + 1
    assert final.info["node_index"] == expected
    assert final.info["contacts"] == expected  # every earlier attempt stood on the surface
    assert final.info["misses"] == 0
    position = np.asarray(final.info["success_position"])
    assert position[2] == pytest.approx(0.0, abs=1e-12)  # on the contact plane
    assert np.linalg.norm(position[:2] - hole) < hole_radius
    assert search.result is not None and search.result.success
    # The first approach is motion, the attempts are search.
    assert commands[0].activity == "motion"
    assert {c.activity for c in commands[1:]} <= {"motion", "search"}
    assert commands[-2].activity == "search"


def test_setpoints_respect_the_motion_limits() -> None:
    search = _search(descent_speed=0.01)
    point = _PointWithHole(np.array([2.5e-4, 1.5e-4]), EPS / 2)
    dt = 1e-3
    _, commands, _ = _run(search, point, np.array([0.0, 0.0, 1.5e-3]), dt=dt)
    targets = np.array([c.target for c in commands])
    speeds = np.linalg.norm(np.diff(targets, axis=0), axis=1) / dt
    assert speeds.max() <= LIMITS.max_speed * (1 + 1e-6)
    # The guarded descent onto the surface runs at the descent speed.
    guarded = [i for i, c in enumerate(commands[:-1]) if c.info.get("phase") == "guarded"]
    assert speeds[guarded].max() <= 0.01 * (1 + 1e-6)
    # Contact is detected and braked: the setpoint never goes far into the surface.
    # (force threshold / stiffness, the braking distance, two ticks of detection latency)
    brake = 0.01**2 / (2 * LIMITS.max_acceleration)
    overshoot = search.contact_force / point.k + brake + 2 * 0.01 * dt
    on_surface = [c.info["attempt"] < search.attempts for c in commands[:-1]]
    assert -targets[:-1][on_surface, 2].min() <= overshoot


def test_search_fails_cleanly_when_the_hole_lies_outside_the_radius() -> None:
    search = _search(radius=2e-4)
    point = _PointWithHole(np.array([6e-4, 0.0]), EPS / 2)
    final, _, t = _run(search, point, np.array([0.0, 0.0, 1.5e-3]), dt=2e-3)
    assert final.info["success"] is False
    assert final.info["success_position"] is None
    assert final.info["attempts"] == len(search.nodes) == final.info["contacts"]
    # Each attempt costs a retract, a hop and a descent: a few tenths of a second.
    assert 0.1 < t / len(search.nodes) < 1.0


def test_a_miss_at_full_depth_retracts_and_continues() -> None:
    # A hole that lets the TCP down but whose detector never fires: every attempt is a miss.
    search = _search(radius=1e-4)
    point = _PointWithHole(np.zeros(2), 1.0)
    point.inserted_depth = 1.0
    final, _, _ = _run(search, point, np.array([0.0, 0.0, 1.5e-3]), dt=2e-3)
    assert final.info["success"] is False
    assert final.info["misses"] == len(search.nodes)


def test_a_jammed_tcp_stops_the_search() -> None:
    search = _search()
    start = np.array([0.0, 0.0, 1.5e-3])
    search.reset(start)
    stuck = Observation(t=0.0, tcp=start, force=0.0, inserted=False)
    command = search.step(stuck)
    t = 0.0
    while not command.done:
        t += 1e-3
        command = search.step(Observation(t=t, tcp=start, force=0.0, inserted=False))
        assert t < 1.0
    assert command.info["jammed"] is True
    assert command.info["success"] is False
    # It stopped as soon as the setpoint ran away from the measured TCP: the setpoint
    # accelerating at the limit needs sqrt(2 e / a) to get e away.
    assert command.info["attempts"] == 1
    assert t == pytest.approx(math.sqrt(2 * search.max_following_error / 0.5), abs=2e-3)


def test_misuse_is_refused() -> None:
    search = _search()
    obs = Observation(t=0.0, tcp=np.zeros(3), force=0.0, inserted=False)
    with pytest.raises(ControllerError, match="before reset"):
        search.step(obs)
    start = np.array([0.0, 0.0, 1.5e-3])
    search.reset(start)
    search.step(Observation(t=1.0, tcp=start, force=0.0, inserted=False))
    with pytest.raises(ControllerError, match="backwards"):
        search.step(obs)
    with pytest.raises(ControllerError, match="guard_height"):
        _search(guard_height=2e-3)
    with pytest.raises(ControllerError, match="hole estimate"):
        SpiralSearch([0.0, np.nan, 0.0], L, EPS, 1e-3, LIMITS, 1e-3)


# --- on the real plant ------------------------------------------------------------

CARDS = ("PH", "LED", "C1", "DSUB", "C2")


@pytest.mark.slow
@pytest.mark.parametrize("name", CARDS)
def test_a_part_within_the_search_radius_is_always_inserted(name: str) -> None:
    from plant.cell.loop import VERIFY_DEPTH, spiral_insert
    from plant.sim.physics import Plant
    from vsdata.cards import load_card

    card = load_card(name)
    radius = 0.5e-3  # a smaller disc than the card's keeps the test short; the law is the same
    rng = np.random.default_rng(list(CARDS).index(name))
    for k, fraction in enumerate((0.35, 0.7, 1.0)):
        plant = Plant(card, seed=100 + k)
        truth = plant.true_success_tcp
        phi = rng.uniform(0, 2 * np.pi)
        error = fraction * radius * np.array([np.cos(phi), np.sin(phi), 0.0])
        estimate = truth + error  # the cell believes the hole is |e| away from where it is
        plant.reset(estimate + np.array([0.0, 0.0, card.robot.approach_height]))
        outcome = spiral_insert(
            plant, card, hole_estimate=estimate, search_radius=radius, record=True
        )
        assert outcome.success, (name, fraction, outcome.info)
        # the pins are in: the plant's detector, or the card's declared depth, which the
        # loop has checked against the plant's own depth
        assert plant.inserted or (outcome.info["declared"] and plant.insertion_depth > VERIFY_DEPTH)
        # The search stops at the first node of the spiral that inserts, within the clearance.
        found = outcome.success_position
        assert found is not None
        assert np.linalg.norm((found - truth)[:2]) < card.clearance / 2
        assert outcome.attempts <= attempts_bound(
            card.collection.search_tolerance, fraction * radius
        )
        # The clock accounts for every simulated second, and nothing but the search is charged.
        assert outcome.time.total == pytest.approx(plant.time, abs=1e-9)
        assert outcome.time.search + outcome.time.motion == pytest.approx(outcome.time.total)
        traj = outcome.trajectory
        assert traj is not None and len(traj) > 10
        # Every attempt that did not insert stood on the surface with about the contact force.
        assert outcome.info["contacts"] == outcome.attempts - 1
        assert traj.force.max() < 5 * card.robot.contact_force


@pytest.mark.slow
def test_a_part_at_the_full_card_radius_is_inserted() -> None:
    from plant.cell.loop import spiral_insert
    from plant.sim.physics import Plant
    from vsdata.cards import load_card

    card = load_card("PH")
    plant = Plant(card, seed=7)
    truth = plant.true_success_tcp
    radius = card.collection.search_radius
    estimate = truth + radius * np.array([np.cos(2.0), np.sin(2.0), 0.0])
    outcome = spiral_insert(plant, card, hole_estimate=estimate, control_period=0.002)
    assert outcome.success, outcome.info
    assert np.linalg.norm((outcome.success_position - truth)[:2]) < card.clearance / 2


@pytest.mark.slow
def test_a_hole_outside_the_search_radius_is_not_found() -> None:
    from plant.cell.loop import spiral_insert
    from plant.sim.physics import Plant
    from vsdata.cards import load_card

    card = load_card("LED")
    plant = Plant(card, seed=3)
    radius = 0.15e-3
    # More than the radius plus the clearance away: no node of the search can insert.
    estimate = plant.true_success_tcp + np.array([radius + card.clearance + 0.1e-3, 0.0, 0.0])
    outcome = spiral_insert(plant, card, hole_estimate=estimate, search_radius=radius)
    assert not outcome.success
    assert outcome.success_position is None
    assert outcome.attempts == len(hex_spiral_nodes(card.collection.search_tolerance, radius))
    assert not plant.inserted
