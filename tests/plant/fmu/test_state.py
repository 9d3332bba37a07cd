"""FMU state: get/set/serialize; two instances in one process stay independent."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from plant import Plant
from plant.fmu.cosim import FmuPlant
from plant.sim.variation import sample_variation
from vsdata.cards import Card


def _advance(p: Plant | FmuPlant, target: tuple[float, float, float], n: int) -> np.ndarray:
    p.set_target(np.array(target))
    out = []
    for _ in range(n):
        p.step(1)
        out.append([p.time, *p.tcp_position, p.force_along_l])
    return np.array(out)


@pytest.mark.parametrize("version", [2, 3])
def test_state_roundtrip_continues_identically(fmu2: Path, fmu3: Path, version: int) -> None:
    fmu = fmu2 if version == 2 else fmu3
    with FmuPlant(fmu, seed=4) as a:
        _advance(a, (3e-4, 1e-4, -5e-4), 120)  # in contact with the board
        state = a.get_state()
        first = _advance(a, (0.0, 0.0, -1e-3), 150)
        a.set_state(state)
        again = _advance(a, (0.0, 0.0, -1e-3), 150)
    np.testing.assert_array_equal(first, again)
    # deserialized into a fresh instance of another seed: the state carries the variation too
    with FmuPlant(fmu, seed=9) as b:
        b.set_state(state)
        moved = _advance(b, (0.0, 0.0, -1e-3), 150)
    np.testing.assert_array_equal(first, moved)


def test_corrupt_state_is_refused(fmu2: Path) -> None:
    from plant.errors import FmuError

    with FmuPlant(fmu2) as a:
        state = a.get_state()
        with pytest.raises(FmuError, match="restoring the FMU state failed"):
            a.set_state(state[:40] + state[-8:])
        _advance(a, (0.0, 0.0, 1e-3), 5)  # still usable


def test_two_instances_in_one_process_are_independent(card: Card, fmu2: Path, fmu3: Path) -> None:
    refs = {}
    for seed in (1, 2):
        plant = Plant(card, sample_variation(card, seed))
        refs[seed] = np.vstack(
            [_advance(plant, (2e-4, -1e-4, -6e-4), 200), _advance(plant, (0.0, 0.0, 5e-4), 100)]
        )
    with (
        FmuPlant(fmu2, seed=1, instance_name="a") as a,
        FmuPlant(fmu3, seed=2, instance_name="b") as b,
    ):
        got: dict[int, list[np.ndarray]] = {1: [], 2: []}
        for target, n in (((2e-4, -1e-4, -6e-4), 200), ((0.0, 0.0, 5e-4), 100)):
            a.set_target(np.array(target))
            b.set_target(np.array(target))
            for _ in range(n):  # interleaved, step by step
                a.step(1)
                b.step(1)
                got[1].append(np.array([a.time, *a.tcp_position, a.force_along_l]))
                got[2].append(np.array([b.time, *b.tcp_position, b.force_along_l]))
    for seed in (1, 2):
        np.testing.assert_array_equal(np.array(got[seed]), refs[seed])
    assert not np.array_equal(refs[1], refs[2])


# --- captures while moving: an open exposure travels with the state -------------------

_SHIFT = np.array([0.3e-3, 0.0, 0.0])
_Outputs = tuple[np.ndarray, np.ndarray]


def _outputs(p: FmuPlant) -> _Outputs:
    """Every output the continuous servo reads: time, TCP, force, mid-exposure time, crops;
    and the covered fractions the evaluation reads (the mid-exposure time last)."""
    scalars = np.array([p.time, *p.tcp_position, p.force_along_l, *p.occlusion, p.capture_time])
    return scalars, p.crops()


def _go_on(p: FmuPlant, start: np.ndarray) -> list[_Outputs]:
    """From a save: the open exposure runs out (15 steps of 4 sub-frames on the LED card),
    the target turns, a new exposure runs and finishes; the outputs before and after
    every communication step."""
    out = [_outputs(p)]
    for i in range(40):
        if i == 12:
            p.set_target(start + np.array([0.0, 0.25e-3, -0.2e-3]))
            p.begin_exposure()
        p.step(1)
        out.append(_outputs(p))
    return out


def _plain(p: FmuPlant, start: np.ndarray) -> list[_Outputs]:
    """20 steps towards a target, no exposure triggered."""
    p.set_target(start + np.array([-0.2e-3, 0.1e-3, 0.0]))
    out = [_outputs(p)]
    for _ in range(20):
        p.step(1)
        out.append(_outputs(p))
    return out


def _assert_same(a: list[_Outputs], b: list[_Outputs]) -> None:
    assert len(a) == len(b)
    for (sa, ca), (sb, cb) in zip(a, b, strict=True):
        np.testing.assert_array_equal(sa, sb)
        np.testing.assert_array_equal(ca, cb)


def _mid_exposure(p: FmuPlant, start: np.ndarray) -> None:
    """A finished exposure while moving, then a second one open: 7 of its 15 steps, 2 of
    its 4 sub-frames summed."""
    p.step(20)
    p.set_target(start + _SHIFT)
    p.begin_exposure()
    p.step(20)
    assert p.capture_time > 0
    p.begin_exposure()
    p.step(7)


@pytest.mark.parametrize("world", ["none", "all"])
def test_state_saved_mid_exposure_continues_identically(
    request: pytest.FixtureRequest, world: str
) -> None:
    """Save during an exposure, go on (it finishes, another runs), restore, go on: the
    same crops, mid-exposure times and outputs bit for bit, also in a second instance of
    another seed. Under 'all' the exposure's capture draws lights, occluders and noise."""
    fmu: Path = request.getfixturevalue("fmu3" if world == "none" else "fmu3_all")
    with FmuPlant(fmu, seed=1) as a:
        start = a.start_position
        _mid_exposure(a, start)
        state = a.get_state()
        t_first = a.capture_time
        first = _go_on(a, start)
        assert first[-1][0][-1] > first[0][0][-1] == t_first  # two exposures finished since
        assert not np.array_equal(first[0][1], first[-1][1])
        a.set_state(state)
        again = _go_on(a, start)
    _assert_same(first, again)
    with FmuPlant(fmu, seed=5) as b:  # a fresh instance that has rendered nothing yet
        b.set_state(state)
        moved = _go_on(b, start)
    _assert_same(first, moved)


