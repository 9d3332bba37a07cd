"""``verify`` finds all damage: a flipped byte in any file, truncation, loss, bad splits."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.vsdata._fixtures import run_cli, write_dataset
from vsdata import Dataset, verify_dataset

FILES = [
    "crops.npy",
    "offsets.npy",
    "labels.npy",
    "success_tcp.npy",
    "extra.true_hole.npy",
    "meta.json",
]


def _flip(path: Path, offset: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset % len(data)] ^= 0x01
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("name", FILES)
@pytest.mark.parametrize("where", ["header", "data"])
def test_flipped_byte_is_reported(tmp_path: Path, name: str, where: str) -> None:
    root = write_dataset(tmp_path / "ds", insertions=3, samples=4)
    path = root / "insertions" / "ins001" / name
    _flip(path, 20 if where == "header" else -3)
    problems = Dataset.open(root).verify()
    assert problems == [
        f"insertions/ins001/{name}: sha256 mismatch (content changed since written)"
    ]
    proc = run_cli("verify", root, "--quiet")
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert proc.stdout.splitlines() == problems


def test_clean_dataset_verifies(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "ds", insertions=2)
    proc = run_cli("verify", root)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.startswith("ok: ") and "2 insertions, 20 samples" in proc.stdout
    proc = run_cli("verify", root, "--json")
    report = json.loads(proc.stdout)
    assert report["ok"] is True and report["problems"] == [] and report["samples"] == 20


def test_several_problems_one_line_each(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "ds", insertions=4, samples=3)
    ins = root / "insertions"
    (ins / "ins000" / "labels.npy").write_bytes((ins / "ins000" / "labels.npy").read_bytes()[:-4])
    (ins / "ins001" / "offsets.npy").unlink()
    (ins / "ins002" / "stray.txt").write_text("x")
    _flip(root / "info.json", 40)
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["splits"] = {"train": ["ins000", "ins003"], "val": ["ins003"]}
    (root / "manifest.json").write_text(json.dumps(manifest))
    problems = verify_dataset(root)  # info.json no longer parses: Dataset.open would refuse
    text = "\n".join(problems)
    assert "info.json: sha256/size differ from the manifest" in text
    assert "splits:" in text and "'ins003' also in split 'train'" in text
    assert "insertions/ins000/labels.npy: size" in text
    assert "insertions/ins001/offsets.npy: missing" in text
    assert "insertions/ins002/stray.txt: not in the insertion's manifest" in text
    assert len(problems) == 5, problems
    proc = run_cli("verify", root, "--quiet")
    assert proc.returncode == 1 and proc.stdout.splitlines() == problems


def test_missing_insertion_folder(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "ds", insertions=2)
    import shutil

    shutil.rmtree(root / "insertions" / "ins001")
    assert Dataset.open(root).verify() == ["insertions/ins001: listed in the manifest but missing"]


def test_labels_must_follow_the_formula(tmp_path: Path) -> None:
    """A consistent rewrite (new sha256 everywhere) that breaks the label formula is caught."""
    import hashlib

    import numpy as np

    root = write_dataset(tmp_path / "ds", insertions=1, samples=4)
    folder = root / "insertions" / "ins000"
    labels = np.load(folder / "labels.npy")
    np.save(folder / "labels.npy", labels * 2)
    own = json.loads((folder / "manifest.json").read_text())
    data = (folder / "labels.npy").read_bytes()
    own["files"]["labels.npy"] = {"sha256": hashlib.sha256(data).hexdigest(), "size": len(data)}
    (folder / "manifest.json").write_text(json.dumps(own))
    manifest = json.loads((root / "manifest.json").read_text())
    digest = hashlib.sha256((folder / "manifest.json").read_bytes()).hexdigest()
    manifest["insertions"]["ins000"]["manifest_sha256"] = digest
    (root / "manifest.json").write_text(json.dumps(manifest))
    problems = Dataset.open(root).verify()
    assert len(problems) == 1 and "labels.npy: differ from the label formula" in problems[0]


def test_verify_of_a_non_dataset_is_bad_input(tmp_path: Path) -> None:
    proc = run_cli("verify", tmp_path / "nothing")
    assert proc.returncode == 2 and "no such dataset directory" in proc.stderr
    assert "Traceback" not in proc.stderr
