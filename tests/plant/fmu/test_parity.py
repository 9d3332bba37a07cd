"""Same seed, same commands: the FMU and the Python plant give the same trajectories, and
under the conditions of a world (plant.sim.conditions) the same crops.

Every test names its world: ``none`` (the clean world of the fixtures ``fmu2``/``fmu3``),
``all`` (every condition at the card's maximum) or ``default``."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from plant import Plant
from plant.cell.loop import spiral_insert
from plant.fmu._build import C_DIR, find_toolchain
from plant.fmu.cosim import FmuPlant, run_cosim
from plant.sim import conditions as cond
from plant.sim.variation import sample_variation
from vsdata.cards import Card

TOL = 1e-9  # metres; the runs are in fact bit-identical


def _script(success: np.ndarray) -> list[tuple[np.ndarray, int]]:
    """TCP targets (world, m): free motion, contact on the board, pressing, into the holes."""
    return [
        (np.array([0.0, 0.0, 1.5e-3]), 50),
        (np.array([3e-4, -2e-4, 2e-4]), 150),
        (np.array([3e-4, -2e-4, -8e-4]), 200),
        (success + np.array([0.0, 0.0, 2e-4]), 200),
        (success + np.array([0.0, 0.0, -1.2e-3]), 250),
    ]


def _run(
    plant: Plant | FmuPlant, script: list[tuple[np.ndarray, int]], chunk: int = 1
) -> np.ndarray:
    rows = []
    for target, steps in script:
        plant.set_target(np.array(target))
        for _ in range(steps // chunk):
            plant.step(chunk)
            rows.append(
                [
                    plant.time,
                    *plant.tcp_position,
                    plant.force_along_l,
                    plant.insertion_depth,
                    float(plant.inserted),
                ]
            )
    return np.array(rows)


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("seed", [0, 7])
def test_scripted_trajectories_match(
    card: Card, fmu2: Path, fmu3: Path, version: int, seed: int
) -> None:
    plant = Plant(card, sample_variation(card, seed, "none"))
    script = _script(plant.true_success_tcp)
    ref = _run(plant, script)
    with FmuPlant(fmu2 if version == 2 else fmu3, seed=seed) as fmu:
        got = _run(fmu, script)
    assert got.shape == ref.shape
    assert np.abs(got[:, 1:4] - ref[:, 1:4]).max() <= TOL
    assert np.abs(got[:, 0] - ref[:, 0]).max() == 0.0  # the same number of mj_step calls
    np.testing.assert_allclose(got[:, 4:6], ref[:, 4:6], rtol=0, atol=1e-9)
    assert (got[:, 6] == ref[:, 6]).all()
    assert ref[-1, 6] == 1.0 and ref[:, 4].max() > 1.0  # the script did press and insert


def test_explicit_variation_parameters_match(card: Card, fmu2: Path) -> None:
    variation = sample_variation(card, 12345, "none")  # not in the seed table: value by value
    plant = Plant(card, variation)
    script = _script(plant.true_success_tcp)
    ref = _run(plant, script, chunk=5)
    with FmuPlant(fmu2, variation=variation) as fmu:
        got = _run(fmu, script, chunk=5)
        hole = fmu.true_hole
    assert np.abs(got[:, 1:4] - ref[:, 1:4]).max() <= TOL
    np.testing.assert_array_equal(hole, Plant(card, variation).true_hole)


def test_spiral_cosimulation_matches_python_plant(card: Card, fmu2: Path) -> None:
    offset = (3e-4, 2e-4)
    result = run_cosim(fmu2, "spiral", seed=3, offset=offset)
    plant = Plant(card, sample_variation(card, 3, "none"))
    start = result.start
    plant.reset(start)
    ref = spiral_insert(plant, card, start, record=True)
    got = result.outcome
    assert got.success == ref.success and got.attempts == ref.attempts
    assert got.trajectory is not None and ref.trajectory is not None
    assert len(got.trajectory) == len(ref.trajectory)
    assert np.abs(got.trajectory.tcp - ref.trajectory.tcp).max() <= TOL
    assert np.abs(got.trajectory.target - ref.trajectory.target).max() <= TOL
    assert got.time.total == pytest.approx(ref.time.total, abs=1e-12)
    np.testing.assert_array_equal(result.true_hole_offset, plant.true_hole)


def test_step_size_not_a_multiple_of_the_timestep(card: Card, fmu2: Path) -> None:
    """Rule: after a communication step ending at t the FMU has taken round(t / dt) steps."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(fmu2))
    d = extract(str(fmu2))
    f = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier="pegvs_plant")
    f.instantiate()
    f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    f.exitInitializationMode()
    f.setReal([1, 2, 3], [2e-4, 0.0, 5e-4])
    plant = Plant(card, sample_variation(card, 0, "none"))
    plant.set_target(np.array([2e-4, 0.0, 5e-4]))
    dt = plant.timestep
    h = 2.6e-3  # 2.6 timesteps
    t = 0.0
    done = 0
    for _ in range(40):
        f.doStep(t, h)
        t += h
        want = round(t / dt)
        plant.step(want - done)
        done = want
        (steps,) = f.getInteger([21])
        assert steps == done
        got = np.array(f.getReal([11, 12, 13, 20]))
        assert abs(got[3] - t) <= dt / 2 + 1e-12  # never more than half a step apart
        np.testing.assert_array_equal(got[:3], plant.tcp_position)
    f.terminate()
    f.freeInstance()


