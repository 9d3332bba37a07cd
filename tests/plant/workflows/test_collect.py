"""Self-supervised collection in simulation (``vsdata build --source sim``), through the CLI.

The builds run the real plant: MuJoCo physics for the spiral search and
rendering for the crops.  The tests that hold a build to fixed figures name the clean
world (``--conditions none``); the build's default, the card's conditions, has its own.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from plant.workflows.collect import insertion_seed, sample_offsets
from vsdata import Dataset
from vsdata.errors import SourceError
from vsdata.labels import error_from_labels

ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
VSDATA = [sys.executable, "-m", "vsdata.cli"]


def _build(out: Path, *extra: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    cmd = [*VSDATA, "build", "--source", "sim", "--out", str(out), "--quiet", *extra]
    return subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=timeout)


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Three small LED builds in the clean world: seed 1 twice and seed 2 once."""
    root = tmp_path_factory.mktemp("sim")
    paths = {"a": root / "a", "b": root / "b", "c": root / "c"}
    for key, seed in (("a", "1"), ("b", "1"), ("c", "2")):
        args = ["--card", "LED", "--insertions", "3", "--samples", "6", "--seed", seed]
        args += ["--conditions", "none"]
        proc = _build(paths[key], *args, "--json")
        assert proc.returncode == 0, proc.stderr
        assert "Traceback" not in proc.stderr
    return paths


