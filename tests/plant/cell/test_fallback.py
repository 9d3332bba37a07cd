"""The spiral that trusts the servo only within a disc, then searches from the nominal estimate."""

from __future__ import annotations

import numpy as np
import pytest

from plant.cell.controllers import SpiralSearch
from plant.cell.controllers.fallback import FallbackSpiral
from plant.cell.motion import MotionLimits
from plant.errors import ControllerError

EPS = 1e-4
LIMITS = MotionLimits(max_speed=0.05, max_acceleration=0.5)
L = np.array([0.0, 0.0, -1.0])
NOMINAL = np.zeros(3)
CENTRE = np.array([6e-4, -2e-4, 0.0])  # where a knocked camera sent the servo
TRUST = 1.5e-4


def _searches(trust: float = TRUST) -> tuple[FallbackSpiral, SpiralSearch]:
    kw = {"approach_height": 1.5e-3}
    fallback = FallbackSpiral(
        NOMINAL, L, EPS, 1.6e-3, LIMITS, centre=CENTRE, trust_radius=trust, **kw
    )
    return fallback, SpiralSearch(NOMINAL, L, EPS, 1.6e-3, LIMITS, **kw)


def test_the_trusted_disc_comes_first_and_is_covered() -> None:
    fallback, _ = _searches()
    k = fallback.trusted_nodes
    first = fallback.nodes[:k]
    assert k >= 7  # the centre and at least its first ring
    assert np.all(np.linalg.norm(first - CENTRE, axis=1) <= TRUST * (1 + 1e-9))
    np.testing.assert_allclose(first[0], CENTRE)
    # Every point within trust_radius - tolerance/2 lies within tolerance/2 of a node tried
    # first (the nodes end at the trust radius, so a first-stage success is never further).
    rng = np.random.default_rng(0)
    phi = rng.uniform(0, 2 * np.pi, 3000)
    rho = (TRUST - EPS / 2) * np.sqrt(rng.uniform(0, 1, 3000))
    rho[:500] = TRUST - EPS / 2  # the rim, where coverage is tightest
    pts = CENTRE + np.stack([rho * np.cos(phi), rho * np.sin(phi), 0 * phi], axis=1)
    nearest = np.min(np.linalg.norm(pts[:, None, :] - first[None, :, :], axis=2), axis=1)
    assert nearest.max() <= EPS / 2 * (1 + 1e-6)


def test_then_the_nominal_spiral_in_its_order_without_the_disc() -> None:
    fallback, plain = _searches()
    rest = fallback.nodes[fallback.trusted_nodes :]
    outside = np.linalg.norm(plain.nodes - CENTRE, axis=1) > TRUST * (1 + 1e-9)
    np.testing.assert_array_equal(rest, plain.nodes[outside])
    assert outside.sum() < len(plain.nodes)  # the disc lies inside the search: some were left out
    np.testing.assert_allclose(fallback.nodes_plane[:, :2], fallback.nodes[:, :2] - NOMINAL[:2])


def test_a_zero_radius_trusts_the_servoed_point_only() -> None:
    fallback, plain = _searches(0.0)
    assert fallback.trusted_nodes == 1
    np.testing.assert_allclose(fallback.nodes[0], CENTRE)
    assert len(fallback.nodes) in (len(plain.nodes), len(plain.nodes) + 1)


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ControllerError, match="trust_radius"):
        _searches(-1e-4)
    with pytest.raises(ControllerError, match="servoed centre"):
        FallbackSpiral(
            NOMINAL, L, EPS, 1e-3, LIMITS, 1.5e-3, centre=[np.nan, 0, 0], trust_radius=TRUST
        )


@pytest.mark.slow
def test_on_the_plant_a_wrong_servo_costs_the_disc_plus_a_spiral_only_search() -> None:
    from plant.cell.loop import run_controller
    from plant.sim.physics import Plant
    from vsdata.cards import load_card

    card = load_card("LED")
    trust = card.clearance / 2
    seed = 5
    probe = Plant(card, seed=seed)
    truth, nominal = probe.true_success_tcp, probe.nominal_hole
    probe.close()
    off = truth + np.array([0.7e-3, 0.3e-3, 0.0])  # the servo 0.76 mm from the hole

    def run(search: SpiralSearch) -> tuple[float, int, bool]:
        plant = Plant(card, seed=seed)
        try:
            out = run_controller(plant, search, start=plant.tcp_position, record=False)
        finally:
            plant.close()
        return out.time.total, out.attempts, out.success

    fallback = FallbackSpiral.for_card(card, off, nominal, trust)
    t_fb, n_fb, ok_fb = run(fallback)
    t_off, _, ok_off = run(SpiralSearch.from_card(card, off))
    _, n_nom, ok_nom = run(SpiralSearch.from_card(card, nominal))
    assert ok_fb and ok_off and ok_nom
    assert fallback.fell_back()
    assert n_fb <= fallback.trusted_nodes + n_nom  # the nominal search, less nodes tried
    assert t_fb < t_off / 2, (t_fb, t_off)  # the search from the servoed point is far longer
    # A servo that was right: the first node inserts and nothing falls back.
    right = FallbackSpiral.for_card(card, truth, nominal, trust)
    _, n_right, ok_right = run(right)
    assert ok_right and n_right == 1 and not right.fell_back()