def test_restoring_a_state_without_exposure_closes_the_open_one(fmu3: Path) -> None:
    """A state saved with no exposure open, restored while one is: that one is gone, the
    outputs are the saved state's (the last finished exposure's crops and time, or
    before any exposure the crops of the state itself and no capture time)."""
    with FmuPlant(fmu3, seed=1) as a:
        start = a.start_position
        a.step(10)
        before_any = a.get_state()
        ref0 = _plain(a, start)
        a.set_state(before_any)
        a.set_target(start + _SHIFT)
        a.begin_exposure()
        a.step(20)  # an exposure finished
        after_one = a.get_state()
        ref1 = _plain(a, start)
        for state, ref in ((before_any, ref0), (after_one, ref1)):
            a.set_state(state)
            a.begin_exposure()
            a.step(7)  # open
            a.set_state(state)
            _assert_same(_plain(a, start), ref)
    assert ref0[-1][0][-1] == -1.0 and ref1[-1][0][-1] > 0


@pytest.mark.parametrize("version", [2, 3])
def test_old_version_or_truncated_state_is_an_error(
    fmu2: Path, fmu3: Path, version: int, capfd: pytest.CaptureFixture[str]
) -> None:
    from plant.errors import FmuError

    with FmuPlant(fmu2 if version == 2 else fmu3, seed=1) as a:
        start = a.start_position
        if version == 3:
            _mid_exposure(a, start)  # the exposure's sums make most of the state
        state = a.get_state()
        raw, steps = state[:-8], state[-8:]
        capfd.readouterr()
        old = raw[:4] + (3).to_bytes(4, "little") + raw[8:]
        with pytest.raises(FmuError, match="restoring the FMU state failed"):
            a.set_state(old + steps)
        assert "FMU state of version 3: this FMU reads version 5 only" in capfd.readouterr().out
        # cut in the exposure's sums (FMI 3.0), in the physics (FMI 2.0), in the header
        for cut in (len(raw) - (1000 if version == 3 else 8), 60):
            with pytest.raises(FmuError, match="restoring the FMU state failed"):
                a.set_state(raw[:cut] + steps)
            assert f"FMU state truncated: {cut} bytes" in capfd.readouterr().out
        a.set_state(state)  # the instance is still usable and restores the good state
        _advance(a, (0.0, 0.0, 1e-3), 5)


