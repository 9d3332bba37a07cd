"""Full check of a pose dataset: manifest, info, reference image, every shard's files
(sha256 and size), shapes, labels against their poses, splits.  One line per problem."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from vsdata import _store
from vsdata._pose_info import PoseInfo
from vsdata._pose_store import REFERENCE, VIEWS, labels_of, parse_pose_manifest, view_id
from vsdata.errors import DatasetError, PoseError
from vsdata.progress import Progress
from vsdata.splits import check_splits


def _intact(root: Path, rel: str, entry: Any, problems: list[str]) -> bool:
    path = root / rel
    if not path.is_file():
        problems.append(f"{rel}: missing")
        return False
    if not isinstance(entry, dict) or path.stat().st_size != entry.get("size"):
        problems.append(f"{rel}: size differs from the manifest")
        return False
    if _store.sha256_file(path) != entry.get("sha256"):
        problems.append(f"{rel}: sha256 mismatch (content changed since written)")
        return False
    return True


def verify_pose_dataset(root: Path, progress: bool = False) -> list[str]:
    """Every problem of the pose dataset at ``root``; ``[]`` when it is clean."""
    problems: list[str] = []
    try:
        manifest = parse_pose_manifest((root / _store.MANIFEST).read_bytes(), _store.MANIFEST)
    except OSError as exc:
        return [f"{_store.MANIFEST}: cannot read: {exc.strerror}"]
    except DatasetError as exc:
        return [str(exc)]
    info: PoseInfo | None = None
    if _intact(root, _store.INFO, manifest["info"], problems):
        try:
            info = PoseInfo.from_dict(json.loads((root / _store.INFO).read_bytes()), _store.INFO)
        except (ValueError, DatasetError) as exc:
            problems.append(f"{_store.INFO}: unusable: {exc}")
    if _intact(root, REFERENCE, manifest["reference"], problems) and info is not None:
        ref = np.load(root / REFERENCE, mmap_mode="r", allow_pickle=False)
        want = (info.camera.height, info.camera.width, 3)
        if ref.dtype != np.uint8 or ref.shape != want:
            problems.append(f"{REFERENCE}: {ref.dtype} {ref.shape}, expected uint8 {want}")
    shards = sorted(manifest["shards"].items(), key=lambda kv: kv[1]["first"])
    expected_first = 0
    total = sum(int(e["views"]) for _, e in shards)
    with Progress(total, "verify", enabled=progress, unit="views") as bar:
        for name, entry in shards:
            if entry["first"] != expected_first:
                problems.append(f"{_store.MANIFEST}: shard {name!r} starts at {entry['first']}")
            expected_first = entry["first"] + entry["views"]
            _check_shard(root, name, entry, info, problems)
            bar.update(int(entry["views"]))
    try:
        check_splits(manifest["splits"], {view_id(k): None for k in range(expected_first)})
    except DatasetError as exc:
        problems.append(f"{_store.MANIFEST}: splits: {exc}")
    if info is not None and expected_first > info.n_views:
        problems.append(f"{_store.MANIFEST}: {expected_first} views, the draws hold {info.n_views}")
    return problems


def _check_shard(
    root: Path, name: str, entry: dict[str, Any], info: PoseInfo | None, problems: list[str]
) -> None:
    rel = f"{VIEWS}/{name}"
    folder = root / rel
    try:
        own = (folder / _store.MANIFEST).read_bytes()
    except OSError:
        problems.append(f"{rel}/{_store.MANIFEST}: missing")
        return
    if hashlib.sha256(own).hexdigest() != entry["manifest_sha256"]:
        problems.append(f"{rel}/{_store.MANIFEST}: sha256 differs from the dataset manifest")
    try:
        files = json.loads(own)["files"]
    except (ValueError, KeyError, TypeError) as exc:
        problems.append(f"{rel}/{_store.MANIFEST}: malformed: {exc}")
        return
    intact = {f for f in sorted(files) if _intact(root, f"{rel}/{f}", files[f], problems)}
    for extra in sorted(p.name for p in folder.iterdir() if p.name not in files):
        if extra != _store.MANIFEST:
            problems.append(f"{rel}/{extra}: not in the shard's manifest")
    if info is None:
        return
    n, r = int(entry["views"]), info.resolution
    shapes = {
        "images": ("uint8", (n, r, r, 3)),
        "labels": ("float32", (n, 6)),
        "poses": ("float64", (n, 4, 4)),
        "draw": ("uint8", (n,)),
    }
    arrays: dict[str, np.ndarray] = {}
    for key, (dtype, shape) in shapes.items():
        if f"{key}.npy" not in intact:
            if f"{key}.npy" not in files:
                problems.append(f"{rel}/{key}.npy: not listed in the shard's manifest")
            continue
        array = np.load(folder / f"{key}.npy", mmap_mode="r", allow_pickle=False)
        if str(array.dtype) != dtype or array.shape != shape:
            problems.append(
                f"{rel}/{key}.npy: {array.dtype} {array.shape}, expected {dtype} {shape}"
            )
            continue
        arrays[key] = array
    if "draw" in arrays and len(arrays["draw"]) and int(arrays["draw"].max()) >= len(info.draws):
        problems.append(f"{rel}/draw.npy: a draw index beyond the {len(info.draws)} draws")
    if {"labels", "poses"} <= set(arrays):
        try:
            want = labels_of(np.asarray(arrays["poses"]))
        except PoseError as exc:
            problems.append(f"{rel}/poses.npy: {exc}")
            return
        if not np.allclose(arrays["labels"], want, rtol=1e-5, atol=1e-6):
            worst = float(np.max(np.abs(arrays["labels"] - want)))
            problems.append(f"{rel}/labels.npy: differ from the poses (max {worst:.3g})")
