"""SampleIndex: global sample indices -> (insertion, row), batches equal to direct reads."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from tests.vsdata._fixtures import write_dataset
from vsdata import Dataset, DatasetError, SampleIndex


@pytest.fixture
def dataset(tmp_path: Path) -> Dataset:
    return Dataset.open(write_dataset(tmp_path / "ds", insertions=4, samples=7))


def test_index_maps_to_insertion_rows(dataset: Dataset) -> None:
    index = dataset.samples()
    assert isinstance(index, SampleIndex) and len(index) == 28
    ins, rows = index.locate([0, 6, 7, 27, -1])
    assert ins.tolist() == [0, 0, 1, 3, 3] and rows.tolist() == [0, 6, 0, 6, 6]
    assert index.labels.shape == (28, 2) and index.labels.dtype == np.float32
    assert index.offsets.shape == (28, 3)
    np.testing.assert_array_equal(index.labels[7:14], dataset.insertion("ins001").labels)


def test_batch_equals_direct_reads(dataset: Dataset) -> None:
    index = dataset.samples()
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(index), 64)
    crops, labels = index.batch(idx)
    assert crops.shape == (64, 2, 16, 16, 3) and crops.dtype == np.uint8
    for k, i in enumerate(idx):
        ident = index.insertion_ids[index.insertion_of[i]]
        row = index.row_of[i]
        np.testing.assert_array_equal(crops[k], dataset.insertion(ident).crops[row])
        np.testing.assert_array_equal(labels[k], dataset.insertion(ident).labels[row])
    out = np.empty_like(crops)
    assert index.crops(idx, out=out) is out


def test_subset_of_insertions_in_given_order(dataset: Dataset) -> None:
    index = dataset.samples(["ins003", "ins001"])
    assert index.insertion_ids == ("ins003", "ins001") and len(index) == 14
    np.testing.assert_array_equal(index.crops([7])[0], dataset.insertion("ins001").crops[0])


def test_epoch_covers_every_sample_once(dataset: Dataset) -> None:
    index = dataset.samples()
    seen = np.concatenate([idx for idx, _, _ in index.batches(5, shuffle=True, seed=1)])
    assert sorted(seen.tolist()) == list(range(28))
    first = [idx.tolist() for idx, _, _ in index.batches(5, seed=1)]
    again = [idx.tolist() for idx, _, _ in index.batches(5, seed=1)]
    assert first == again
    assert sum(len(i) for i, _, _ in index.batches(5, drop_last=True)) == 25


def test_pickles_by_path(dataset: Dataset) -> None:
    index = dataset.samples()
    before = index.crops([3, 20])
    clone = pickle.loads(pickle.dumps(index))
    assert len(pickle.dumps(index)) < 20_000  # no pixels in the pickle
    np.testing.assert_array_equal(clone.crops([3, 20]), before)


def test_bad_indices(dataset: Dataset) -> None:
    index = dataset.samples()
    with pytest.raises(DatasetError, match="out of range for 28 samples"):
        index.crops([28])
    with pytest.raises(DatasetError, match="1-d integer array"):
        index.crops(np.array([0.5]))
    with pytest.raises(DatasetError, match="duplicates"):
        dataset.samples(["ins000", "ins000"])
    with pytest.raises(DatasetError, match="no insertion 'zzz'"):
        dataset.samples(["zzz"])