@pytest.mark.parametrize("version", [2, 3])
def test_a_state_saved_under_another_mujoco_is_refused(
    fmu2: Path, fmu3: Path, version: int, capfd: pytest.CaptureFixture[str]
) -> None:
    """The state names the MuJoCo that saved it (MuJoCo's integration state is its own):
    an FMU linking another refuses it in one logged line and keeps its own state."""
    import mujoco

    from plant.errors import FmuError

    here = mujoco.mj_versionString().encode()
    with FmuPlant(fmu2 if version == 2 else fmu3, seed=1) as a:
        state = a.get_state()
        at = state.find(here + b"\0")
        assert 0 < at < 256  # in the header
        other = state[:at] + b"3.2.7".ljust(len(here), b"\0") + state[at + len(here) :]
        capfd.readouterr()
        with pytest.raises(FmuError, match="restoring the FMU state failed"):
            a.set_state(other)
        log = [line for line in capfd.readouterr().out.splitlines() if "MuJoCo" in line]
        assert len(log) == 1
        assert f"FMU state saved under MuJoCo 3.2.7: this FMU runs MuJoCo {here.decode()}" in log[0]
        a.set_state(state)
        _advance(a, (0.0, 0.0, 1e-3), 5)


def test_a_restored_state_is_its_capture_again(fmu3_all: Path) -> None:
    """Crops read at a state, then saved: after going on (new captures, other lights,
    occluders and noise) and restoring, the crops are that capture's again, and the next
    new state is the capture that would have come next."""
    with FmuPlant(fmu3_all, seed=2) as a:
        a.step(10)
        seen, covered = a.crops(), a.occlusion
        state = a.get_state()
        a.step(1)
        following = a.crops()
        a.step(1)
        a.crops()
        a.set_state(state)
        np.testing.assert_array_equal(a.occlusion, covered)  # measured again, the same
        np.testing.assert_array_equal(a.crops(), seen)
        a.step(1)
        np.testing.assert_array_equal(a.crops(), following)
    assert not np.array_equal(seen, following)
    assert (covered > 0).all()  # 'all': an occluder in every view
    with FmuPlant(fmu3_all, seed=5) as b:  # a fresh instance: the state's capture again
        b.set_state(state)
        np.testing.assert_array_equal(b.occlusion, covered)
        np.testing.assert_array_equal(b.crops(), seen)


def test_an_exposures_covered_fractions_travel_with_the_state(fmu3_all: Path) -> None:
    """Saved mid-exposure, after a finished one: the outputs are the finished exposure's
    covered fractions until the open one ends, then the open one's (measured where it
    began, so they are in the state), the same after a restore into a fresh instance."""
    with FmuPlant(fmu3_all, seed=3) as a:
        start = a.start_position
        _mid_exposure(a, start)
        finished = a.occlusion
        state = a.get_state()
        a.step(1)
        np.testing.assert_array_equal(a.occlusion, finished)  # still open
        a.step(10)
        ended = a.occlusion
    with FmuPlant(fmu3_all, seed=7) as b:
        b.set_state(state)
        np.testing.assert_array_equal(b.occlusion, finished)
        b.step(11)
        np.testing.assert_array_equal(b.occlusion, ended)
    assert (finished > 0).all() and not np.array_equal(finished, ended)