@pytest.mark.slow
def test_a_small_collection_passes_verify(built: dict[str, Path]) -> None:
    proc = subprocess.run(
        [*VSDATA, "verify", str(built["a"]), "--quiet"], capture_output=True, text=True, env=ENV
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    dataset = Dataset.open(built["a"])
    assert len(dataset.insertion_ids) == 3
    assert dataset.num_samples() == 18
    assert dataset.info.source == "sim"
    assert dataset.info.resolution == 64 and dataset.info.n_cameras == 2
    # Split by insertion with the card's fractions: val 0.2 and test 0.1 of 3 -> 1 each.
    assert len(dataset.splits["val"]) == 1 and len(dataset.splits["test"]) == 1
    assert len(dataset.splits["train"]) == 1


@pytest.mark.slow
def test_labels_come_from_the_centred_search_and_truth_is_kept_apart(
    built: dict[str, Path],
) -> None:
    from vsdata.cards import load_card

    card = load_card("LED")
    resolution = card.collection.centring_resolution
    dataset = Dataset.open(built["a"])
    for iid in dataset.insertion_ids:
        ins = dataset.insertion(iid)
        assert ins.attempts >= 1
        search = ins.source["search"]
        assert search["success"] is True
        # Searched from the nominal hole (the labels are centred, no disc offset needed).
        assert search["hole_estimate"] == pytest.approx(dataset.info.h.tolist(), abs=1e-12)
        truth = ins.extras["true_success_tcp"]
        assert ins.extras["true_hole"].shape == (3,)
        # The search inserted at a node inside the region, generally off its centre; the
        # probes moved the label from there to the centre, to within the resolution.
        raw = np.asarray(search["success_position"])
        assert np.linalg.norm((raw - truth)[:2]) < card.clearance / 2
        assert np.linalg.norm((ins.success_tcp - truth)[:2]) < resolution
        centring = ins.source["centring"]
        assert centring["shift"] == pytest.approx((ins.success_tcp - raw).tolist(), abs=1e-12)
        assert centring["probes"] == 6 * 6 and centring["sim_seconds"] > 0
        # The region is about a clearance across (less with bent pins); the last chord
        # runs through its centre.
        spans = [minus + plus for minus, plus in centring["chords"]]
        assert max(spans) < 1.05 * card.clearance
        assert spans[-1] > 0.7 * card.clearance
        # Offsets are the measured TCP minus the label position, in the sampled ranges.
        inplane = np.linalg.norm(ins.offsets[:, :2], axis=1)
        assert inplane.max() <= card.collection.offset_radius + 2e-6
        assert ins.offsets[:, 2].min() >= -2e-6
        assert ins.offsets[:, 2].max() <= card.collection.offset_depth + 2e-6
        assert ins.crops.dtype == np.uint8 and ins.crops.shape == (6, 2, 64, 64, 3)
        assert ins.crops.std() > 5  # real pictures, not blank frames


@pytest.mark.slow
def test_without_centring_the_label_is_the_raw_success_position(tmp_path: Path) -> None:
    from vsdata.cards import load_card

    led = load_card("LED")
    text = led.path.read_text().replace(
        'centring_resolution = "0.005 mm"', 'centring_resolution = "0 mm"'
    )
    card_path = tmp_path / "RAW.toml"
    card_path.write_text(text)
    out = tmp_path / "raw"
    proc = _build(
        out, "--card", str(card_path), "--insertions", "2", "--samples", "2", "--conditions", "none"
    )
    assert proc.returncode == 0, proc.stderr
    dataset = Dataset.open(out)
    for iid in dataset.insertion_ids:
        ins = dataset.insertion(iid)
        assert "centring" not in ins.source
        search = ins.source["search"]
        assert ins.success_tcp.tolist() == search["success_position"]
        # The search was centred off the nominal hole, within the sampling disc.
        estimate = np.asarray(search["hole_estimate"])
        nominal = dataset.info.h
        assert 0 < np.linalg.norm((estimate - nominal)[:2]) <= led.collection.offset_radius


@pytest.mark.slow
def test_moving_by_the_error_from_the_labels_reaches_the_success_position(
    built: dict[str, Path],
) -> None:
    from plant.sim.physics import Plant
    from plant.sim.variation import Variation
    from plant.workflows.collect import settle_at
    from vsdata.cards import load_card

    card = load_card("LED")
    dataset = Dataset.open(built["a"])
    info = dataset.info
    ins = dataset.insertion(dataset.insertion_ids[0])
    e = error_from_labels(ins.labels, info.U, info.f, info.z, info.resolution)
    # The reconstructed correction undoes the in-plane offset ...
    np.testing.assert_allclose(e[:, :2], -ins.offsets[:, :2], atol=1e-9)
    np.testing.assert_allclose(e @ info.l, 0.0, atol=1e-12)
    # ... and on the plant it moves the TCP towards the success position.
    plant = Plant(card, Variation.from_dict(ins.source["variation"]), seed=ins.source["seed"])
    plant.reset(ins.success_tcp + np.array([0.0, 0.0, 1.5e-3]))
    for k in range(len(ins.offsets)):
        here = settle_at(plant, ins.success_tcp + ins.offsets[k])
        before = np.linalg.norm((here - ins.success_tcp)[:2])
        there = settle_at(plant, here + e[k])
        after = np.linalg.norm((there - ins.success_tcp)[:2])
        assert after < 0.02 * before + 2e-6, (k, before, after)
    plant.close()


@pytest.mark.slow
def test_collection_is_deterministic_for_a_seed(built: dict[str, Path]) -> None:
    a, b, c = (Dataset.open(built[k]) for k in "abc")
    assert a.insertion_ids == b.insertion_ids
    for iid in a.insertion_ids:
        ia, ib = a.insertion(iid), b.insertion(iid)
        np.testing.assert_array_equal(ia.crops, ib.crops)
        np.testing.assert_array_equal(ia.offsets, ib.offsets)
        np.testing.assert_array_equal(ia.labels, ib.labels)
        np.testing.assert_array_equal(ia.success_tcp, ib.success_tcp)
        assert ia.attempts == ib.attempts
    # Another seed draws other variations and other samples.
    assert c.insertion_ids != a.insertion_ids
    first_a = a.insertion(a.insertion_ids[0])
    first_c = c.insertion(c.insertion_ids[0])
    assert not np.array_equal(first_a.offsets, first_c.offsets)


@pytest.mark.slow
def test_an_interrupted_build_leaves_a_valid_dataset(tmp_path: Path) -> None:
    out = tmp_path / "big"
    cmd = [*VSDATA, "build", "--source", "sim", "--out", str(out), "--quiet"]
    cmd += ["--card", "LED", "--insertions", "200", "--samples", "4"]
    # A shell that started this run in the background may have left SIGINT ignored, and
    # Python keeps an inherited SIG_IGN: give the build the default a terminal would.
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            folder = out / "insertions"
            if folder.is_dir() and len(list(folder.iterdir())) >= 2:
                break
            time.sleep(0.2)
        else:
            pytest.fail("no insertion was written within 120 s")
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    verify = subprocess.run(
        [*VSDATA, "verify", str(out), "--quiet"], capture_output=True, text=True, env=ENV
    )
    assert verify.returncode == 0, verify.stdout + verify.stderr
    dataset = Dataset.open(out)
    assert 1 <= len(dataset.insertion_ids) < 200
    # one line: what was kept and the command that resumes the build
    (line,) = [ln for ln in stderr.splitlines() if ln.strip()]
    assert f"interrupted; kept the {len(dataset)} insertions committed to {out}" in line
    assert line.endswith(f"resume with: vsdata {shlex.join(cmd[3:])} --append"), line


@pytest.mark.slow
def test_append_continues_a_build_as_if_uninterrupted(
    tmp_path: Path, built: dict[str, Path]
) -> None:
    from plant.workflows.collect import collect
    from vsdata.cards import load_card

    card = load_card("LED")
    out = tmp_path / "grown"
    first = collect(card, out, insertions=2, samples=6, seed=1, progress=False, world="none")
    assert first["insertions"] == 2 and first["already_present"] == 0
    grown = collect(
        card, out, insertions=3, samples=6, seed=1, progress=False, append=True, world="none"
    )
    assert grown["insertions"] == 3 and grown["already_present"] == 2
    reference = Dataset.open(built["a"])  # the same card and seed, built in one go
    dataset = Dataset.open(out)
    assert dataset.insertion_ids == reference.insertion_ids
    assert _tree(out) == _tree(built["a"])  # bit for bit: every file, the manifest too
    assert dataset.verify() == []
    with pytest.raises(SourceError, match="sim data of C1"):
        collect(
            load_card("C1"), out, insertions=1, samples=1, append=True, progress=False, world="none"
        )
    with pytest.raises(SourceError, match="collected in world 'none'"):
        collect(card, out, insertions=4, samples=6, seed=1, progress=False, append=True)


def _tree(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` and its bytes."""
    return {str(p.relative_to(root)): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def _stat(root: Path) -> dict[str, tuple[int, int, int]]:
    """Every entry under ``root`` (and ``root``): inode, size and mtime, to show nothing changed."""
    entries = [root, *root.rglob("*")]
    return {
        str(p.relative_to(root)): (p.stat().st_ino, p.stat().st_size, p.stat().st_mtime_ns)
        for p in entries
    }


@pytest.mark.slow
def test_a_resume_of_another_build_is_one_line_exit_2_and_changes_nothing(
    tmp_path: Path, built: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    """``--append`` continues only the build that made the dataset: the same card file,
    seed, samples, resolution and world, and at most the insertions asked for."""
    from vsdata.cli import main

    out = tmp_path / "a"
    shutil.copytree(built["a"], out)
    changed_card = tmp_path / "LED.toml"  # the same card but for a comment: another file
    led = Path(__file__).resolve().parents[3] / "cards" / "LED.toml"
    changed_card.write_text(led.read_text() + "\n# edited\n")
    same = ["--card", "LED", "--insertions", "3", "--samples", "6", "--seed", "1"]
    same += ["--conditions", "none"]
    cases = {
        "--seed": ([*same, "--seed", "2"], "built with --seed 1, this build has --seed 2"),
        "--samples": ([*same, "--samples", "5"], "have 6 samples each, this build makes 5"),
        "--resolution": ([*same, "--resolution", "32"], "crops of 64 px, this build makes 32"),
        "--conditions": ([*same, "--conditions", "default"], "collected in world 'none'"),
        "another card": ([*same, "--card", "C1"], "sim data of LED, not sim data of C1"),
        "another cell": (
            [*same, "--eye-in-hand"],
            "collected in the fixed-camera cell, this build collects in the eye-in-hand cell",
        ),
        "an edited card": (
            [*same, "--card", str(changed_card)],
            "built from another version of card LED",
        ),
        "fewer insertions": ([*same, "--insertions", "2"], "holds 3 insertions, more than the 2"),
        "no --append": (same, "exists and is not an empty directory; refusing to overwrite"),
    }
    before = _stat(out)
    for name, (args, message) in cases.items():
        append = [] if name == "no --append" else ["--append"]
        code = main(["build", "--source", "sim", "--out", str(out), "--quiet", *args, *append])
        err = capsys.readouterr().err
        lines = [line for line in err.splitlines() if line.strip()]
        assert code == 2, (name, err)
        assert len(lines) == 1 and message in lines[0], (name, err)
        assert _stat(out) == before, name
    # the same build: nothing to add, the same bytes
    content = _tree(out)
    code = main(["build", "--source", "sim", "--out", str(out), "--quiet", *same, "--append"])
    assert code == 0, capsys.readouterr().err
    assert _tree(out) == content


@pytest.mark.slow
def test_a_build_that_gives_up_on_failed_searches_keeps_what_it_wrote(tmp_path: Path) -> None:
    """Too many failed searches end the build with exit 1 and one line; the insertions
    written stay, split and verifiable."""
    card = tmp_path / "LED.toml"
    led = (Path(__file__).resolve().parents[3] / "cards" / "LED.toml").read_text()
    # a search radius of one tolerance and grasps off by up to 0.6 mm: most searches fail
    for key, value in (("search_radius", "0.1 mm"), ("grasp_offset", "0.6 mm")):
        led, n = re.subn(rf'(?m)^{key} = "[^"]*"', f'{key} = "{value}"', led, count=1)
        assert n == 1, key
    card.write_text(led)
    out = tmp_path / "d"
    args = ["--card", str(card), "--conditions", "none", "--seed", "3", "--resolution", "24"]
    args += ["--val", "0.5", "--test", "0"]
    proc = _build(out, *args, "--insertions", "3", "--samples", "2", timeout=120)
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    (line,) = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    dataset = Dataset.open(out)
    assert 2 <= len(dataset) < 3, line  # 2 of the 6 drawn succeed (the seed's, fixed)
    assert "insertions of LED failed (spiral search failed: not found" in line
    assert f"only {len(dataset)} written; kept the {len(dataset)} insertions committed" in line
    assert dataset.verify() == []
    assert sorted(i for v in dataset.splits.values() for i in v) == dataset.insertion_ids


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--card", "NOPE"], "unknown card"),
        (["--card", "LED", "--samples", "0"], "at least 1"),
        (["--card", "LED", "--resolution", "4"], "resolution"),
        (["--card", "LED", "--val", "1.5"], "--val"),
        (["--card", "LED", "--conditions", "glare"], "unknown condition 'glare'"),
        (["--card", "LED", "--conditions", "lights:2"], "must lie in [0, 1]"),
        (["--card", "LED", "--conditions", "noise:x"], "must be a number"),
        (["--card", "LED", "--eye-in-hand", "--workers", "2"], "--eye-in-hand collects in one"),
        (["--card", "PH", "--eye-in-hand"], "card 'PH' has no [eye_in_hand] section"),
    ],
)
def test_bad_arguments_fail_with_one_line(tmp_path: Path, args: list[str], message: str) -> None:
    out = tmp_path / "d"
    proc = _build(out, *args, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert not out.exists()


def test_sampling_follows_the_paper() -> None:
    rng = np.random.default_rng(0)
    l_vec = np.array([0.0, 0.0, -1.0])
    offsets = sample_offsets(rng, 200_000, l_vec, 1e-3, 1e-3)
    inplane = offsets[:, :2]
    radius = np.linalg.norm(inplane, axis=1)
    # Magnitude uniform in [0, 1 mm] (not uniform in the disc): mean 0.5 mm, flat histogram.
    assert radius.max() <= 1e-3
    assert radius.mean() == pytest.approx(0.5e-3, rel=0.01)
    hist, _ = np.histogram(radius, bins=10, range=(0, 1e-3))
    assert hist.min() > 0.95 * hist.mean()
    # Direction uniform in the plane.
    angle = np.arctan2(inplane[:, 1], inplane[:, 0])
    hist, _ = np.histogram(angle, bins=12, range=(-np.pi, np.pi))
    assert hist.min() > 0.95 * hist.mean()
    # Along -l (up, away from the board), uniform in [0, 1 mm].
    lift = -(offsets @ l_vec)
    assert lift.min() >= 0 and lift.max() <= 1e-3
    assert lift.mean() == pytest.approx(0.5e-3, rel=0.01)


def test_insertion_seeds_are_distinct_and_stable() -> None:
    seeds = {insertion_seed(s, i) for s in range(4) for i in range(50)}
    assert len(seeds) == 200
    # Stable: pinned values of SeedSequence([seed, index], spawn_key=(0x5EED,)), the
    # first 32-bit word of its state; a change to the derivation, which would silently
    # change what `--seed 3` builds, fails here.
    assert insertion_seed(3, 7) == 2230608824
    assert insertion_seed(0, 0) == 723782352
    # The build seed and the insertion index are not interchangeable.
    assert insertion_seed(7, 3) != insertion_seed(3, 7)


@pytest.mark.slow
def test_the_default_build_collects_in_the_cards_conditions(tmp_path: Path) -> None:
    """The build's default world is the card's: the dataset says so and records, for every
    capture, the fraction of each crop an occluder covered; 'all' covers every one."""
    from plant.sim.variation import Variation
    from vsdata.cards import load_card

    card = load_card("LED")
    for world in ("default", "all"):
        out = tmp_path / world
        args = ["--card", "LED", "--insertions", "2", "--samples", "5", "--seed", "3"]
        proc = _build(out, *args, *([] if world == "default" else ["--conditions", world]))
        assert proc.returncode == 0, proc.stderr
        dataset = Dataset.open(out)
        assert dataset.info.extra["world"]["name"] == world
        assert dataset.verify() == []
        for iid in dataset.insertion_ids:
            ins = dataset.insertion(iid)
            assert ins.source["world"] == world
            v = Variation.from_dict(ins.source["variation"])
            assert v.world.name == world and v.part_yaw != 0 and v.board_height != 0
            occ = ins.extras["occlusion"]
            assert occ.dtype == np.float32 and occ.shape == (5, card.cameras.count)
            assert occ.max() <= 1.3 * card.conditions.occluders
            if world == "all":
                assert occ.min() > 0.5 * card.conditions.occluders


@pytest.mark.slow
def test_the_eye_in_hand_cell_collects_what_its_fixed_cameras_see(tmp_path: Path) -> None:
    """``--eye-in-hand`` collects in the coarse stage's cell: the same insertion, labels and
    offsets as the fixed-camera cell, but the crops lit as its eye lamps and dimming light
    them (world ``lights``), and the dataset says which cell it is."""
    args = ["--card", "LED", "--insertions", "1", "--samples", "4", "--seed", "5"]
    args += ["--conditions", "lights", "--val", "0", "--test", "0"]
    datasets = {}
    for cell, extra in (("fixed", []), ("eye", ["--eye-in-hand"])):
        proc = _build(tmp_path / cell, *args, *extra)
        assert proc.returncode == 0, proc.stderr
        datasets[cell] = Dataset.open(tmp_path / cell)
        assert datasets[cell].verify() == []
    assert datasets["fixed"].info.extra["eye_in_hand"] is False
    assert datasets["eye"].info.extra["eye_in_hand"] is True
    (iid,) = datasets["eye"].insertion_ids
    fixed, eye = datasets["fixed"].insertion(iid), datasets["eye"].insertion(iid)
    np.testing.assert_allclose(eye.offsets, fixed.offsets, atol=1e-5)
    diff = np.abs(eye.crops.astype(np.int16) - fixed.crops.astype(np.int16))
    assert diff.mean() > 1.0  # the dimming and the lamps reach the fixed cameras
