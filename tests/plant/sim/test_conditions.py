"""Conditions of the plant: worlds and their parsing, the per-insertion draws, captures, the
counter-based generator, the image noise, occluders, clutter, yaw and height."""

from __future__ import annotations

import dataclasses
import math
import re

import mujoco
import numpy as np
import pytest

from plant import Plant
from plant.errors import ConditionsError
from plant.sim import conditions as cond
from plant.sim.clutter import blocks_view, card_layout, pcb_layout, text_strokes
from plant.sim.mjcf import build_mjcf
from plant.sim.variation import Variation, no_variation, sample_variation
from plant.workflows.settle import settle_at
from vsdata.cards import load_card


def test_named_worlds_and_lists() -> None:
    assert cond.parse_world("none").active == ()
    assert cond.parse_world("default").active == cond.CONDITIONS
    assert not cond.parse_world("default").extreme and cond.parse_world("all").extreme
    w = cond.parse_world("lights,occluders:0.5")
    assert w.active == ("lights", "occluders")
    assert w.strength("lights") == 1.0 and w.strength("occluders") == 0.5
    assert w.strength("yaw") == 0.0
    w = cond.parse_world("default,occluders:0")
    assert "occluders" not in w.active and "lights" in w.active
    half = cond.parse_world("default:0.5")
    assert set(half.strengths) == {0.5}
    assert cond.World.from_dict(w.to_dict()) == w


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("glare", "unknown condition 'glare'"),
        ("lights:1.5", "must lie in [0, 1]"),
        ("lights:-0.1", "must lie in [0, 1]"),
        ("lights:bright", "must be a number"),
        ("lights,lights:0.5", "given twice"),
        ("lights,default", "must come first"),
        ("none:0.5", "takes no strength"),
        ("", "empty world"),
    ],
)
def test_bad_worlds_are_one_message(text: str, message: str) -> None:
    with pytest.raises(ConditionsError, match=message.replace("[", r"\[").replace("]", r"\]")):
        cond.parse_world(text)


def test_the_none_world_is_the_clean_plant() -> None:
    card = load_card("LED")
    assert build_mjcf(card, cond.NONE.features(card)) == build_mjcf(card)
    assert sample_variation(card, 4, "none") == sample_variation(card, 4)
    assert Variation.from_dict(sample_variation(card, 4).to_dict()) == sample_variation(card, 4)


def test_old_variation_dicts_read_as_the_clean_world() -> None:
    card = load_card("LED")
    old = sample_variation(card, 9).to_dict()
    for key in (
        "part_yaw",
        "part_tilt",
        "board_height",
        "shadow_light",
        "clutter_yaw",
        "clutter_slots",
        "world",
    ):
        old.pop(key)
    v = Variation.from_dict(old)
    assert v.world == cond.NONE and v.part_yaw == 0.0 and v.board_height == 0.0
    assert v == sample_variation(card, 9)


def test_a_seed_draws_the_same_variation_in_every_world() -> None:
    card = load_card("PH")
    clean = sample_variation(card, 21, "none")
    for world in ("default", "all", "yaw", "lights,noise:0.3"):
        v = sample_variation(card, 21, world)
        assert (v.grasp_offset, v.board_offset, v.pin_tips) == (
            clean.grasp_offset,
            clean.board_offset,
            clean.pin_tips,
        )
        assert v.camera_position_errors == clean.camera_position_errors
        assert Variation.from_dict(v.to_dict()) == v


def test_strengths_scale_the_card_ranges_and_all_sits_at_them() -> None:
    card = load_card("LED")
    r = card.conditions
    for seed in range(20):
        d = sample_variation(card, seed, "default")
        assert abs(d.part_yaw) <= r.yaw and abs(d.board_height) <= r.height
        assert math.hypot(*d.part_tilt) <= r.tilt + 1e-15
        h = sample_variation(card, seed, "yaw:0.5,height:0.5")
        assert abs(h.part_yaw) <= 0.5 * r.yaw and h.part_tilt == (0.0, 0.0)
        a = sample_variation(card, seed, "all")
        assert abs(a.part_yaw) == r.yaw and abs(a.board_height) == r.height
        assert math.hypot(*a.part_tilt) == pytest.approx(r.tilt, rel=1e-12)
        assert a.shadow_light[0] == r.shadows


