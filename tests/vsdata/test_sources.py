"""The source registry and the pngdir source, through the API and ``vsdata build``."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.vsdata._fixtures import assert_clean_error, run_cli, tree, write_dataset
from vsdata import Dataset
from vsdata.errors import SourceError
from vsdata.sources import SourceEntry, load_source, registered_sources
from vsdata.sources.pngdir import export_pngdir


@pytest.fixture
def pngdir(tmp_path: Path) -> Path:
    """A pngdir folder exported from a real dataset (3 insertions x 4 samples x 2 cameras)."""
    original = write_dataset(tmp_path / "original", insertions=3, samples=4)
    export_pngdir(Dataset.open(original), tmp_path / "png")
    return tmp_path / "png"


def test_registry_lists_without_importing() -> None:
    sources = registered_sources()
    assert "pngdir" in sources
    assert sources["pngdir"].target == "vsdata.sources.pngdir:PngDirSource"
    assert load_source("pngdir").name == "pngdir"


def test_broken_source_fails_only_when_selected() -> None:
    broken = SourceEntry("broken", "no_such_module_for_pegvs:Source")
    with pytest.raises(
        SourceError, match=r"source 'broken' \(no_such_module_for_pegvs:Source\) cannot"
    ):
        broken.load()
    with pytest.raises(SourceError, match=r"unknown source .nope. \(available: .*pngdir"):
        load_source("nope")


def test_build_help_lists_sources() -> None:
    proc = run_cli("build", "--help")
    assert proc.returncode == 0 and "Traceback" not in proc.stderr
    text = proc.stdout
    for name in registered_sources():
        assert f"  {name} " in text
    assert "a folder of PNG crops" in text
    proc = run_cli("build", "--source", "pngdir", "--help")
    assert proc.returncode == 0 and "--input DIR" in proc.stdout


def test_unknown_source_is_one_line(tmp_path: Path) -> None:
    proc = run_cli("build", "--source", "nope", "--out", tmp_path / "x")
    assert_clean_error(proc, "unknown source 'nope'")
    assert not (tmp_path / "x").exists()


def test_pngdir_round_trip(tmp_path: Path, pngdir: Path) -> None:
    proc = run_cli(
        "build",
        "--source",
        "pngdir",
        "--input",
        pngdir,
        "--out",
        tmp_path / "built",
        "--val",
        "0.34",
        "--card",
        "LED",
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["insertions"] == 3 and summary["samples"] == 12
    assert summary["splits"] == {"train": 2, "val": 1}
    built, original = Dataset.open(tmp_path / "built"), Dataset.open(tmp_path / "original")
    assert built.verify() == []
    assert built.info.source == "pngdir" and built.info.card_fingerprint
    assert built.insertion_ids == original.insertion_ids
    for ident in original.insertion_ids:
        a, b = original.insertion(ident), built.insertion(ident)
        np.testing.assert_array_equal(a.crops, b.crops)
        np.testing.assert_array_equal(a.offsets, b.offsets)
        np.testing.assert_array_equal(a.labels, b.labels)
        assert a.attempts == b.attempts and b.source["kind"] == "pngdir"
    np.testing.assert_allclose(built.info.U, original.info.U)


def _edit_meta(pngdir: Path, edit) -> None:  # type: ignore[no-untyped-def]
    path = pngdir / "dataset.json"
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


def _drop(key: str):  # type: ignore[no-untyped-def]
    return lambda d: d.pop(key)


BAD_META = {
    "missing field": (_drop("crop_side"), "missing field 'crop_side'"),
    "bad l": (lambda d: d.update(l=[0, 0]), "l: expected 3 numbers"),
    "non-unit l": (lambda d: d.update(l=[0, 0, -3]), "info.l: must be a unit vector"),
    "bad camera": (lambda d: d["cameras"][0].update(fx=-1), "focal lengths must be positive"),
    "missing png": (
        lambda d: d["insertions"][1]["samples"][2].update(crops=["nope.png", "nope.png"]),
        "insertions[1].samples[2].crops: no such file",
    ),
    "crop count": (
        lambda d: d["insertions"][0]["samples"][0]["crops"].pop(),
        "expected 2 PNG paths (one per camera)",
    ),
    "nan offset": (
        lambda d: d["insertions"][0]["samples"][0].update(offset=[0, "x", 0]),
        "samples[0].offset: expected 3 numbers",
    ),
    "duplicate id": (
        lambda d: d["insertions"][1].update(id=d["insertions"][0]["id"]),
        "appears twice",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_META))
def test_pngdir_bad_meta(tmp_path: Path, pngdir: Path, case: str) -> None:
    edit, needle = BAD_META[case]
    _edit_meta(pngdir, edit)
    out = tmp_path / "out"
    assert_clean_error(
        run_cli("build", "--source", "pngdir", "--input", pngdir, "--out", out), needle
    )
    assert not out.exists()


def test_pngdir_bad_png_mid_build_leaves_nothing(tmp_path: Path, pngdir: Path) -> None:
    last = sorted((pngdir / "ins002").glob("*.png"))[-1]
    cv2.imwrite(str(last), np.zeros((8, 8, 3), np.uint8))  # wrong size, found while writing
    out = tmp_path / "out"
    proc = run_cli("build", "--source", "pngdir", "--input", pngdir, "--out", out, "--quiet")
    assert_clean_error(proc, f"{last}: 8x8 pixels, expected 16x16")
    assert not out.exists()
    cv2.imwrite(str(last), np.zeros((16, 16), np.uint8))  # grey
    (tmp_path / "empty").mkdir()
    proc = run_cli("build", "--source", "pngdir", "--input", pngdir, "--out", tmp_path / "empty")
    assert_clean_error(proc, "expected 8-bit RGB, got uint8 with 1 channel(s)")
    assert (tmp_path / "empty").is_dir() and not any((tmp_path / "empty").iterdir())


def test_build_refuses_existing_output(tmp_path: Path, pngdir: Path) -> None:
    existing = write_dataset(tmp_path / "existing", insertions=1)
    before = tree(existing)
    proc = run_cli("build", "--source", "pngdir", "--input", pngdir, "--out", existing)
    assert_clean_error(proc, "exists and is not an empty directory")
    assert tree(existing) == before


def test_build_missing_arguments(tmp_path: Path) -> None:
    assert_clean_error(run_cli("build", "--source", "pngdir", "--out", tmp_path / "o"), "--input")
    assert_clean_error(run_cli("build", "--out", tmp_path / "o"), "--source")
    proc = run_cli(
        "build", "--source", "pngdir", "--input", tmp_path / "none", "--out", tmp_path / "o"
    )
    assert_clean_error(proc, "no such folder")
    assert not (tmp_path / "o").exists()


def test_broken_entry_point_only_matters_when_selected(tmp_path: Path, pngdir: Path) -> None:
    """A real distribution registering a source whose module does not exist."""
    import os
    import subprocess
    import sys

    dist = tmp_path / "site" / "pegvs_broken_source-1.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: pegvs-broken-source\nVersion: 1.0\n"
    )
    (dist / "entry_points.txt").write_text(
        "[pegvs.sources]\nbroken = no_such_pegvs_module:Source\n"
    )
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "site")}

    def cli(*args: object) -> subprocess.CompletedProcess[str]:
        cmd = [sys.executable, "-m", "vsdata.cli", *map(str, args)]
        return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)

    proc = cli("build", "--help")
    assert proc.returncode == 0, proc.stderr
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("  broken "))
    assert "(unavailable: source 'broken' (no_such_pegvs_module:Source) cannot be loaded" in line
    proc = cli(
        "build", "--source", "pngdir", "--input", pngdir, "--out", tmp_path / "ok", "--quiet"
    )
    assert proc.returncode == 0, proc.stderr
    proc = cli("build", "--source", "broken", "--out", tmp_path / "no")
    assert_clean_error(proc, "source 'broken'", "No module named 'no_such_pegvs_module'")
    assert not (tmp_path / "no").exists()
