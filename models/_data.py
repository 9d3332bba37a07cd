"""Training and evaluation data of the zoo: samples of chosen insertions, held in memory.

A sample is one TCP position of one insertion: the crops of every camera, their
labels ``y`` and the TCP offset.  Training treats each (sample, camera) crop as
one example; evaluation keeps the cameras of a sample together so the in-plane
error can be reconstructed by least squares.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from models.errors import TrainingError
from vsdata import Dataset, split_by_insertion
from vsdata.errors import VsdataError

TRUTH_EXTRA = "true_success_tcp"
"""Insertion extra with the simulator's truly centred TCP position (sim datasets only)."""


@dataclass(frozen=True)
class SampleSet:
    """Samples of some insertions, in memory (crops copied out of the memory maps)."""

    crops: NDArray[np.uint8]  # [S, cams, r, r, 3]
    labels: NDArray[np.float32]  # [S, cams]
    offsets: NDArray[np.float64]  # [S, 3]
    insertion_of: NDArray[np.int32]  # [S], index into insertion_ids
    insertion_ids: tuple[str, ...]
    # Simulator truth minus the search's success position, [S, 3]; NaN where not recorded.
    # Evaluation only: it never enters training.
    truth_shift: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.labels.shape[0])

    def subset(self, rows: NDArray[np.int64]) -> SampleSet:
        """The samples at ``rows`` (insertion ids kept)."""
        return SampleSet(
            self.crops[rows],
            self.labels[rows],
            self.offsets[rows],
            self.insertion_of[rows],
            self.insertion_ids,
            self.truth_shift[rows],
        )

    def concat(self, other: SampleSet) -> SampleSet:
        """These samples followed by ``other``'s."""
        shift = len(self.insertion_ids)
        return SampleSet(
            np.concatenate([self.crops, other.crops]),
            np.concatenate([self.labels, other.labels]),
            np.concatenate([self.offsets, other.offsets]),
            np.concatenate([self.insertion_of, other.insertion_of + shift]).astype(np.int32),
            self.insertion_ids + other.insertion_ids,
            np.concatenate([self.truth_shift, other.truth_shift]),
        )


def load_samples(dataset: Dataset, insertion_ids: Sequence[str]) -> SampleSet:
    """Every sample of ``insertion_ids`` (in that order) from ``dataset``'s snapshot."""
    info = dataset.info
    cams, r = info.n_cameras, info.resolution
    crops, labels, offsets, owner, truth = [], [], [], [], []
    try:
        for k, ident in enumerate(insertion_ids):
            ins = dataset.insertion(ident)
            crops.append(np.array(ins.crops, dtype=np.uint8))
            labels.append(np.array(ins.labels, dtype=np.float32))
            offsets.append(np.array(ins.offsets, dtype=np.float64))
            owner.append(np.full(len(labels[-1]), k, dtype=np.int32))
            shift = np.full(3, np.nan)
            if TRUTH_EXTRA in ins.extras:  # simulator truth, for evaluation only
                shift = np.asarray(ins.extras[TRUTH_EXTRA], np.float64) - ins.success_tcp
            truth.append(np.tile(shift, (len(labels[-1]), 1)))
    except VsdataError as exc:
        raise TrainingError(f"cannot read the dataset: {exc}") from None
    if not crops:
        return SampleSet(
            np.zeros((0, cams, r, r, 3), np.uint8),
            np.zeros((0, cams), np.float32),
            np.zeros((0, 3), np.float64),
            np.zeros(0, np.int32),
            (),
            np.zeros((0, 3), np.float64),
        )
    return SampleSet(
        np.concatenate(crops),
        np.concatenate(labels),
        np.concatenate(offsets),
        np.concatenate(owner),
        tuple(insertion_ids),
        np.concatenate(truth),
    )


@dataclass(frozen=True)
class SplitChoice:
    """Which insertions train, validate and test, and where that split came from."""

    train: list[str]
    val: list[str]
    test: list[str]
    source: str  # "stored" (the dataset's own split) or "derived (...)"


def choose_split(
    dataset: Dataset, val_fraction: float, seed: int, test_fraction: float = 0.0
) -> SplitChoice:
    """The dataset's stored insertion split, else a deterministic one by the fractions.

    A stored split needs a non-empty ``val``; insertions in no stored split
    join ``train`` unless a ``test`` split exists (then they stay out).  A stored
    split without ``test`` is kept as stored: the model then has no gate figure.
    Without a stored split, ``test_fraction`` of the insertions (at least one
    when positive) go to ``test``, ``val_fraction`` to ``val``.
    """
    ids = dataset.insertion_ids
    stored = dataset.splits
    if stored.get("val"):
        val = sorted(stored["val"])
        test = sorted(stored.get("test", []))
        held = set(val) | set(test)
        train = (
            sorted(stored["train"]) if stored.get("train") else [i for i in ids if i not in held]
        )
        source = "stored"
    else:
        need = 3 if test_fraction > 0 else 2
        if len(ids) < need:
            parts = "train, val and test" if need == 3 else "train and val"
            raise TrainingError(
                f"{dataset.root}: {len(ids)} insertion(s); the insertion split needs at least"
                f" {need} ({parts})"
            )
        try:
            split = split_by_insertion(ids, val=val_fraction, test=test_fraction, seed=seed)
        except VsdataError as exc:
            raise TrainingError(f"cannot split {dataset.root} by insertion: {exc}") from None
        train, val, test = split["train"], split["val"], split.get("test", [])
        source = (
            f"derived (no stored split; val_fraction={val_fraction},"
            f" test_fraction={test_fraction}, seed={seed})"
        )
    if not train:
        raise TrainingError(f"{dataset.root}: the split leaves no insertion for training")
    return SplitChoice(train, val, test, source)


def joins_training(insertion_id: str, dataset: Dataset, known: set[str]) -> bool:
    """Whether an insertion appended during training may join the training set.

    Validation stays fixed for a run (early stopping compares like with like),
    so a new insertion trains unless the dataset's stored split holds it out.
    """
    if insertion_id in known:
        return False
    held = set(dataset.splits.get("val", [])) | set(dataset.splits.get("test", []))
    return insertion_id not in held


def leaky_rows(n: int, fraction: float, seed: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """A random (leaky) split of ``n`` samples: rows of train and of val."""
    rng = np.random.default_rng(int(hashlib.sha256(f"leaky:{seed}".encode()).hexdigest()[:8], 16))
    order = rng.permutation(n).astype(np.int64)
    n_val = max(1, round(fraction * n))
    return np.sort(order[n_val:]), np.sort(order[:n_val])
