"""Training batches from a dataset: global sample indices -> (insertion, row), gathered fast.

``SampleIndex`` keeps the small arrays (labels, offsets) in memory and copies
each requested sample's crops (one contiguous block) from the insertions'
read-only memory maps straight into one preallocated batch array.  On these
machines that beat ``os.preadv`` per sample, warm and cold (bench/loader.py).
It pickles by path (the maps are reopened lazily), so it can be handed to
``torch.utils.data.DataLoader`` workers under any start method.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vsdata import _store
from vsdata._files import load_array
from vsdata.errors import DatasetError

if TYPE_CHECKING:
    from vsdata._reader import Dataset


class SampleIndex:
    """Samples of a fixed list of insertions, addressed by a global index ``0 .. len-1``.

    Sample ``i`` is row ``row_of[i]`` of insertion ``insertion_ids[insertion_of[i]]``;
    insertions come in the order given, rows in stored order.
    """

    def __init__(self, dataset: Dataset, insertion_ids: Sequence[str]) -> None:
        """Build the index for ``insertion_ids`` of ``dataset``'s snapshot."""
        ids = list(insertion_ids)
        if len(set(ids)) != len(ids):
            raise DatasetError("SampleIndex: insertion ids contain duplicates")
        info = dataset.info
        self.root: Path = dataset.root
        self.insertion_ids: tuple[str, ...] = tuple(ids)
        self.n_cameras = info.n_cameras
        self.resolution = info.resolution
        counts, labels, offsets = [], [], []
        for ident in ids:
            ins = dataset.insertion(ident)
            counts.append(ins.num_samples)
            labels.append(np.asarray(ins.labels))
            offsets.append(np.asarray(ins.offsets))
        self.counts: NDArray[np.int64] = np.asarray(counts, dtype=np.int64)
        self.starts: NDArray[np.int64] = np.concatenate([[0], np.cumsum(self.counts)]).astype(
            np.int64
        )
        total = int(self.starts[-1])
        cams, r = self.n_cameras, self.resolution
        self.labels: NDArray[np.float32] = (
            np.concatenate(labels) if labels else np.zeros((0, cams), np.float32)
        )
        self.offsets: NDArray[np.float64] = (
            np.concatenate(offsets) if offsets else np.zeros((0, 3), np.float64)
        )
        self.insertion_of: NDArray[np.int32] = np.repeat(
            np.arange(len(ids), dtype=np.int32), self.counts
        )
        self.row_of: NDArray[np.int64] = (
            np.arange(total, dtype=np.int64) - self.starts[self.insertion_of]
        )
        self.sample_shape: tuple[int, ...] = (cams, r, r, 3)
        self.sample_bytes = cams * r * r * 3
        self._maps: list[np.ndarray] | None = None

    # --- memory maps (opened lazily, per process) ----------------------------------
    def _open(self) -> list[np.ndarray]:
        if self._maps is None:
            folder = self.root / _store.INSERTIONS
            maps = []
            for ident, n in zip(self.insertion_ids, self.counts, strict=True):
                crops = load_array(
                    folder / ident / "crops.npy", "uint8", (int(n), *self.sample_shape)
                )
                # a plain ndarray view of the map: indexing it is ~10x cheaper than np.memmap's
                maps.append(np.asarray(crops))
            self._maps = maps
        return self._maps

    def close(self) -> None:
        """Drop the memory maps (reopened on the next read)."""
        self._maps = None

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_maps"] = None
        return state

    def __len__(self) -> int:
        return int(self.starts[-1])

    # --- reading ------------------------------------------------------------------
    def locate(self, indices: ArrayLike) -> tuple[NDArray[np.int32], NDArray[np.int64]]:
        """``(insertion position, row)`` of global sample indices."""
        idx = self._check(indices)
        return self.insertion_of[idx], self.row_of[idx]

    def crops(self, indices: ArrayLike, out: NDArray[np.uint8] | None = None) -> NDArray[np.uint8]:
        """Crops ``uint8 [B, cams, r, r, 3]`` of the samples ``indices`` (in that order)."""
        idx = self._check(indices)
        shape = (len(idx), *self.sample_shape)
        if out is None:
            out = np.empty(shape, dtype=np.uint8)
        elif out.shape != shape or out.dtype != np.uint8 or not out.flags.c_contiguous:
            raise DatasetError(f"SampleIndex.crops: out must be C-contiguous uint8 {shape}")
        maps = self._open()
        ins = self.insertion_of[idx].tolist()
        rows = self.row_of[idx].tolist()
        for k in range(len(ins)):
            out[k] = maps[ins[k]][rows[k]]
        return out

    def batch(self, indices: ArrayLike) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        """``(crops [B, cams, r, r, 3] uint8, labels [B, cams] float32)`` of ``indices``."""
        idx = self._check(indices)
        return self.crops(idx), self.labels[idx]

    def batches(
        self, batch_size: int, *, shuffle: bool = True, seed: int = 0, drop_last: bool = False
    ) -> Iterator[tuple[NDArray[np.int64], NDArray[np.uint8], NDArray[np.float32]]]:
        """One epoch of ``(indices, crops, labels)`` batches, shuffled with ``seed``."""
        if batch_size < 1:
            raise DatasetError(f"batch_size must be positive, got {batch_size}")
        order = np.arange(len(self), dtype=np.int64)
        if shuffle:
            np.random.default_rng(seed).shuffle(order)
        stop = len(order) - (len(order) % batch_size if drop_last else 0)
        for begin in range(0, stop, batch_size):
            idx = order[begin : begin + batch_size]
            crops, labels = self.batch(idx)
            yield idx, crops, labels

    def _check(self, indices: ArrayLike) -> NDArray[np.int64]:
        idx = np.asarray(indices)
        if idx.ndim == 0:
            idx = idx[None]
        if idx.ndim != 1 or (idx.size and idx.dtype.kind not in "iu"):
            raise DatasetError(
                f"sample indices must be a 1-d integer array, got {idx.dtype} {idx.shape}"
            )
        idx = idx.astype(np.int64, copy=False)
        n = len(self)
        if idx.size and (idx.min() < -n or idx.max() >= n):
            raise DatasetError(f"sample index out of range for {n} samples")
        out: NDArray[np.int64] = np.where(idx < 0, idx + n, idx)
        return out
