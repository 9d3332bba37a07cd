"""Writer and reader of pose datasets: the reference image, shards of views, splits by view.

Layout (the primitives and the manifest's role are those of :mod:`vsdata._store`)::

    DIR/
      info.json                 PoseInfo ("task": "pose")
      reference.npy             I0, uint8 [H, W, 3]
      manifest.json             "task": "pose"; info's and reference's sha256, every complete
                                shard (its own manifest's sha256, views, first view index),
                                the splits (lists of view ids); replaced atomically
      views/<shard>/            images.npy labels.npy poses.npy draw.npy meta.json, and its
                                manifest.json (sha256 + size of each) written last
      .tmp/  .writer.lock

Every view is its own group: its id is ``v`` and its index (``v00042``), and splits list
view ids.  Views are stored in shards (one atomic write of many views, one manifest
update each) so that 11,000 views cost 11 manifest writes, not 11,000.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import secrets
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vsdata import _store
from vsdata._files import load_array
from vsdata._info import FORMAT_NAME, FORMAT_VERSION, check_version
from vsdata._pose_info import TASK, PoseInfo
from vsdata.errors import DatasetError, PoseError, SchemaError
from vsdata.pose import pose_vector
from vsdata.splits import check_splits

REFERENCE = "reference.npy"
VIEWS = "views"
SHARD_ARRAYS = ("images", "labels", "poses", "draw")
PathLike = str | os.PathLike[str]


def view_id(index: int) -> str:
    """The id of view ``index`` (its group for splitting)."""
    return f"v{index:05d}"


def is_pose_dataset(root: Path) -> bool:
    """Whether the dataset at ``root`` declares the pose task (its manifest says so)."""
    try:
        manifest = json.loads((root / _store.MANIFEST).read_bytes())
    except (OSError, ValueError):
        return False
    return isinstance(manifest, dict) and manifest.get("task") == TASK


def _save(path: Path, array: np.ndarray) -> None:
    with open(path, "wb") as fh:
        np.lib.format.write_array(fh, np.ascontiguousarray(array), allow_pickle=False)
        fh.flush()
        os.fsync(fh.fileno())


def labels_of(poses: NDArray[np.float64]) -> NDArray[np.float32]:
    """Labels ``(c0tc, θu)`` float32 ``[n, 6]`` of poses ``c0Tc`` ``[n, 4, 4]``."""
    return np.stack([pose_vector(T) for T in poses]).astype(np.float32)


class PoseDatasetWriter:
    """Creates a pose dataset and appends shards of views; each shard all or nothing."""

    def __init__(self, root: Path, info: PoseInfo, manifest: dict[str, Any], fd: int) -> None:
        """Use :meth:`create`."""
        self.root, self.info, self._manifest, self._fd = root, info, manifest, fd

    @classmethod
    def create(cls, root: PathLike, info: PoseInfo, reference: np.ndarray) -> PoseDatasetWriter:
        """A new dataset at ``root`` (absent or empty) holding ``reference`` as ``I0``."""
        path = Path(root)
        w, h = info.camera.width, info.camera.height
        if (
            not isinstance(reference, np.ndarray)
            or reference.dtype != np.uint8
            or reference.shape != (h, w, 3)
        ):
            got = (
                f"{reference.dtype} {tuple(reference.shape)}"
                if isinstance(reference, np.ndarray)
                else type(reference).__name__
            )
            raise SchemaError(f"reference image: got {got}, expected uint8 ({h}, {w}, 3)")
        if path.exists() and (not path.is_dir() or any(path.iterdir())):
            raise DatasetError(
                f"{path}: exists and is not an empty directory; refusing to overwrite"
            )
        try:
            path.mkdir(parents=True, exist_ok=True)
            fd = os.open(path / _store.LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise DatasetError(f"{path}: cannot create: {exc.strerror}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise DatasetError(f"{path}: another writer holds this dataset") from None
        (path / VIEWS).mkdir()
        (path / _store.TMP).mkdir()
        _store.write_atomic(path / _store.INFO, _store.canonical_json(info.to_dict()))
        _save(path / REFERENCE, reference)
        manifest = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "task": TASK,
            "info": _store.file_entry(path / _store.INFO),
            "reference": _store.file_entry(path / REFERENCE),
            "shards": {},
            "splits": {},
        }
        _store.write_atomic(path / _store.MANIFEST, _store.canonical_json(manifest))
        return cls(path, info, manifest, fd)

    def __enter__(self) -> PoseDatasetWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Release the writer lock."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None  # type: ignore[assignment]

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()

    @property
    def n_views(self) -> int:
        """Views written so far."""
        return sum(int(s["views"]) for s in self._manifest["shards"].values())

    def add_shard(self, images: np.ndarray, poses: np.ndarray, draw: np.ndarray) -> list[str]:
        """Append views ``images uint8 [n, r, r, 3]`` with their poses ``c0Tc float64
        [n, 4, 4]`` and draw indices ``uint8 [n]``; returns their ids.  Labels are computed
        from the poses.  On any error nothing is written."""
        if self._fd is None:
            raise DatasetError(f"{self.root}: writer is closed")
        r = self.info.resolution
        if not isinstance(images, np.ndarray) or images.dtype != np.uint8 or images.ndim != 4:
            raise SchemaError(f"shard: images must be uint8 [n, {r}, {r}, 3]")
        n = int(images.shape[0])
        if images.shape[1:] != (r, r, 3) or n < 1:
            raise SchemaError(f"shard: images shape {images.shape}, expected (n>=1, {r}, {r}, 3)")
        if (
            not isinstance(poses, np.ndarray)
            or poses.dtype != np.float64
            or poses.shape != (n, 4, 4)
        ):
            raise SchemaError(f"shard: poses must be float64 [{n}, 4, 4]")
        if not isinstance(draw, np.ndarray) or draw.dtype != np.uint8 or draw.shape != (n,):
            raise SchemaError(f"shard: draw must be uint8 [{n}]")
        if int(draw.max()) >= len(self.info.draws):
            raise SchemaError(f"shard: draw index beyond the {len(self.info.draws)} draws")
        try:
            labels = labels_of(poses)
        except PoseError as exc:
            raise SchemaError(f"shard: poses: {exc}") from None
        first = self.n_views
        name = f"s{len(self._manifest['shards']):04d}"
        ids = [view_id(first + k) for k in range(n)]
        tmp = self.root / _store.TMP / f"{name}.{os.getpid()}.{secrets.token_hex(4)}"
        final = self.root / VIEWS / name
        try:
            tmp.mkdir(parents=True)
            files: dict[str, Any] = {}
            for key, array in (
                ("images", images),
                ("labels", labels),
                ("poses", poses),
                ("draw", draw),
            ):
                path = tmp / f"{key}.npy"
                _save(path, array)
                files[path.name] = _store.file_entry(path)
            meta = {"shard": name, "first": first, "views": n}
            _store.write_atomic(tmp / _store.META, _store.canonical_json(meta))
            files[_store.META] = _store.file_entry(tmp / _store.META)
            own = _store.canonical_json({"shard": name, "files": files})
            _store.write_atomic(tmp / _store.MANIFEST, own)
            _store.fsync_dir(tmp)
            os.rename(tmp, final)
            _store.fsync_dir(final.parent)
        except OSError as exc:
            shutil.rmtree(tmp, ignore_errors=True)
            raise DatasetError(
                f"shard {name}: cannot write into {self.root}: {exc.strerror}"
            ) from None
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        entry = {"manifest_sha256": hashlib.sha256(own).hexdigest(), "views": n, "first": first}
        self._commit({**self._manifest, "shards": {**self._manifest["shards"], name: entry}})
        return ids

    def set_splits(self, splits: dict[str, list[str]]) -> None:
        """Store named splits of view ids (disjoint, every id known)."""
        known = {view_id(k): None for k in range(self.n_views)}
        self._commit({**self._manifest, "splits": check_splits(splits, known)})

    def _commit(self, manifest: dict[str, Any]) -> None:
        try:
            _store.write_atomic(self.root / _store.MANIFEST, _store.canonical_json(manifest))
        except OSError as exc:
            raise DatasetError(f"{self.root}: cannot update the manifest: {exc.strerror}") from None
        self._manifest = manifest


def parse_pose_manifest(raw: bytes, where: str) -> dict[str, Any]:
    """Parse and shape-check a pose dataset's manifest."""
    try:
        manifest = json.loads(raw)
    except ValueError as exc:
        raise DatasetError(f"{where}: unreadable manifest: {exc}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        raise DatasetError(f"{where}: not a {FORMAT_NAME} manifest")
    check_version(str(manifest.get("version")), where)
    if manifest.get("task") != TASK:
        raise DatasetError(f"{where}: not a pose dataset")
    for key in ("info", "reference", "shards", "splits"):
        if not isinstance(manifest.get(key), dict):
            raise DatasetError(f"{where}: field {key!r} missing or not an object")
    for name, entry in manifest["shards"].items():
        if not isinstance(entry, dict) or not all(
            isinstance(entry.get(k), t)
            for k, t in (("manifest_sha256", str), ("views", int), ("first", int))
        ):
            raise DatasetError(f"{where}: shard {name!r}: malformed entry")
    return manifest


class PoseDataset:
    """A read-only snapshot of a pose dataset; arrays memory-mapped."""

    def __init__(self, root: Path) -> None:
        """Use :meth:`open`."""
        self.root = root
        raw = (root / _store.MANIFEST).read_bytes()
        self._raw = raw
        self.manifest = parse_pose_manifest(raw, str(root / _store.MANIFEST))
        self.info = PoseInfo.from_dict(
            _store.read_json(root / _store.INFO, "dataset info"), str(root / _store.INFO)
        )
        shards = sorted(self.manifest["shards"].items(), key=lambda kv: kv[1]["first"])
        self._shards: list[tuple[str, int, int]] = [(k, v["first"], v["views"]) for k, v in shards]
        labels, draws = [], []
        r = self.info.resolution
        self._images: list[np.ndarray] = []
        for name, _, n in self._shards:
            folder = root / VIEWS / name
            self._images.append(load_array(folder / "images.npy", "uint8", (n, r, r, 3)))
            labels.append(np.asarray(load_array(folder / "labels.npy", "float32", (n, 6))))
            draws.append(np.asarray(load_array(folder / "draw.npy", "uint8", (n,))))
        self.labels: NDArray[np.float32] = (
            np.concatenate(labels) if labels else np.zeros((0, 6), np.float32)
        )
        self.draw: NDArray[np.uint8] = np.concatenate(draws) if draws else np.zeros(0, np.uint8)
        self._starts = np.array([f for _, f, _ in self._shards] + [len(self.labels)], np.int64)

    @classmethod
    def open(cls, root: PathLike) -> PoseDataset:
        """Open the pose dataset at ``root`` (DatasetError if it is not one)."""
        path = Path(root)
        if not (path / _store.MANIFEST).is_file():
            raise DatasetError(f"{path}: not a pegvs dataset (no {_store.MANIFEST})")
        if not is_pose_dataset(path):
            raise DatasetError(f"{path}: an in-plane dataset, not a pose dataset (task 'pose')")
        return cls(path)

    def __len__(self) -> int:
        return len(self.labels)

    @property
    def insertion_ids(self) -> list[str]:
        """A pose dataset has views, not insertions: what needs insertions (``vsdata split``,
        ``montage``, the in-plane trainer) is refused with one line."""
        raise DatasetError(
            f"{self.root}: a pose dataset has views, not insertions; its views were split at"
            " build (vsdata build --source single-image --val/--test)"
        )

    def num_samples(self) -> int:
        """Views (each its own group), as :meth:`vsdata.Dataset.num_samples` counts samples."""
        return len(self.labels)

    @property
    def reference(self) -> NDArray[np.uint8]:
        """``I0`` (memory-mapped)."""
        h, w = self.info.camera.height, self.info.camera.width
        return load_array(self.root / REFERENCE, "uint8", (h, w, 3))

    @property
    def view_ids(self) -> list[str]:
        """Ids of every view, in order."""
        return [view_id(k) for k in range(len(self))]

    @property
    def splits(self) -> dict[str, list[str]]:
        """The stored splits (lists of view ids)."""
        return {k: list(v) for k, v in self.manifest["splits"].items()}

    def indices(self, ids: Sequence[str]) -> NDArray[np.int64]:
        """View indices of view ids."""
        try:
            out = np.array([int(i[1:]) for i in ids], dtype=np.int64)
        except (ValueError, IndexError):
            raise DatasetError(f"{self.root}: malformed view ids") from None
        if len(out) and (out.min() < 0 or out.max() >= len(self)):
            raise DatasetError(f"{self.root}: view ids beyond the {len(self)} views")
        return out

    def images(self, indices: Sequence[int] | NDArray[np.int64]) -> NDArray[np.uint8]:
        """The views ``uint8 [len, r, r, 3]`` at ``indices`` (copied out of the maps)."""
        idx = np.asarray(indices, dtype=np.int64)
        r = self.info.resolution
        out = np.empty((len(idx), r, r, 3), np.uint8)
        shard = np.searchsorted(self._starts, idx, side="right") - 1
        for k, (i, s) in enumerate(zip(idx, shard, strict=True)):
            out[k] = self._images[s][i - self._starts[s]]
        return out

    def fingerprint(self) -> str:
        """sha256 of the manifest bytes."""
        return hashlib.sha256(self._raw).hexdigest()
