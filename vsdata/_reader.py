"""The dataset reader: a consistent snapshot of complete insertions, arrays memory-mapped."""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vsdata import _store
from vsdata._files import load_array, parse_manifest
from vsdata._info import DatasetInfo
from vsdata.errors import DatasetError

if TYPE_CHECKING:
    from collections.abc import Sequence

    from vsdata._loader import SampleIndex

PathLike = str | os.PathLike[str]


def read_info(root: Path) -> DatasetInfo:
    """The dataset's :class:`DatasetInfo`; a missing or foreign directory raises DatasetError."""
    if not root.is_dir():
        raise DatasetError(f"{root}: no such dataset directory")
    if not (root / _store.MANIFEST).is_file():
        raise DatasetError(f"{root}: not a pegvs dataset (no {_store.MANIFEST})")
    return DatasetInfo.from_dict(
        _store.read_json(root / _store.INFO, "dataset info"), str(root / _store.INFO)
    )


def read_manifest(root: Path) -> tuple[dict[str, Any], bytes]:
    """The manifest (parsed) and its exact bytes (whose sha256 is the fingerprint)."""
    path = root / _store.MANIFEST
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read: {exc.strerror}") from None
    return parse_manifest(raw, str(path)), raw


@dataclass(frozen=True, eq=False)
class Insertion:
    """One insertion's samples; the big arrays are read-only memory maps."""

    insertion_id: str
    crops: np.ndarray  # uint8 [N, cams, r, r, 3]
    offsets: np.ndarray  # float64 [N, 3]
    labels: np.ndarray  # float32 [N, cams]
    success_tcp: np.ndarray  # float64 [3]
    attempts: int
    source: dict[str, Any]
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    labels_from: str = "offsets"

    @property
    def num_samples(self) -> int:
        """N, the number of samples (TCP offsets) of this insertion."""
        return int(self.crops.shape[0])


def load_insertion(
    root: Path, info: DatasetInfo, insertion_id: str, entry: dict[str, Any]
) -> Insertion:
    """Open one listed insertion, checking its manifest against the top-level entry."""
    folder = root / _store.INSERTIONS / insertion_id
    own = folder / _store.MANIFEST
    try:
        own_bytes = own.read_bytes()
    except OSError:
        raise DatasetError(f"{own}: missing; the dataset is damaged (run vsdata verify)") from None
    if hashlib.sha256(own_bytes).hexdigest() != entry["manifest_sha256"]:
        raise DatasetError(f"{own}: does not match the dataset manifest (run vsdata verify)")
    meta = _store.read_json(folder / _store.META, "insertion metadata")
    n, cams, r = int(entry["samples"]), info.n_cameras, info.resolution
    try:
        extras = {
            name: np.load(
                folder / f"{_store.EXTRA_PREFIX}{name}.npy", mmap_mode="r", allow_pickle=False
            )
            for name in meta.get("extras", {})
        }
        return Insertion(
            insertion_id=insertion_id,
            crops=load_array(folder / "crops.npy", "uint8", (n, cams, r, r, 3)),
            offsets=load_array(folder / "offsets.npy", "float64", (n, 3)),
            labels=load_array(folder / "labels.npy", "float32", (n, cams)),
            success_tcp=np.asarray(load_array(folder / "success_tcp.npy", "float64", (3,))),
            attempts=int(meta["attempts"]),
            source=dict(meta["source"]),
            extras=extras,
            labels_from=str(meta.get("labels_from", "offsets")),
        )
    except (KeyError, TypeError, OSError, ValueError) as exc:
        raise DatasetError(f"{folder}: malformed insertion: {exc!r}") from None


class Dataset:
    """A read-only snapshot of a dataset directory; :meth:`refresh` moves it forward.

    Safe to use while a :class:`~vsdata.DatasetWriter` appends in another
    process: the snapshot lists only insertions whose write had completed.
    """

    def __init__(self, root: Path, info: DatasetInfo) -> None:
        """Use :meth:`open`."""
        self.root = root
        self.info = info
        self._manifest: dict[str, Any] = {}
        self._raw = b""
        self._cache: dict[str, Insertion] = {}
        self.refresh()

    @classmethod
    def open(cls, root: PathLike) -> Dataset:
        """Open the dataset at ``root`` (DatasetError if it is missing or not a dataset)."""
        path = Path(root)
        return cls(path, read_info(path))

    def refresh(self) -> None:
        """Re-read the manifest: insertions appended since become visible."""
        self._manifest, self._raw = read_manifest(self.root)

    @property
    def insertion_ids(self) -> list[str]:
        """Sorted ids of the insertions in this snapshot."""
        return sorted(self._manifest["insertions"])

    @property
    def splits(self) -> dict[str, list[str]]:
        """Named splits stored in the dataset (lists of insertion ids)."""
        return {k: list(v) for k, v in self._manifest["splits"].items()}

    def split(self, name: str) -> list[str]:
        """The ids of one named split (DatasetError naming the known splits otherwise)."""
        splits = self._manifest["splits"]
        if name not in splits:
            known = ", ".join(sorted(splits)) or "none; run vsdata split"
            raise DatasetError(f"{self.root}: no split {name!r} (known: {known})")
        return list(splits[name])

    def samples_per_insertion(self) -> dict[str, int]:
        """N of every insertion in the snapshot."""
        return {k: int(v["samples"]) for k, v in sorted(self._manifest["insertions"].items())}

    def num_samples(self) -> int:
        """Total number of samples in the snapshot."""
        return sum(int(v["samples"]) for v in self._manifest["insertions"].values())

    def insertion(self, insertion_id: str) -> Insertion:
        """One insertion of the snapshot, its arrays memory-mapped."""
        entries = self._manifest["insertions"]
        if insertion_id not in entries:
            raise DatasetError(f"{self.root}: no insertion {insertion_id!r} in this snapshot")
        cached = self._cache.get(insertion_id)
        if cached is None:
            cached = load_insertion(self.root, self.info, insertion_id, entries[insertion_id])
            self._cache[insertion_id] = cached
        return cached

    def __len__(self) -> int:
        return len(self._manifest["insertions"])

    def __repr__(self) -> str:
        return (
            f"Dataset({str(self.root)!r}, component={self.info.component!r},"
            f" insertions={len(self)}, samples={self.num_samples()})"
        )

    def __contains__(self, insertion_id: object) -> bool:
        return insertion_id in self._manifest["insertions"]

    def fingerprint(self) -> str:
        """sha256 of the manifest bytes: identifies the content (every file, the splits)."""
        return hashlib.sha256(self._raw).hexdigest()

    @property
    def manifest(self) -> dict[str, Any]:
        """The snapshot's manifest (parsed), read-only by convention."""
        return self._manifest

    def verify(self, progress: bool = False) -> list[str]:
        """Every problem found (schema, shapes, split disjointness, sha256), one line each."""
        from vsdata._verify import verify_dataset

        return verify_dataset(self.root, progress=progress)

    def samples(self, insertion_ids: Sequence[str] | None = None) -> SampleIndex:
        """A :class:`~vsdata.SampleIndex` over ``insertion_ids`` (default: the whole snapshot)."""
        from vsdata._loader import SampleIndex

        return SampleIndex(self, self.insertion_ids if insertion_ids is None else insertion_ids)

    def disk_size(self) -> int:
        """Bytes on disk of the dataset's files (temp files included)."""
        return sum(p.stat().st_size for p in self.root.rglob("*") if p.is_file())