# --- under conditions -------------------------------------------------------------------


@pytest.mark.parametrize("world", ["all", "default"])
def test_trajectories_match_under_conditions(
    card: Card, fmu2_all: Path, fmu3_default: Path, world: str
) -> None:
    """The part's yaw and tilt, the board's height, the clutter: the same physics."""
    fmu_path = fmu2_all if world == "all" else fmu3_default
    for seed in (1, 6):
        variation = sample_variation(card, seed, world)
        assert variation.part_yaw != 0 and variation.board_height != 0
        plant = Plant(card, variation, seed=seed)
        script = _script(plant.true_success_tcp)
        ref = _run(plant, script)
        with FmuPlant(fmu_path, seed=seed) as fmu:
            got = _run(fmu, script)
            hole = fmu.true_hole
        assert np.abs(got[:, 1:4] - ref[:, 1:4]).max() <= TOL
        assert (got[:, 6] == ref[:, 6]).all() and ref[-1, 6] == 1.0
        np.testing.assert_array_equal(hole, plant.true_hole)  # the board's height included


def _crops_match(plant: Plant, fmu: FmuPlant) -> list[float]:
    """Crops of both at a few poses (one capture each); the shares of differing pixels."""
    shares = []
    for k, (target, n) in enumerate(
        [((0.0, 0.0, 1.5e-3), 1), ((4e-4, -3e-4, 6e-4), 120), ((2e-4, 1e-4, 2e-4), 150)]
    ):
        plant.set_target(np.array(target))
        fmu.set_target(np.array(target))
        plant.step(n)
        fmu.step(n)
        ref, got = plant.crops(), fmu.crops()
        assert plant.capture.index == k
        diff = np.abs(got.astype(int) - ref.astype(int))
        # the renders of two GL contexts differ in a few pixels by a grey level (the clean
        # world's test_crops allows 2 on 1 %); everything drawn after them is exact
        assert diff.max() <= 2, f"max abs pixel difference {diff.max()} at capture {k}"
        shares.append(float((diff > 0).mean()))
    return shares