def test_a_card_without_conditions_has_a_clean_default_world(tmp_path: object) -> None:
    from pathlib import Path

    card = load_card("LED")
    text = card.path.read_text()
    clean = text[: text.index("[conditions]")]
    path = Path(str(tmp_path)) / "OLD.toml"
    path.write_text(clean)
    old = load_card(path)
    assert not old.conditions.any
    assert cond.DEFAULT.features(old) == frozenset()
    plant = Plant(old, sample_variation(old, 3, "default"), seed=3)
    assert plant.mjcf == build_mjcf(old)
    v = plant.variation
    assert v.part_yaw == 0.0 and v.board_height == 0.0 and v.clutter_slots == ()


def test_the_counter_generator_is_pinned() -> None:
    """Reference values of the generator both languages implement (the C host checks the
    same numbers through the FMU's noise, tests/plant/fmu/test_parity.py)."""
    key = cond.capture_key(12345, 7, 3)
    assert cond.mix64(0) == 0
    assert cond.mix64(1) == 0x5692161D100B05E5
    draws = [cond.draw64(key, k) for k in range(3)]
    np.testing.assert_array_equal(cond.draws64(key, 3), np.array(draws, dtype=np.uint64))
    assert all(0.0 <= cond.uniform(key, k) < 1.0 for k in range(100))
    # distinct streams, captures and seeds give unrelated keys
    keys = {cond.capture_key(s, c, t) for s in range(3) for c in range(3) for t in range(3)}
    assert len(keys) == 27
    u = np.array([cond.uniform(key, k) for k in range(4000)])
    assert abs(u.mean() - 0.5) < 0.02 and abs(u.var() - 1 / 12) < 0.005


def test_noise_is_the_identity_at_zero_and_deterministic() -> None:
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, size=(40, 30, 3), dtype=np.uint8)
    zero = cond.NoiseDraw(4096, 0, None)
    np.testing.assert_array_equal(cond.apply_noise(img, zero, 5, 0, 0), img)
    noisy = cond.NoiseDraw(4096, 0, cond.sigma_table(3.0, 0.0))
    a = cond.apply_noise(img, noisy, 5, 0, 0)
    np.testing.assert_array_equal(a, cond.apply_noise(img, noisy, 5, 0, 0))
    assert not np.array_equal(a, cond.apply_noise(img, noisy, 5, 1, 0))  # another capture
    mid = np.full((200, 200, 3), 128, np.uint8)
    residual = cond.apply_noise(mid, noisy, 5, 0, 0).astype(float) - 128
    assert abs(residual.mean()) < 0.05 and residual.std() == pytest.approx(3.0, rel=0.03)
    flat = cond.NoiseDraw(4096, 256, None)  # a full 3x3 binomial blur keeps a flat image
    np.testing.assert_array_equal(cond.apply_noise(mid, flat, 5, 0, 0), mid)
    bright = cond.NoiseDraw(4096 + 410, 0, None)  # +10 % gain
    assert int(cond.apply_noise(mid, bright, 5, 0, 0)[0, 0, 0]) == 141


def test_a_capture_is_a_state_rendered() -> None:
    card = load_card("LED")
    plant = Plant(card, sample_variation(card, 2, "noise,lights"), seed=2)
    a = plant.crops()
    assert plant.capture.index == 0
    np.testing.assert_array_equal(plant.crops(), a)  # the same state: the same capture
    assert plant.capture.index == 0
    plant.step(1)
    b = plant.crops()
    assert plant.capture.index == 1 and not np.array_equal(a, b)
    plant.reset()
    np.testing.assert_array_equal(plant.crops(), a)  # a reset starts counting again
    assert plant.capture.index == 0
    plant.close()


