"""Plant physics: insertion only within the clearance, force on the surface, variation, state."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from plant import Plant, Variation, apply_variation, build_mjcf, no_variation, sample_variation
from plant.errors import SimulationError
from plant.sim.mjcf import LIGHTS, SENSOR_DIMS, sensor_layout
from plant.sim.physics import INSERTED_FRACTION
from vsdata.cards import BUILTIN_CARDS, load_card

CARDS = list(BUILTIN_CARDS)
DIRECTIONS_DEG = (0.0, 22.5, 45.0, 90.0, 150.0, 200.0, 270.0, 315.0)
SPEEDS = (0.01, 0.05)  # m/s: slow, and the cards' max speed


def descend(
    plant: Plant, xy: np.ndarray, speed: float, z0: float = 1.0e-3, depth: float = 3.0e-3
) -> dict[str, float]:
    """A straight descent at ``speed`` from ``z0`` above the board until contact force or depth.

    The setpoint moves down one physics step at a time until the force along
    l exceeds the card's contact force; then it drops 0.5 mm further (a pin on
    the surface must stay there, pressed at the actuators' force limit) and
    the plant settles.
    """
    card = plant.card
    plant.reset(np.array([xy[0], xy[1], z0]))
    z = z0
    peak = 0.0
    while z > -depth:
        z -= speed * plant.timestep
        plant.set_target(np.array([xy[0], xy[1], z]))
        plant.step(1)
        peak = max(peak, plant.force_along_l)
        if plant.force_along_l > card.robot.contact_force:
            plant.set_target(np.array([xy[0], xy[1], z - 0.5e-3]))
            break
    plant.step(150)
    return {
        "inserted": float(plant.inserted),
        "depth": plant.insertion_depth,
        "force": plant.force_along_l,
        "peak": peak,
        "lateral": float(np.linalg.norm(plant.tcp_position[:2] - xy)),
    }


@pytest.fixture(scope="module", params=CARDS)
def nominal_plant(request: pytest.FixtureRequest) -> Plant:
    card = load_card(request.param)
    return Plant(card, no_variation(card))


def test_centred_attempt_inserts(nominal_plant: Plant) -> None:
    card = nominal_plant.card
    for speed in SPEEDS:
        out = descend(nominal_plant, np.zeros(2), speed)
        assert out["inserted"] == 1.0, (card.name, speed, out)
        assert out["depth"] > 2.5e-3  # all the way down to the 3 mm setpoint (or the seat)
        assert out["peak"] < card.robot.contact_force  # nothing touched on the way in


def test_within_clearance_inserts(nominal_plant: Plant) -> None:
    card = nominal_plant.card
    r = card.clearance / 2 - 20e-6
    for deg in DIRECTIONS_DEG:
        a = math.radians(deg)
        out = descend(nominal_plant, r * np.array([math.cos(a), math.sin(a)]), 0.02)
        assert out["inserted"] == 1.0, (card.name, deg, out)


@pytest.mark.slow
def test_beyond_clearance_stops_on_the_surface(nominal_plant: Plant) -> None:
    """|offset| = clearance/2 + 0.1 mm: the pins stand on the board and the force shows it."""
    card = nominal_plant.card
    r = card.clearance / 2 + 0.1e-3
    rng = np.random.default_rng(7)
    for speed in (0.003, *SPEEDS):
        for deg in np.arange(0.0, 360.0, 15.0) + 3.7:
            a = math.radians(deg)
            xy = r * np.array([math.cos(a), math.sin(a)])
            out = descend(nominal_plant, xy, speed, z0=1.0e-3 + rng.uniform(0, 50e-6))
            assert out["inserted"] == 0.0, (card.name, speed, deg, out)
            assert abs(out["depth"]) < 10e-6, out  # resting on the top surface
            # Pressed at the actuators' force limit (5x the contact force) and held there.
            assert out["force"] > 4 * card.robot.contact_force, out
            assert out["lateral"] < 50e-6, out


def test_force_is_zero_in_free_air_and_depth_follows_the_tcp() -> None:
    card = load_card("LED")
    plant = Plant(card, no_variation(card))
    plant.reset([0.0, 0.0, 2e-3])
    plant.step(50)
    assert abs(plant.force_along_l) < 1e-6
    assert plant.insertion_depth == pytest.approx(-2e-3, abs=1e-7)
    assert not plant.inserted
    assert plant.tcp_position == pytest.approx([0.0, 0.0, 2e-3], abs=1e-9)


def test_inserted_threshold_is_a_fraction_of_the_board() -> None:
    card = load_card("PH")
    plant = Plant(card, no_variation(card))
    threshold = INSERTED_FRACTION * card.hole.board_thickness
    for depth, expect in ((threshold - 50e-6, False), (threshold + 50e-6, True)):
        plant.reset([0.0, 0.0, -depth])
        plant.step(20)
        assert plant.inserted is expect


@pytest.mark.parametrize("name", ["LED", "DSUB"])
def test_a_fully_pushed_part_stops_on_its_seat(name: str) -> None:
    card = load_card(name)
    plant = Plant(card, no_variation(card))
    plant.reset([0.0, 0.0, 0.5e-3])
    plant.set_target([0.0, 0.0, -card.pins.length - 2e-3])  # far below the seat
    plant.step(1500)
    seated = card.pins.length - card.body.standoff
    assert plant.insertion_depth == pytest.approx(seated, abs=20e-6)
    assert plant.force_along_l > 4 * card.robot.contact_force  # the body bears on the board


def test_position_actuators_track_the_target() -> None:
    card = load_card("C1")
    plant = Plant(card, no_variation(card))
    target = np.array([0.4e-3, -0.3e-3, 2.0e-3])
    plant.set_target(target)
    plant.step(100)  # 0.1 s: well past the servo's settling time
    assert plant.tcp_position == pytest.approx(target, abs=1e-7)
    assert plant.target == pytest.approx(target)
    assert plant.time == pytest.approx(0.1)


def test_bad_target_and_step_are_refused() -> None:
    card = load_card("LED")
    plant = Plant(card, no_variation(card))
    with pytest.raises(SimulationError, match="3 finite"):
        plant.set_target([0.0, float("nan"), 0.0])
    with pytest.raises(SimulationError, match="3 finite"):
        plant.set_target([0.0, 0.0])
    with pytest.raises(SimulationError, match="negative"):
        plant.step(-1)


def test_model_names_and_sensor_layout() -> None:
    card = load_card("DSUB")
    model = mujoco.MjModel.from_xml_string(build_mjcf(card))
    for obj, names in (
        (mujoco.mjtObj.mjOBJ_BODY, ["tcp", "part", "board"]),
        (mujoco.mjtObj.mjOBJ_ACTUATOR, ["tcp_x", "tcp_y", "tcp_z"]),
        (mujoco.mjtObj.mjOBJ_CAMERA, ["cam0", "cam1", "overview"]),
        (mujoco.mjtObj.mjOBJ_LIGHT, list(LIGHTS)),
    ):
        for name in names:
            assert mujoco.mj_name2id(model, obj, name) >= 0, name
    layout = sensor_layout()
    assert list(layout) == list(SENSOR_DIMS)
    for name, (adr, dim) in layout.items():
        i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)
        assert (int(model.sensor_adr[i]), int(model.sensor_dim[i])) == (adr, dim)
    # Contacts only where needed: pins and seat against the board boxes, nothing else.
    colliding = [
        g for g in range(model.ngeom) if model.geom_contype[g] or model.geom_conaffinity[g]
    ]
    pins = card.pins.count
    board = [g for g in colliding if model.geom_conaffinity[g]]
    assert len(colliding) - len(board) == pins + 1
    rows = 2 if card.pins.layout == "staggered" else 1
    assert len(board) == 8 * pins + 2 * rows + 2 + 1  # 8 per hole, fillers, the seat stop


def test_sample_variation_is_deterministic_and_within_the_card() -> None:
    card = load_card("PH")
    v = card.variation
    a, b = sample_variation(card, 5), sample_variation(card, 5)
    assert a == b
    assert a != sample_variation(card, 6)
    for seed in range(30):
        s = sample_variation(card, seed)
        assert np.hypot(*s.grasp_offset) <= v.grasp_offset
        assert np.hypot(*s.board_offset) <= v.board_offset
        assert len(s.pin_tips) == card.pins.count
        assert all(np.hypot(*t) <= v.bent_pin for t in s.pin_tips)
        assert v.light_gain[0] <= s.light_gain <= v.light_gain[1]
        assert all(np.linalg.norm(e) <= v.camera_position_error for e in s.camera_position_errors)
        assert all(np.linalg.norm(e) <= v.camera_rotation_error for e in s.camera_rotation_errors)
    assert Variation.from_dict(a.to_dict()) == a


def _model_fields(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    out = {}
    for name in dir(model):
        if name.startswith("_"):
            continue
        try:
            value = getattr(model, name)
        except Exception:  # some attributes are not plain readable values
            continue
        if isinstance(value, np.ndarray):
            out[name] = value.copy()
    return out


def test_apply_variation_writes_only_the_documented_fields() -> None:
    card = load_card("DSUB")
    xml = build_mjcf(card)
    fresh = mujoco.MjModel.from_xml_string(xml)
    varied = mujoco.MjModel.from_xml_string(xml)
    variation = sample_variation(card, 3)
    apply_variation(varied, card, variation)
    before, after = _model_fields(fresh), _model_fields(varied)
    changed = {k for k in before if not np.array_equal(before[k], after[k])}
    assert changed == {"body_pos", "body_quat", "light_diffuse", "cam_pos", "cam_quat"}
    # The documented formulas, checked independently.
    body = mujoco.mjtObj.mjOBJ_BODY
    part = mujoco.mj_name2id(varied, body, "part")
    assert varied.body_pos[part] == pytest.approx([*variation.grasp_offset, 0.0])
    board = mujoco.mj_name2id(varied, body, "board")
    assert varied.body_pos[board] == pytest.approx([*variation.board_offset, 0.0])
    key = mujoco.mj_name2id(varied, mujoco.mjtObj.mjOBJ_LIGHT, "key")
    assert varied.light_diffuse[key] == pytest.approx(
        variation.light_gain * fresh.light_diffuse[key]
    )


def test_bent_pin_tip_moves_by_the_deflection() -> None:
    card = load_card("LED")
    base = no_variation(card)
    tips = ((40e-6, -25e-6), (0.0, 0.0))
    bent = Variation(
        base.grasp_offset,
        base.board_offset,
        tips,
        1.0,
        base.camera_position_errors,
        base.camera_rotation_errors,
    )
    plant = Plant(card, bent)
    mujoco.mj_forward(plant.model, plant.data)
    g = mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_GEOM, "pin0")
    axis = plant.data.geom_xmat[g].reshape(3, 3)[:, 2]
    tip = plant.data.geom_xpos[g] - axis * plant.model.geom_size[g][1]
    nominal = np.array([*card.pins.positions()[0], 0.0]) + plant.tcp_position
    assert tip[:2] - nominal[:2] == pytest.approx(tips[0], abs=1e-9)


@pytest.mark.parametrize("name", CARDS)
def test_varied_plant_inserts_at_its_true_success_position(name: str) -> None:
    card = load_card(name)
    plant = Plant(card, seed=11)
    success = plant.true_success_tcp
    out = descend(plant, success[:2], 0.02)
    assert out["inserted"] == 1.0, out
    miss = success[:2] + (card.clearance / 2 + card.variation.bent_pin + 0.1e-3) * np.array([0, 1])
    assert descend(plant, miss, 0.02)["inserted"] == 0.0


def test_state_round_trip_is_bit_exact() -> None:
    card = load_card("PH")
    plant = Plant(card, seed=2)
    plant.set_target([0.1e-3, 0.0, -0.5e-3])
    plant.step(40)
    saved = plant.get_state()
    plant.set_target([0.2e-3, 0.1e-3, -2e-3])
    plant.step(120)
    first = (plant.data.qpos.copy(), plant.data.qvel.copy(), plant.force_along_l, plant.time)
    plant.set_state(saved)
    plant.step(0)
    plant.set_target([0.2e-3, 0.1e-3, -2e-3])
    plant.step(120)
    second = (plant.data.qpos.copy(), plant.data.qvel.copy(), plant.force_along_l, plant.time)
    assert np.array_equal(first[0], second[0]) and np.array_equal(first[1], second[1])
    assert first[2:] == second[2:]
    with pytest.raises(SimulationError, match="values"):
        plant.set_state(saved[:-8])


def test_queries_do_not_change_the_trajectory() -> None:
    """Sensors run mj_forward lazily; a plant that is queried every step stays bit-identical."""
    card = load_card("C2")
    a, b = Plant(card, seed=4), Plant(card, seed=4)
    for k in range(300):
        target = [0.2e-3 * math.sin(k / 40), 0.0, 1e-3 - 1e-5 * k]
        a.set_target(target)
        b.set_target(target)
        a.step(1)
        b.step(1)
        _ = (a.tcp_position, a.force_along_l, a.inserted)
    assert np.array_equal(a.data.qpos, b.data.qpos)
    assert np.array_equal(a.data.qvel, b.data.qvel)
    assert a.force_along_l == b.force_along_l
