"""Full check of a dataset: schema, shapes, labels, split disjointness and every sha256.

Each problem is one line naming the file (relative to the dataset) and what is
wrong, so ``vsdata verify`` can print them as they are.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from vsdata import _store
from vsdata._files import parse_manifest
from vsdata._info import DatasetInfo
from vsdata.errors import DatasetError
from vsdata.progress import Progress
from vsdata.splits import check_splits


def unlisted_insertions(root: Path, manifest: dict[str, Any]) -> list[str]:
    """Insertion folders the manifest does not list (an interrupted write; invisible to readers)."""
    folder = root / _store.INSERTIONS
    if not folder.is_dir():
        return []
    return sorted(p.name for p in folder.iterdir() if p.name not in manifest["insertions"])


def verify_dataset(root: str | os.PathLike[str], progress: bool = False) -> list[str]:
    """All problems of the dataset at ``root``; ``[]`` when it is clean.

    Works on a dataset too damaged for :meth:`Dataset.open` (e.g. a corrupt
    ``info.json``); a directory that is not a dataset at all raises DatasetError.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: no such dataset directory")
    if not (root / _store.MANIFEST).exists():
        raise DatasetError(f"{root}: not a pegvs dataset (no {_store.MANIFEST})")
    from vsdata._pose_store import is_pose_dataset

    if is_pose_dataset(root):
        from vsdata._pose_verify import verify_pose_dataset

        return verify_pose_dataset(root, progress)
    problems: list[str] = []
    try:
        raw = (root / _store.MANIFEST).read_bytes()
        manifest = parse_manifest(raw, _store.MANIFEST)
    except OSError as exc:
        return [f"{_store.MANIFEST}: cannot read: {exc.strerror}"]
    except DatasetError as exc:
        return [str(exc)]
    info = _check_info(root, manifest, problems)
    try:
        check_splits(manifest["splits"], manifest["insertions"])
    except DatasetError as exc:
        problems.append(f"{_store.MANIFEST}: splits: {exc}")
    entries = manifest["insertions"]
    total = sum(int(e["samples"]) for e in entries.values())
    with Progress(total, "verify", enabled=progress, unit="samples") as bar:
        for ident in sorted(entries):
            _check_insertion(root, info, ident, entries[ident], problems)
            bar.update(int(entries[ident]["samples"]))
    return problems


def _check_info(root: Path, manifest: dict[str, Any], problems: list[str]) -> DatasetInfo | None:
    path = root / _store.INFO
    entry = manifest["info"]
    try:
        data = path.read_bytes()
    except OSError as exc:
        problems.append(f"{_store.INFO}: cannot read: {exc.strerror}")
        return None
    changed = hashlib.sha256(data).hexdigest() != entry.get("sha256") or len(data) != entry.get(
        "size"
    )
    if changed:
        problems.append(f"{_store.INFO}: sha256/size differ from the manifest (file changed)")
    try:
        return DatasetInfo.from_dict(json.loads(data), _store.INFO)
    except (ValueError, DatasetError) as exc:
        if not changed:  # a changed file's parse failure is the same problem
            problems.append(f"{_store.INFO}: unusable: {exc}")
    return None