def test_noise_acts_on_the_image_before_the_crop() -> None:
    card = load_card("LED")
    clean = Plant(card, sample_variation(card, 2, "none"), seed=2)
    noisy = Plant(card, sample_variation(card, 2, "noise"), seed=2)
    a, b = clean.render(), noisy.render()
    diff = np.abs(a[0].astype(int) - b[0].astype(int))
    assert diff.max() > 0 and diff.mean() < 4
    clean.close()


def test_occluders_cover_up_to_the_card_fraction_and_never_collide() -> None:
    card = load_card("LED")
    top = card.conditions.occluders
    plant = Plant(card, sample_variation(card, 5, "all"), seed=5)
    ref = Plant(card, sample_variation(card, 5, "all,occluders:0"), seed=5)
    for plant_ in (plant, ref):
        plant_.reset(plant_.true_success_tcp + np.array([0, 0, 1e-3]))
    covered = []
    for k in range(6):
        for p in (plant, ref):
            p.set_target(p.true_success_tcp - np.array([0, 0, 1e-3 * (k % 3)]))
            p.step(100)
        plant.crops()
        covered.append(plant.occlusion)
        draw = plant.capture.draw
        assert draw is not None and all(draw.occluded)  # 'all': in every capture, every camera
        # visual only: the trajectory is that of the same plant without them, bit for bit
        np.testing.assert_array_equal(plant.data.qpos, ref.data.qpos)
    c = np.array(covered)
    assert c.min() > 0.8 * top and c.max() < 1.15 * top
    # contype = conaffinity = 0 for every occluder geom
    for g in plant._capture_ids["geoms"]:
        assert plant.model.geom_contype[g] == 0 and plant.model.geom_conaffinity[g] == 0
    plant.close()


def test_an_exposure_while_moving_keeps_its_captures_covered_fraction() -> None:
    """After an exposure while moving, ``occlusion`` is its capture's (measured where it
    began), and reading it makes no capture: the next capture draws what it would have."""
    card = load_card("LED")
    plants = [Plant(card, sample_variation(card, 5, "all"), seed=5) for _ in range(2)]
    for plant in plants:
        plant.reset(plant.true_success_tcp + np.array([0, 0, 1e-3]))
        plant.begin_exposure()
    began = plants[0].occlusion
    assert began.min() > 0  # 'all': an occluder in every camera's view
    for plant in plants:
        for _ in range(4):
            plant.set_target(plant.tcp_position + np.array([2e-4, 0, 0]))
            plant.step(4)
            plant.add_subframe()
        plant.end_exposure()
    np.testing.assert_array_equal(plants[0].occlusion, began)  # no new capture made
    for plant in plants:
        plant.step(1)
        plant.crops()
    assert plants[0].capture.index == plants[1].capture.index  # the same next capture
    np.testing.assert_array_equal(plants[0].occlusion, plants[1].occlusion)
    for plant in plants:
        plant.close()


def test_occluders_in_the_default_world_come_and_go() -> None:
    card = load_card("LED")
    plant = Plant(card, sample_variation(card, 7, "occluders"), seed=7)
    seen = []
    for _ in range(16):
        plant.step(1)
        plant.crops()
        seen.append(plant.occlusion)
    seen_a = np.array(seen)
    assert (seen_a == 0).any() and (seen_a > 0).any()
    assert seen_a.max() <= 1.3 * card.conditions.occluders
    plant.close()