@pytest.mark.parametrize("seed", [2, 5])
def test_crops_match_under_every_condition(card: Card, fmu3_all: Path, seed: int) -> None:
    """World 'all': local lights, the shadow light, noise, an occluder in every view,
    clutter, yaw, tilt and height, drawn per capture from (seed, capture) in both glues."""
    variation = sample_variation(card, seed, "all")
    plant = Plant(card, variation, seed=seed)
    assert plant.features == {"lights", "shadows", "occluders", "clutter"}
    with FmuPlant(fmu3_all, seed=seed) as fmu:
        shares = _crops_match(plant, fmu)
    assert max(shares) < 0.01
    plant.close()


def test_explicit_condition_parameters_match(card: Card, fmu3_all: Path) -> None:
    """A variation not in the seed table, set parameter by parameter (seed = -1), with a
    lower per-capture strength than the FMU's world: the master may set conditions.*."""
    world = cond.parse_world("all,lights:0.5,occluders:0.4,noise:0.7")
    variation = sample_variation(card, 4242, world)
    plant = Plant(card, variation, seed=4242)
    with FmuPlant(fmu3_all, variation=variation) as fmu:
        shares = _crops_match(plant, fmu)
        got = _run(fmu, _script(plant.true_success_tcp)[:2], chunk=10)
    ref = _run(plant, _script(plant.true_success_tcp)[:2], chunk=10)
    assert np.abs(got[:, 1:4] - ref[:, 1:4]).max() <= TOL
    assert max(shares) < 0.01
    plant.close()