def _check_insertion(
    root: Path, info: DatasetInfo | None, ident: str, entry: dict[str, Any], problems: list[str]
) -> None:
    rel = f"{_store.INSERTIONS}/{ident}"
    folder = root / rel
    if not folder.is_dir():
        problems.append(f"{rel}: listed in the manifest but missing")
        return
    try:
        own_bytes = (folder / _store.MANIFEST).read_bytes()
    except OSError:
        problems.append(f"{rel}/{_store.MANIFEST}: missing")
        return
    if hashlib.sha256(own_bytes).hexdigest() != entry["manifest_sha256"]:
        problems.append(f"{rel}/{_store.MANIFEST}: sha256 differs from the dataset manifest")
    try:
        files = json.loads(own_bytes)["files"]
        if not isinstance(files, dict):
            raise TypeError("files is not an object")
    except (ValueError, KeyError, TypeError) as exc:
        problems.append(f"{rel}/{_store.MANIFEST}: malformed: {exc}")
        return
    intact: set[str] = set()
    for name in sorted(files):
        path = folder / name
        want = files[name]
        if not path.is_file():
            problems.append(f"{rel}/{name}: missing")
            continue
        size = path.stat().st_size
        if size != want.get("size"):
            problems.append(f"{rel}/{name}: size {size}, manifest says {want.get('size')}")
            continue
        if _store.sha256_file(path) != want.get("sha256"):
            problems.append(f"{rel}/{name}: sha256 mismatch (content changed since written)")
            continue
        intact.add(name)
    for extra in sorted(
        p.name for p in folder.iterdir() if p.name not in files and p.name != _store.MANIFEST
    ):
        problems.append(f"{rel}/{extra}: not in the insertion's manifest")
    if info is None:
        return
    _check_arrays(folder, rel, info, entry, set(files), intact, problems)


def _load(
    folder: Path, rel: str, name: str, listed: set[str], intact: set[str], problems: list[str]
) -> np.ndarray | None:
    if f"{name}.npy" not in intact:
        if f"{name}.npy" not in listed:
            problems.append(f"{rel}/{name}.npy: not listed in the insertion's manifest")
        return None  # otherwise already reported (missing or changed)
    try:
        return np.load(folder / f"{name}.npy", mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError) as exc:
        problems.append(f"{rel}/{name}.npy: not a readable .npy array: {exc}")
        return None


def _check_arrays(
    folder: Path,
    rel: str,
    info: DatasetInfo,
    entry: dict[str, Any],
    listed: set[str],
    intact: set[str],
    problems: list[str],
) -> None:
    n, cams, r = int(entry["samples"]), info.n_cameras, info.resolution
    meta: dict[str, Any] = {}
    if _store.META in intact:
        try:
            meta = json.loads((folder / _store.META).read_bytes())
        except ValueError as exc:
            problems.append(f"{rel}/{_store.META}: not valid JSON: {exc}")
        if meta and meta.get("samples") != n:
            problems.append(
                f"{rel}/{_store.META}: samples {meta.get('samples')}, manifest says {n}"
            )
    expected = {
        "crops": ("uint8", (n, cams, r, r, 3)),
        "offsets": ("float64", (n, 3)),
        "labels": ("float32", (n, cams)),
        "success_tcp": ("float64", (3,)),
    }
    arrays: dict[str, np.ndarray] = {}
    for name, (dtype, shape) in expected.items():
        array = _load(folder, rel, name, listed, intact, problems)
        if array is None:
            continue
        if str(array.dtype) != dtype or array.shape != shape:
            problems.append(
                f"{rel}/{name}.npy: {array.dtype} {array.shape}, expected {dtype} {shape}"
            )
            continue
        arrays[name] = array
    for name in ("offsets", "labels", "success_tcp"):
        if name in arrays and not np.isfinite(arrays[name]).all():
            problems.append(f"{rel}/{name}.npy: contains NaN or inf")
            del arrays[name]
    if meta.get("labels_from", "offsets") == "offsets" and {"offsets", "labels"} <= set(arrays):
        want = info.labels_from_offsets(arrays["offsets"])
        if not np.allclose(arrays["labels"], want, rtol=1e-5, atol=1e-6):
            worst = float(np.max(np.abs(arrays["labels"] - want)))
            problems.append(
                f"{rel}/labels.npy: differ from the label formula (max |dy| = {worst:.3g})"
            )
    for name in meta.get("extras", {}) if isinstance(meta.get("extras"), dict) else []:
        _load(folder, rel, f"{_store.EXTRA_PREFIX}{name}", listed, intact, problems)
