"""The dataset writer: atomic, validated appends of whole insertions (see :mod:`vsdata._store`)."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import secrets
import shutil
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from vsdata import _store
from vsdata._info import DatasetInfo
from vsdata.errors import DatasetError, InsertionExistsError, SchemaError
from vsdata.splits import check_splits

PathLike = str | os.PathLike[str]


def _lock(root: Path) -> int:
    """Take the dataset's writer lock (one writer at a time; released when the process dies)."""
    try:
        fd = os.open(root / _store.LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise DatasetError(f"{root}: cannot take the writer lock: {exc.strerror}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise DatasetError(f"{root}: another writer is appending to this dataset") from None
    return fd


def _save_array(path: Path, array: np.ndarray) -> None:
    with open(path, "wb") as fh:
        np.lib.format.write_array(fh, np.ascontiguousarray(array), allow_pickle=False)
        fh.flush()
        os.fsync(fh.fileno())


def _describe(array: object) -> str:
    if isinstance(array, np.ndarray):
        return f"{array.dtype} {tuple(array.shape)}"
    return type(array).__name__


class DatasetWriter:
    """Appends insertions to a dataset; each :meth:`add_insertion` is all or nothing.

    Hold one writer per dataset (an ``flock`` enforces it).  Readers may open
    the dataset at any time and see only insertions whose write completed.
    """

    def __init__(self, root: Path, info: DatasetInfo, manifest: dict[str, Any], lock_fd: int):
        """Use :meth:`create` or :meth:`open`."""
        self.root = root
        self.info = info
        self._manifest = manifest
        self._lock_fd: int | None = lock_fd
        self.recovered: list[str] = []  # insertions adopted by open() after an interrupted write

    # --- construction -------------------------------------------------------
    @classmethod
    def create(cls, root: PathLike, info: DatasetInfo) -> DatasetWriter:
        """Start a new dataset at ``root`` (which must not exist or be an empty directory)."""
        if not isinstance(info, DatasetInfo):
            raise SchemaError(f"create: info must be a DatasetInfo, got {type(info).__name__}")
        path = Path(root)
        if path.exists() and (not path.is_dir() or any(path.iterdir())):
            raise DatasetError(
                f"{path}: exists and is not an empty directory; refusing to overwrite"
            )
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DatasetError(f"{path}: cannot create: {exc.strerror}") from None
        fd = _lock(path)
        (path / _store.INSERTIONS).mkdir()
        (path / _store.TMP).mkdir()
        _store.write_atomic(path / _store.INFO, _store.canonical_json(info.to_dict()))
        manifest = _store.empty_manifest(_store.file_entry(path / _store.INFO))
        # The manifest comes last: a directory without one is not (yet) a dataset.
        _store.write_atomic(path / _store.MANIFEST, _store.canonical_json(manifest))
        return cls(path, info, manifest, fd)

    @classmethod
    def open(cls, root: PathLike) -> DatasetWriter:
        """Append to an existing dataset; adopts an insertion whose write was interrupted."""
        path = Path(root)
        from vsdata._reader import read_info, read_manifest

        info = read_info(path)
        fd = _lock(path)
        try:
            manifest, _ = read_manifest(path)
            writer = cls(path, info, manifest, fd)
            writer._recover()
        except BaseException:
            os.close(fd)
            raise
        return writer

    def _recover(self) -> None:
        tmp = self.root / _store.TMP
        if tmp.is_dir():
            for leftover in tmp.iterdir():
                shutil.rmtree(leftover, ignore_errors=True)
        else:
            tmp.mkdir()
        listed = dict(self._manifest["insertions"])
        adopted = False
        for folder in sorted((self.root / _store.INSERTIONS).iterdir()):
            if folder.name in listed or not (folder / _store.MANIFEST).is_file():
                continue
            # Renamed into place but killed before the index was updated: its own
            # manifest is written last, so a present one means a complete group.
            own = folder / _store.MANIFEST
            try:
                files = json.loads(own.read_bytes())["files"]
                meta = json.loads((folder / _store.META).read_bytes())
                complete = all(
                    _store.sha256_file(folder / name) == entry["sha256"]
                    for name, entry in files.items()
                )
            except (OSError, ValueError, KeyError, TypeError):
                complete = False
            if complete:
                listed[folder.name] = {
                    "manifest_sha256": _store.sha256_file(own),
                    "samples": int(meta["samples"]),
                }
                self.recovered.append(folder.name)
                adopted = True
        if adopted:
            self._commit({**self._manifest, "insertions": listed})

    # --- context manager ------------------------------------------------------
    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Release the writer lock (the dataset is complete after every call anyway)."""
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()

    @property
    def insertion_ids(self) -> list[str]:
        """Sorted ids of the insertions written so far."""
        return sorted(self._manifest["insertions"])

    @property
    def splits(self) -> dict[str, list[str]]:
        """The splits stored so far."""
        return {k: list(v) for k, v in self._manifest["splits"].items()}

    # --- writing --------------------------------------------------------------
    def add_insertion(
        self,
        insertion_id: str,
        *,
        crops: np.ndarray,
        offsets: np.ndarray,
        success_tcp: np.ndarray,
        attempts: int,
        source: dict[str, Any],
        labels: np.ndarray | None = None,
        extras: dict[str, np.ndarray] | None = None,
    ) -> None:
        """Validate and write one insertion atomically; on any error nothing is written.

        ``crops`` uint8 ``[N, cams, r, r, 3]`` (RGB, ``u`` along +x), ``offsets``
        float64 ``[N, 3]`` (TCP minus success position, metres, world),
        ``success_tcp`` ``[3]``, ``attempts`` the search's attempts (0 = not
        recorded), ``source`` JSON metadata (sim seed, bag path + time range),
        ``labels`` float32 ``[N, cams]`` or None to compute them from the
        offsets with :mod:`vsdata.labels`, ``extras`` further arrays
        (e.g. ``true_hole`` for evaluation only).
        """
        self._check_open()
        arrays, meta = self._validate(
            insertion_id, crops, offsets, success_tcp, attempts, source, labels, extras
        )
        final = self.root / _store.INSERTIONS / insertion_id
        tmp = self.root / _store.TMP / f"{insertion_id}.{os.getpid()}.{secrets.token_hex(4)}"
        try:
            tmp.mkdir(parents=True)
            files: dict[str, Any] = {}
            for name, array in arrays.items():
                path = tmp / f"{name}.npy"
                _save_array(path, array)
                files[path.name] = _store.file_entry(path)
            meta_path = tmp / _store.META
            _store.write_atomic(meta_path, _store.canonical_json(meta))
            files[_store.META] = _store.file_entry(meta_path)
            own = _store.canonical_json({"insertion_id": insertion_id, "files": files})
            _store.write_atomic(tmp / _store.MANIFEST, own)  # the group's last file
            _store.fsync_dir(tmp)
            os.rename(tmp, final)  # fails if the id appeared meanwhile: never overwrite
            _store.fsync_dir(final.parent)
        except OSError as exc:
            shutil.rmtree(tmp, ignore_errors=True)
            raise DatasetError(
                f"insertion {insertion_id!r}: cannot write into {self.root}: {exc.strerror or exc}"
                " (nothing of it was kept)"
            ) from None
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        import hashlib

        entry = {"manifest_sha256": hashlib.sha256(own).hexdigest(), "samples": meta["samples"]}
        insertions = {**self._manifest["insertions"], insertion_id: entry}
        self._commit({**self._manifest, "insertions": insertions})

    def set_splits(self, splits: dict[str, list[str]]) -> None:
        """Store named splits (lists of insertion ids); refuses unknown ids and overlaps."""
        self._check_open()
        clean = check_splits(splits, self._manifest["insertions"])
        self._commit({**self._manifest, "splits": clean})

    # --- internals --------------------------------------------------------------
    def _check_open(self) -> None:
        if self._lock_fd is None:
            raise DatasetError(f"{self.root}: writer is closed")

    def _commit(self, manifest: dict[str, Any]) -> None:
        """Replace the top-level manifest (the readers' snapshot) atomically, then adopt it.

        If the write fails, the old manifest stays on disk and in memory (an
        insertion already renamed into place is adopted by the next ``open``).
        """
        try:
            _store.write_atomic(self.root / _store.MANIFEST, _store.canonical_json(manifest))
        except OSError as exc:
            raise DatasetError(f"{self.root}: cannot update the manifest: {exc.strerror}") from None
        self._manifest = manifest

    def _validate(
        self,
        insertion_id: object,
        crops: object,
        offsets: object,
        success_tcp: object,
        attempts: object,
        source: object,
        labels: object,
        extras: object,
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        ident = _store.check_insertion_id(insertion_id)
        where = f"insertion {ident!r}"
        if (
            ident in self._manifest["insertions"]
            or (self.root / _store.INSERTIONS / ident).exists()
        ):
            raise InsertionExistsError(
                f"{where}: already in {self.root}; insertions are never overwritten"
            )
        cams, r = self.info.n_cameras, self.info.resolution
        if not isinstance(crops, np.ndarray) or crops.dtype != np.uint8:
            raise SchemaError(
                f"{where}: crops: got {_describe(crops)}, expected uint8 [N, {cams}, {r}, {r}, 3]"
            )
        if crops.ndim != 5 or crops.shape[2:] != (r, r, 3) or crops.shape[0] < 1:
            raise SchemaError(
                f"{where}: crops: shape {tuple(crops.shape)}, expected (N>=1, {cams}, {r}, {r}, 3)"
            )
        if crops.shape[1] != cams:
            raise SchemaError(
                f"{where}: crops: {crops.shape[1]} cameras, the dataset has {cams}"
                f" ({', '.join(c.name for c in self.info.cameras)})"
            )
        n = int(crops.shape[0])
        if not isinstance(offsets, np.ndarray) or offsets.dtype != np.float64:
            raise SchemaError(
                f"{where}: offsets: got {_describe(offsets)}, expected float64 [{n}, 3]"
            )
        if offsets.shape != (n, 3):
            raise SchemaError(f"{where}: offsets: shape {tuple(offsets.shape)}, expected ({n}, 3)")
        bad = ~np.isfinite(offsets).all(axis=1)
        if bad.any():
            raise SchemaError(
                f"{where}: offsets: NaN or inf in {int(bad.sum())} rows"
                f" (first: row {int(np.argmax(bad))})"
            )
        try:
            tcp = np.asarray(success_tcp, dtype=np.float64)
        except (TypeError, ValueError):
            raise SchemaError(
                f"{where}: success_tcp: expected 3 numbers, got {success_tcp!r}"
            ) from None
        if tcp.shape != (3,) or not np.isfinite(tcp).all():
            raise SchemaError(
                f"{where}: success_tcp: expected 3 finite numbers, got {tcp.tolist()}"
            )
        if isinstance(attempts, bool) or not isinstance(attempts, int | np.integer) or attempts < 0:
            raise SchemaError(f"{where}: attempts: expected an integer >= 0, got {attempts!r}")
        if not isinstance(source, dict):
            raise SchemaError(f"{where}: source: expected a dict, got {type(source).__name__}")
        try:
            json.dumps(source, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise SchemaError(f"{where}: source: not JSON-serialisable: {exc}") from None
        if labels is None:
            y = self.info.labels_from_offsets(offsets)
            labels_from = "offsets"
        else:
            if not isinstance(labels, np.ndarray) or labels.dtype != np.float32:
                raise SchemaError(
                    f"{where}: labels: got {_describe(labels)}, expected float32 [{n}, {cams}]"
                )
            if labels.shape != (n, cams):
                raise SchemaError(
                    f"{where}: labels: shape {tuple(labels.shape)}, expected ({n}, {cams})"
                )
            if not np.isfinite(labels).all():
                raise SchemaError(f"{where}: labels: contain NaN or inf")
            y, labels_from = labels, "given"
        arrays: dict[str, np.ndarray] = {
            "crops": crops,
            "offsets": offsets,
            "labels": y,
            "success_tcp": tcp,
        }
        extra_meta: dict[str, Any] = {}
        if extras is not None:
            if not isinstance(extras, dict):
                raise SchemaError(f"{where}: extras: expected a dict of arrays")
            for name, value in extras.items():
                try:
                    key = _store.check_extra_name(name)
                except SchemaError as exc:
                    raise SchemaError(f"{where}: {exc}") from None
                if not isinstance(value, np.ndarray) or value.dtype.kind not in "biuf":
                    raise SchemaError(
                        f"{where}: extras[{key!r}]: expected a numeric array,"
                        f" got {_describe(value)}"
                    )
                if value.dtype.kind == "f" and not np.isfinite(value).all():
                    raise SchemaError(f"{where}: extras[{key!r}]: contains NaN or inf")
                arrays[_store.EXTRA_PREFIX + key] = value
                extra_meta[key] = {"dtype": str(value.dtype), "shape": list(value.shape)}
        meta = {
            "insertion_id": ident,
            "samples": n,
            "attempts": int(attempts),
            "source": source,
            "labels_from": labels_from,
            "extras": extra_meta,
        }
        return arrays, meta