def test_yaw_makes_the_outer_pins_miss() -> None:
    """The geometry decides what inserts: PH's four pins over 6 mm insert at the card's
    yaw, but not turned by 5 deg (outer pins 0.26 mm off, beyond clearance/2)."""
    card = load_card("PH")
    base = no_variation(card)
    for yaw, inserts in ((card.conditions.yaw, True), (math.radians(5.0), False)):
        v = dataclasses.replace(base, part_yaw=yaw, world=cond.parse_world("yaw"))
        plant = Plant(card, v)
        tcp = plant.true_success_tcp
        plant.reset(tcp - 1e-3 * plant.l)
        settle_at(plant, tcp + 1.2e-3 * plant.l)
        assert plant.inserted is inserts, yaw
        plant.close()


def test_the_board_height_moves_the_contact_plane() -> None:
    card = load_card("LED")
    h = card.conditions.height
    for dz in (h, -h):
        v = dataclasses.replace(no_variation(card), board_height=dz)
        plant = Plant(card, v)
        assert plant.true_hole[2] == dz
        plant.reset(np.array([0.0, 0.0, 2e-3]))
        settle_at(plant, np.array([0.0, 0.0, dz + 1e-4]))
        assert plant.insertion_depth == pytest.approx(-1e-4, abs=2e-6)
        plant.close()


def test_clutter_is_seeded_collides_and_keeps_the_hole_in_view() -> None:
    card = load_card("LED")
    parts = tuple(c.part for c in card_layout(card).components)
    a = pcb_layout(7, parts, 4, 8e-3, 14e-3, 3e-3)
    b = pcb_layout(7, parts, 4, 8e-3, 14e-3, 3e-3)
    assert a == b and len(a.components) == 4 and a.traces and a.silk
    assert card.name not in {c.part.source for c in card_layout(card).components}
    assert len(text_strokes("C12", 0, 0, 1e-3, 0)) == 4 + 2 + 5
    plant = Plant(card, sample_variation(card, 3, "clutter"), seed=3)
    m = plant.model
    present = [k for k, s in enumerate(plant.variation.clutter_slots) if s > 0]
    assert present
    layout = card_layout(card)
    for k in present:  # none of those there stands between a camera and the hole
        assert not blocks_view(card, layout.components[k], plant.variation.clutter_yaw)
    comp = layout.components[present[0]]
    hit = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"clutter{present[0]}_hit")
    assert m.geom_conaffinity[hit] == 1 and m.geom_contype[hit] == 0  # like the board's boxes
    # the part lowered onto the component stops on it, pressing
    psi = plant.variation.clutter_yaw
    x = math.cos(psi) * comp.x - math.sin(psi) * comp.y
    y = math.sin(psi) * comp.x + math.cos(psi) * comp.y
    top = comp.part.size[2]
    plant.reset(np.array([x, y, top + 2e-3]))
    plant.set_target(np.array([x, y, top - 1e-3]))
    plant.step(300)
    assert plant.force_along_l > card.robot.contact_force
    assert plant.tcp_position[2] > top - 2e-4
    plant.close()


def test_a_list_of_worlds_keeps_its_order_and_joins_conditions_with_plus() -> None:
    worlds = cond.parse_worlds("none, lights,occluders:0.5,lights+occluders:0.5,default,all")
    assert [w.name for w in worlds] == [
        "none",
        "lights",
        "occluders:0.5",
        "lights+occluders:0.5",
        "default",
        "all",
    ]
    both = worlds[3]
    assert both.strength("lights") == 1.0 and both.strength("occluders") == 0.5
    assert both.strengths == cond.parse_world("lights,occluders:0.5").strengths
    assert cond.parse_world(both.name).strengths == both.strengths  # its name parses back
    assert worlds[5].extreme and not worlds[4].extreme


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("none,none", "world 'none' is given twice"),
        ("none,bogus", "unknown condition 'bogus'"),
        ("lights:2", "must lie in [0, 1]"),
        (" ", "no world"),
        ("lights+lights", "given twice"),
    ],
)
def test_bad_lists_of_worlds_are_refused(text: str, message: str) -> None:
    with pytest.raises(ConditionsError, match=re.escape(message)):
        cond.parse_worlds(text)
