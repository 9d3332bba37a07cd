"""Image perturbations (vsdata.perturb): seeded, geometry-preserving, their strengths honoured,
the spec and photo folder checked; the card's [training.perturb]; ``vsdata montage --perturb``."""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.vsdata._fixtures import assert_clean_error, run_cli, tree, write_dataset
from vsdata import CardError, load_card
from vsdata.errors import PerturbError
from vsdata.perturb import (
    KINDS,
    ORDER,
    PHOTO_SETS,
    Perturber,
    PerturbSettings,
    format_perturb,
    glow_field,
    load_photos,
    parse_chain,
    parse_perturb,
)

REPO = Path(__file__).resolve().parents[2]


def _scene(n: int = 6, r: int = 64, seed: int = 0) -> np.ndarray:
    """Crops with a bright off-centre disc on a textured mid-grey board (a hole-like feature)."""
    rng = np.random.default_rng(seed)
    crops = rng.integers(90, 130, (n, r, r, 3)).astype(np.uint8)
    for k in range(n):
        cv2.circle(crops[k], (r // 2 + 5, r // 2 - 3), r // 8, (230, 210, 60), -1)
    return crops


@pytest.fixture(scope="module")
def eval_photos():  # type: ignore[no-untyped-def]
    return load_photos("eval")


@pytest.mark.parametrize("spec", [*ORDER, "glow+patch:0.1+noise:5"])
def test_deterministic_by_seed_and_input_untouched(spec: str, eval_photos: object) -> None:
    crops = _scene()
    before = crops.copy()
    chain = parse_chain(spec)
    a = chain.apply(crops, np.random.default_rng(7), eval_photos)  # type: ignore[arg-type]
    b = chain.apply(crops, np.random.default_rng(7), eval_photos)  # type: ignore[arg-type]
    c = chain.apply(crops, np.random.default_rng(8), eval_photos)  # type: ignore[arg-type]
    assert np.array_equal(crops, before)
    assert a.images.dtype == np.uint8 and a.images.shape == crops.shape
    assert np.array_equal(a.images, b.images) and np.array_equal(a.covered, b.covered)
    assert np.abs(a.images.astype(int) - crops).mean() > 1.0  # it does something
    if spec != "blur":  # blur draws nothing: the same for every seed
        assert not np.array_equal(a.images, c.images)


@pytest.mark.parametrize("spec", ["intensity", "glow", "blur:2", "noise:5"])
def test_geometry_is_preserved(spec: str) -> None:
    """The feature stays where it was: the clean crop's centre matches the perturbed crop at
    zero shift (normalised cross-correlation peak), so every label stays right."""
    crops = _scene(n=8)
    out = parse_chain(spec).apply(crops, np.random.default_rng(3)).images
    r, half = crops.shape[1], crops.shape[1] // 4
    for clean, pert in zip(crops, out, strict=True):
        template = clean[r // 2 - half : r // 2 + half, r // 2 - half : r // 2 + half]
        score = cv2.matchTemplate(pert, template, cv2.TM_CCOEFF_NORMED)
        assert np.unravel_index(np.argmax(score), score.shape) == (r // 2 - half, r // 2 - half)


def test_every_perturbation_keeps_batch_shape_and_leading_axes() -> None:
    crops = _scene(n=6).reshape(3, 2, 64, 64, 3)  # [samples, cameras, r, r, 3]
    result = parse_chain("glow+patch:0.2+noise:5").apply(crops, np.random.default_rng(0))
    assert result.images.shape == crops.shape and result.covered.shape == (3, 2)


@pytest.mark.parametrize("r", [32, 64, 128])
@pytest.mark.parametrize("fraction", [0.05, 0.1, 0.3, 0.5])
def test_patch_covers_its_strength(r: int, fraction: float, eval_photos: object) -> None:
    magenta = np.zeros((40, r, r, 3), np.uint8)
    magenta[..., 0], magenta[..., 2] = 255, 255
    result = parse_chain(f"patch:{fraction}").apply(
        magenta,
        np.random.default_rng(1),
        eval_photos,  # type: ignore[arg-type]
    )
    # the pixels that changed, counted independently of what the patch reports
    changed = np.any(result.images != magenta, axis=-1).mean(axis=(1, 2))
    tolerance = 0.1 * fraction + 2.0 / (r * r)
    assert np.all(np.abs(result.covered - fraction) <= tolerance), result.covered
    assert np.all(changed <= result.covered + 1e-12)
    assert np.all(changed >= 0.97 * result.covered)  # a segment pixel may be magenta-ish
    assert abs(result.covered.mean() - fraction) <= 0.02 * fraction


@pytest.mark.parametrize("r", [32, 64, 128])
@pytest.mark.parametrize("fraction", [0.05, 0.1, 0.25])
def test_bars_are_thin_straight_occluders_covering_their_strength(r: int, fraction: float) -> None:
    from scipy import ndimage

    magenta = np.zeros((60, r, r, 3), np.uint8)
    magenta[..., 0], magenta[..., 2] = 255, 255
    result = parse_chain(f"bars:{fraction}").apply(magenta, np.random.default_rng(2))
    changed = np.any(result.images != magenta, axis=-1)
    # what it reports is what it painted: the antialiased edge pixels count in part
    assert np.all(changed.mean(axis=(1, 2)) >= result.covered - 1e-9)
    # the fraction: the median crop at the strength; a bar near a side leaves the crop
    assert abs(float(np.median(result.covered)) - fraction) <= 0.1 * fraction + 2.0 / r
    assert np.all(result.covered <= 1.1 * fraction + 2.0 / r)
    # thin and straight: every painted piece is long for its width (one or two per crop)
    for mask in changed:
        labels, count = ndimage.label(mask)
        assert 1 <= count <= 2
        for k in range(1, count + 1):
            yx = np.argwhere(labels == k).astype(float)
            if len(yx) >= 4 * r * 0.4:  # a piece not cut short by a side of the crop
                spread = np.sort(np.linalg.eigvalsh(np.cov(yx.T)))
                assert spread[1] >= 2.0 * spread[0], spread


def test_occluders_report_their_union() -> None:
    flat = np.full((40, 64, 64, 3), 128, np.uint8)
    rng = np.random.default_rng
    both = parse_chain("patch:0.1+bars:0.1").apply(flat, rng(4), load_photos("eval")).covered
    assert np.all(both <= 0.2 + 0.02) and np.all(both >= 0.1 - 0.02)
    # a union never exceeds the pixels painted (a sum would where the two overlap)
    magenta = np.zeros_like(flat)
    magenta[..., 0], magenta[..., 2] = 255, 255
    result = parse_chain("patch:0.1+bars:0.1").apply(magenta, rng(4), load_photos("eval"))
    painted = np.any(result.images != magenta, axis=-1).mean(axis=(1, 2))
    assert np.all(result.covered <= painted + 1e-9)
    assert np.all(parse_chain("glow+noise").apply(flat, rng(4)).covered == 0)


def test_noise_blur_intensity_and_glow_follow_their_definitions() -> None:
    grey = np.full((16, 64, 64, 3), 128, np.uint8)
    noisy = parse_chain("noise:8").apply(grey, np.random.default_rng(0)).images
    noise = noisy.astype(float) - 128
    assert abs(float(np.std(noise)) - 8.0) < 0.2
    pairs = np.corrcoef(noise.reshape(len(noise), -1))[np.triu_indices(len(noise), 1)]
    assert np.abs(pairs).max() < 0.05  # every crop its own noise
    scene = _scene(n=2)
    blurred = parse_chain("blur:2").apply(scene, np.random.default_rng(0)).images
    direct = cv2.GaussianBlur(scene[0].astype(np.float32), (0, 0), 2.0)
    assert np.abs(blurred[0].astype(float) - np.rint(direct)).max() <= 1
    # intensity: per crop an exact affine map of the pixel values, within the strength
    ramp = np.tile(np.linspace(40, 200, 64).astype(np.uint8)[None, :, None], (64, 1, 3))
    ramp = np.repeat(ramp[None], 8, axis=0)
    lit = parse_chain("intensity:30").apply(ramp, np.random.default_rng(0)).images
    for k in range(len(ramp)):
        x, y = ramp[k].ravel().astype(float), lit[k].ravel().astype(float)
        g, b = np.polyfit(x, y, 1)
        assert np.abs(g * x + b - y).max() <= 1.0  # rounding to grey levels
        assert abs(g - 1) <= 30 / 128 + 1e-9 and abs(b) <= 30 + 1e-6
    # glow: the image times the light field (Eq. 10-11 with an ambient term)
    flat = np.full((4, 64, 64, 3), 100, np.uint8)
    glowing = parse_chain("glow:1.5").apply(flat, np.random.default_rng(5)).images
    field = glow_field(4, 64, 1.5, np.random.default_rng(5))
    assert np.abs(glowing[..., 0].astype(float) - np.clip(np.rint(100 * field), 0, 255)).max() <= 1
    assert field.min() >= 1 - 1.5 / 2 - 1e-6 and field.max() > 1.3


def test_spec_grammar_defaults_order_and_round_trip() -> None:
    chains = parse_perturb("noise:5+glow, patch , blur:2,intensity:10+noise")
    assert [str(c) for c in chains] == [
        "glow:1+noise:5",
        "patch:0.1",
        "blur:2",
        "intensity:10+noise:5",
    ]
    assert parse_perturb(format_perturb(chains)) == chains
    assert parse_perturb(["glow", "patch:0.2"]) == parse_perturb("glow,patch:0.2")
    for name in ORDER:
        assert parse_chain(name).steps[0].strength == KINDS[name].default


@pytest.mark.parametrize(
    "spec,needle",
    [
        (
            "glare",
            "unknown perturbation 'glare' (known: intensity, glow, patch, bars, blur, noise)",
        ),
        ("noise:100", "'noise': strength must lie in (0, 64] grey levels, got 100.0"),
        ("patch:0.8", "'patch': strength must lie in (0, 0.5]"),
        ("bars:0.3", "'bars': strength must lie in (0, 0.25] (covered fraction of the crop)"),
        ("blur:0", "'blur': strength must lie in (0, 8] px"),
        ("glow:-1", "strength must lie in (0, 4]"),
        ("noise:nan", "strength must lie in (0, 64]"),
        ("noise:lots", "strength must be a number, got 'lots'"),
        ("glow+glow", "'glow' named twice"),
        ("glow,,noise", "an empty perturbation"),
        ("", "an empty perturbation spec"),
    ],
)
def test_bad_specs_raise_one_specific_error(spec: str, needle: str) -> None:
    with pytest.raises(PerturbError) as info:
        parse_perturb(spec)
    assert needle in str(info.value)


def test_photo_sets_are_offline_disjoint_and_segmented() -> None:
    assert set(PHOTO_SETS) == {"train", "eval"}
    assert not set(PHOTO_SETS["train"]) & set(PHOTO_SETS["eval"])
    for name in PHOTO_SETS:
        photos = load_photos(name)
        assert photos.names == PHOTO_SETS[name]  # every photograph loads (no download)
        assert all(len(s) >= 20 for s in photos.segments)
        assert load_photos(name) is photos  # segmented once, cached


def test_photo_folder(tmp_path: Path) -> None:
    folder = tmp_path / "mine"
    folder.mkdir()
    rng = np.random.default_rng(0)
    image = cv2.GaussianBlur(rng.integers(0, 256, (120, 160, 3), dtype=np.uint8), (0, 0), 4)
    cv2.imwrite(str(folder / "a.png"), image)
    cv2.imwrite(str(folder / "b.jpg"), image[::-1])
    (folder / "broken.png").write_bytes(b"not a png")
    (folder / "notes.txt").write_text("ignored")
    photos = load_photos(folder)
    assert photos.names == ("a.png", "b.jpg")
    out = parse_chain("patch:0.2").apply(_scene(), np.random.default_rng(0), photos)
    assert np.all(np.abs(out.covered - 0.2) <= 0.02)
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "broken.png").write_bytes(b"not a png")
    with pytest.raises(PerturbError, match=r"no readable image"):
        load_photos(empty)
    with pytest.raises(PerturbError, match=r"no such directory"):
        load_photos(tmp_path / "missing")
    with pytest.raises(PerturbError, match=r"no readable image"):
        Perturber(PerturbSettings.parse("patch", photos=str(empty)))  # fails when made


def test_perturber_share_and_seed() -> None:
    crops = _scene(n=400, r=32)
    perturber = Perturber(PerturbSettings.parse("noise:10", share=0.3))
    out = perturber(crops, np.random.default_rng(0))
    assert np.array_equal(out, perturber(crops, np.random.default_rng(0)))
    touched = np.any(out != crops, axis=(1, 2, 3)).mean()
    assert 0.22 < touched < 0.38
    both = Perturber(PerturbSettings.parse("glow,patch:0.1", share=1.0))
    assert np.all(np.any(both(crops, np.random.default_rng(1)) != crops, axis=(1, 2, 3)))
    assert both.describe()["photographs"]["set"] == "train"
    with pytest.raises(PerturbError, match=r"share must lie in \(0, 1\]"):
        PerturbSettings.parse("glow", share=0)


LED = (REPO / "cards" / "LED.toml").read_text()


def _card(tmp_path: Path, section: str) -> Path:
    text = re.sub(r"(\[training\.augment\])", section + r"\n\1", LED, count=1)
    path = tmp_path / "X.toml"
    path.write_text(text)
    return path


def test_card_training_perturb_section(tmp_path: Path) -> None:
    assert load_card("LED").training.perturb is None  # absent: none (cards keep loading)
    card = load_card(_card(tmp_path, '[training.perturb]\nspec = "patch:0.1+glow,noise:5"\n'))
    assert card.training.perturb is not None
    assert card.training.perturb.spec == "glow:1+patch:0.1,noise:5"
    assert card.training.perturb.share == 0.5 and card.training.perturb.photos == "train"
    full = '[training.perturb]\nspec = "glow"\nshare = 0.25\nphotos = "eval"\n'
    assert load_card(_card(tmp_path, full)).training.perturb == PerturbSettings.parse(
        "glow", 0.25, "eval"
    )


@pytest.mark.parametrize(
    "section,field,needle",
    [
        ('spec = "glare"', "training.perturb.spec", "unknown perturbation 'glare'"),
        ('spec = "noise:99"', "training.perturb.spec", "strength must lie in (0, 64]"),
        ('spec = "glow"\nshare = 1.5', "training.perturb.share", "must lie in [0.0, 1.0]"),
        ('spec = "glow"\nshare = 0', "training.perturb.share", "share must lie in (0, 1]"),
        ('spec = "glow"\nlights = 3', "training.perturb.lights", "unknown key"),
        ("share = 0.5", "training.perturb.spec", "missing"),
        ("spec = 3", "training.perturb.spec", "expected a non-empty string"),
    ],
)
def test_card_training_perturb_errors(
    tmp_path: Path, section: str, field: str, needle: str
) -> None:
    with pytest.raises(CardError) as info:
        load_card(_card(tmp_path, "[training.perturb]\n" + section + "\n"))
    assert info.value.field == field and needle in str(info.value), str(info.value)


@pytest.fixture
def root(tmp_path: Path) -> Path:
    return write_dataset(tmp_path / "ds", insertions=3, samples=5, r=32)


def test_montage_perturb(tmp_path: Path, root: Path) -> None:
    out = tmp_path / "fig3.png"
    args = ["montage", root, "--out", out, "--samples", "3", "--tile", "64"]
    proc = run_cli(*args, "--perturb", "glow,patch:0.2", "--perturb", "glow+patch+noise", "--json")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["perturbations"] == ["glow:1", "patch:0.2", "glow:1+patch:0.1+noise:5"]
    assert result["photos"]["set"] == "train"
    image = cv2.imread(str(out))
    assert image.shape == (60 + 3 * 64, 4 * 128 + 3 * 6, 3)  # 4 groups of 2 cameras
    assert all(abs(row[1] - 0.2) <= 0.02 and abs(row[2] - 0.1) <= 0.01 for row in result["covered"])
    again = tmp_path / "again.png"
    run_cli("montage", root, "--out", again, "--samples", "3", "--tile", "64",
            "--perturb", "glow,patch:0.2", "--perturb", "glow+patch+noise")  # fmt: skip
    assert again.read_bytes() == out.read_bytes()  # seeded: the same picture


def test_montage_perturb_bad_input_writes_nothing(tmp_path: Path, root: Path) -> None:
    empty = tmp_path / "photos"
    empty.mkdir()
    (empty / "x.jpg").write_bytes(b"\xff\xd8 truncated")
    before = tree(tmp_path)
    out = tmp_path / "x.png"
    for extra, needle in [
        (["--perturb", "glare"], "unknown perturbation 'glare'"),
        (["--perturb", "patch:0.9"], "strength must lie in (0, 0.5]"),
        (["--perturb", "patch", "--photos", str(empty)], "no readable image"),
    ]:
        assert_clean_error(run_cli("montage", root, "--out", out, *extra), needle)
    assert tree(tmp_path) == before
