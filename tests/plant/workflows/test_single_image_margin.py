"""``vsdata build --source single-image --margin M``: views warped from a render of ``r0``
wider than ``I0`` show board where a view reaches beyond ``I0`` — no black border — and
match the plant's own renders there; the default build is the build of before."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from plant.errors import ModelBuildError
from plant.sim.eye_in_hand import EyeRenderer, reference_tcp, render_wide
from vsdata._pose_store import PoseDataset
from vsdata.cards import load_card
from vsdata.cli import main
from vsdata.pose import pose_from_vector
from vsdata.single_image import ViewSynth

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def eye() -> EyeRenderer:
    renderer = EyeRenderer(load_card("LED"))
    yield renderer
    renderer.close()


def test_wide_render_keeps_the_focal_length(eye: EyeRenderer) -> None:
    image, K = render_wide(eye.card, 2.0)
    ref = eye.render(reference_tcp(eye.card))
    assert image.shape == (768, 768, 3)
    assert K[0, 0] == pytest.approx(ref.camera.K[0, 0], rel=1e-9)
    # its middle is I0
    middle = image[192:576, 192:576].astype(float)
    assert np.abs(middle - ref.image).mean() < 1.0
    with pytest.raises(ModelBuildError, match=r"margin must be in \[1, 3\]"):
        render_wide(eye.card, 0.5)


@pytest.mark.parametrize(
    "vector",
    [[0.02, -0.015, 0.02, 0.0, 0.0, 0.6], [-0.025, 0.01, -0.015, 0.0, 0.0, -0.4]],
)
def test_wide_views_show_board_beyond_i0_as_the_plant_does(eye: EyeRenderer, vector: list) -> None:
    ref = eye.render(reference_tcp(eye.card))
    T = pose_from_vector(vector)
    plain = ViewSynth(ref.image, ref.camera.K, ref.n, ref.d, 128).view(T)
    wide = ViewSynth(ref.image, ref.camera.K, ref.n, ref.d, 128, render_wide(eye.card, 2.0))
    view = wide.view(T)
    black = plain.sum(axis=-1) == 0
    assert black.mean() > 0.05  # the plain view's border
    rendered = cv2.resize(eye.render_at(T), (128, 128), interpolation=cv2.INTER_AREA)
    # black only where the plant's camera sees beyond the scene too
    assert (view.sum(axis=-1) == 0).mean() <= (rendered.sum(axis=-1) == 0).mean() + 0.002
    err = np.abs(view.astype(float) - rendered)
    assert err.mean() < 2.5 and err[black].mean() < 2.5, (err.mean(), err[black].mean())


def _build(out: Path, *extra: str) -> int:
    return main(["build", "--source", "single-image", "--card", "LED", "--out", str(out),
                 "--quiet", "--views", "22", *extra])  # fmt: skip


def test_build_with_a_margin_and_without(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _build(tmp_path / "plain") == 0
    assert _build(tmp_path / "one", "--margin", "1") == 0
    assert _build(tmp_path / "wide", "--margin", "2") == 0
    plain, one = (json.loads((tmp_path / k / "info.json").read_text()) for k in ("plain", "one"))
    assert plain == one and "margin" not in plain["extra"]
    a, b = PoseDataset.open(tmp_path / "plain"), PoseDataset.open(tmp_path / "one")
    assert np.array_equal(a.images(range(22)), b.images(range(22)))
    wide = PoseDataset.open(tmp_path / "wide")
    assert wide.info.extra["margin"] == 2.0
    assert np.array_equal(wide.labels, a.labels)
    black_wide = (wide.images(range(22)).sum(axis=-1) == 0).mean()
    black_plain = (a.images(range(22)).sum(axis=-1) == 0).mean()  # beyond I0
    # what stays black is beyond the scene (the 6-DOF draw tilts past the board), as in the plant
    assert black_plain > 0.1 and black_wide < 0.25 * black_plain, (black_wide, black_plain)
    assert main(["verify", str(tmp_path / "wide")]) == 0
    capsys.readouterr()
    for extra, message in (
        (["--margin", "0.5"], "--margin must be in [1, 3], got 0.5"),
        (["--margin", str(math.inf)], "--margin must be in [1, 3]"),
    ):
        assert _build(tmp_path / "bad", *extra) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1
        assert not (tmp_path / "bad").exists()
    png = tmp_path / "I0.png"
    cv2.imwrite(str(png), np.zeros((384, 384, 3), np.uint8))
    assert _build(tmp_path / "bad", "--reference", str(png), "--margin", "2") == 2
    assert "not with --reference" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()