@pytest.fixture(scope="module")
def noise_host(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """tests/plant/fmu/noise_host.c: the FMU core's pv_noise on an image from stdin."""
    tc = find_toolchain()
    out = tmp_path_factory.mktemp("noise") / "noise_host"
    here = Path(__file__).resolve().parent
    subprocess.run(
        [
            tc.compiler,
            "-std=gnu11",
            "-O2",
            "-ffp-contract=off",
            "-Wall",
            "-Wextra",
            "-Werror",
            f"-I{C_DIR}",
            f"-I{tc.mujoco_include}",
            str(here / "noise_host.c"),
            str(C_DIR / "pegvs_conditions.c"),
            str(tc.mujoco_library),
            f"-Wl,-rpath,{tc.mujoco_library.parent}",
            "-lm",
            "-o",
            str(out),
        ],
        check=True,
        capture_output=True,
        text=True,
    )
    return out


@pytest.mark.parametrize("world", ["noise", "all", "noise:0.3", "default"])
def test_image_noise_is_the_c_cores_bit_for_bit(card: Card, noise_host: Path, world: str) -> None:
    """apply_noise (numpy) and pv_noise (C) on the same images: equal bytes, on images
    with saturated and dark bands; the noise does change most pixels."""
    rng = np.random.default_rng(abs(hash(world)) % 2**32)
    n = card.conditions.noise
    w = cond.parse_world(world)
    for cam in (0, 1):
        img = rng.integers(0, 256, size=(48, 64, 3), dtype=np.uint8)
        img[:10] = 254
        img[10:16] = 2
        seed, capture = int(rng.integers(2**32)), int(rng.integers(1000))
        draw = cond.draw_capture(card, w, seed, capture, (), frozenset())
        ref = cond.apply_noise(img, draw.noise[cam], seed, capture, cam)
        head = (
            f"64 48 {n.read!r} {n.shot!r} {n.gain!r} {n.defocus!r} {w.strength('noise')!r}"
            f" {int(w.extreme)} {seed} {capture} {cam}\n"
        )
        res = subprocess.run(
            [str(noise_host)], input=head.encode() + img.tobytes(), capture_output=True
        )
        assert res.returncode == 0, res.stderr
        got = np.frombuffer(res.stdout, np.uint8).reshape(img.shape)
        np.testing.assert_array_equal(got, ref)
        assert (ref != img).mean() > 0.5


# --- the covered fractions of occluders --------------------------------------------------


@pytest.mark.parametrize("world", ["all", "default"])
def test_covered_fractions_match_under_occluders(
    card: Card, fmu3_all: Path, fmu3_default: Path, world: str
) -> None:
    """Plant.occlusion and the FMU's camera.camJ.covered at each capture of a few poses:
    equal bit for bit (both count the occluders' pixels of a segmentation render, whose
    flat ID colours the two GL contexts draw alike, then crop that mask with the same
    warp).  Read before the crops at some captures and after them at others: either read
    makes the state a capture, the same one."""
    fmu_path = fmu3_all if world == "all" else fmu3_default
    covered, zeros = [], 0
    for seed in (2, 5):
        plant = Plant(card, sample_variation(card, seed, world), seed=seed)
        assert "occluders" in plant.features
        with FmuPlant(fmu_path, seed=seed) as fmu:
            for k, (target, n) in enumerate(
                [
                    ((0.0, 0.0, 1.5e-3), 1),
                    ((4e-4, -3e-4, 6e-4), 120),
                    ((2e-4, 1e-4, 2e-4), 150),
                    ((0.0, 0.0, 1.0e-3), 30),
                    ((1e-4, 0.0, 1.0e-3), 30),
                ]
            ):
                plant.set_target(np.array(target))
                fmu.set_target(np.array(target))
                plant.step(n)
                fmu.step(n)
                if k % 2:
                    ref, got = plant.occlusion, fmu.occlusion
                    plant.crops(), fmu.crops()
                else:
                    ref_crops, got_crops = plant.crops(), fmu.crops()
                    ref, got = plant.occlusion, fmu.occlusion
                    assert np.abs(got_crops.astype(int) - ref_crops.astype(int)).max() <= 2
                assert plant.capture.index == k
                assert got.dtype == ref.dtype == np.float32
                np.testing.assert_array_equal(got, ref)
                np.testing.assert_array_equal(fmu.occlusion, got)  # a re-read: no new capture
                draw = plant.capture.draw
                assert draw is not None
                assert [bool(v > 0) for v in ref] == list(draw.occluded)
                covered += [float(v) for v in ref]
                zeros += int((ref == 0).sum())
        plant.close()
    assert max(covered) > 0.05
    if world == "all":
        assert zeros == 0  # an occluder in every view at every capture
    else:
        assert zeros > 0  # within the card's ranges some views are clear


def test_covered_fractions_of_a_moving_exposure_match(card: Card, fmu3_all: Path) -> None:
    """An exposure while moving is one capture: the FMU's covered fractions after it are
    those of its capture where it began, Plant.occlusion read right after
    Plant.begin_exposure (before the state moves on); while the next exposure is open they
    stay the finished one's, and the captures after the exposures stay in step."""
    from plant.cell.loop import _Exposure

    seed = 3
    ref = Plant(card, sample_variation(card, seed, "all"), seed=seed)
    start = ref.start_position + np.array([0.0, 0.0, -1.0e-3])
    ref.reset(start)
    n = round(card.robot.exposure_time / ref.timestep)
    with FmuPlant(fmu3_all, seed=seed, start=start) as fmu:
        per_plant = []
        for plant in (ref, fmu):
            plant.step(20)
            seen = []
            for shift in (0.3e-3, -0.2e-3):
                plant.set_target(start + np.array([shift, 0.0, 0.0]))
                exposure = _Exposure(plant, n, card.cameras.subframes)
                if plant is ref:
                    seen.append(ref.occlusion)  # its capture, the state it began at
                    exposure.run(n + 5)
                else:
                    before = fmu.occlusion if seen else None
                    exposure.run(3)  # open
                    if before is not None:
                        np.testing.assert_array_equal(fmu.occlusion, before)
                    exposure.run(n + 2)
                    seen.append(fmu.occlusion)
                assert exposure.done
                exposure.finish()
            per_plant.append(seen)
        got_tail = fmu.capture_time
    assert got_tail > 0
    for a, b in zip(*per_plant, strict=True):
        assert b.dtype == np.float32
        np.testing.assert_array_equal(b, a)
        assert (a > 0).all()
    ref.close()
