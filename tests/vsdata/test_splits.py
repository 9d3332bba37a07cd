"""Splits by insertion: deterministic, disjoint, covering, stored; by ratio and by explicit ids."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.vsdata._fixtures import assert_clean_error, run_cli, tree, write_dataset
from vsdata import Dataset, SplitError, load_card, split_by_ids, split_by_insertion
from vsdata.splits import split_sizes

IDS = [f"ins{k:03d}" for k in range(10)]


def test_paper_default_is_eight_two() -> None:
    splits = split_by_insertion(IDS, val=0.2, seed=0)
    assert len(splits["train"]) == 8 and len(splits["val"]) == 2 and "test" not in splits
    assert sorted(splits["train"] + splits["val"]) == IDS


def test_deterministic_and_order_independent() -> None:
    a = split_by_insertion(IDS, val=0.2, test=0.1, seed=5)
    b = split_by_insertion(list(reversed(IDS)), val=0.2, test=0.1, seed=5)
    assert a == b
    others = {tuple(split_by_insertion(IDS, val=0.2, seed=s)["val"]) for s in range(20)}
    assert len(others) > 5  # the seed matters


# (train, val, test) for n ids, worked out by hand from "a positive ratio gets
# max(1, round(ratio * n)) insertions, train keeps at least one" (round: half to even);
# None: no such split.
SIZES = {
    (0.2, 0.0): {2: (1, 1, 0), 3: (2, 1, 0), 7: (6, 1, 0), 10: (8, 2, 0), 41: (33, 8, 0)},
    (0.1, 0.1): {2: None, 3: (1, 1, 1), 7: (5, 1, 1), 10: (8, 1, 1), 41: (33, 4, 4)},
    (0.5, 0.3): {2: None, 3: None, 7: (1, 4, 2), 10: (2, 5, 3), 41: (9, 20, 12)},
    (0.01, 0.0): {2: (1, 1, 0), 3: (2, 1, 0), 7: (6, 1, 0), 10: (9, 1, 0), 41: (40, 1, 0)},
}
CASES = [(n, val, test, sizes) for (val, test), by_n in SIZES.items() for n, sizes in by_n.items()]


@pytest.mark.parametrize(("n", "val", "test", "sizes"), CASES)
def test_disjoint_and_covering(
    n: int, val: float, test: float, sizes: tuple[int, int, int] | None
) -> None:
    ids = [f"i{k}" for k in range(n)]
    if sizes is None:
        with pytest.raises(SplitError, match="keep one for train"):
            split_sizes(n, val=val, test=test)
        with pytest.raises(SplitError, match="keep one for train"):
            split_by_insertion(ids, val=val, test=test, seed=0)
        return
    assert split_sizes(n, val=val, test=test) == sizes
    for seed in range(5):
        splits = split_by_insertion(ids, val=val, test=test, seed=seed)
        got = tuple(len(splits.get(name, [])) for name in ("train", "val", "test"))
        assert got == sizes
        assert ("test" in splits) is (test > 0)
        members = [i for part in splits.values() for i in part]
        assert sorted(members) == sorted(ids) and len(set(members)) == n


@pytest.mark.parametrize(
    ("card", "sizes"),
    [
        ("LED", (13, 4, 3)),
        ("C1", (13, 4, 3)),
        ("C2", (13, 4, 3)),
        ("PH", (14, 4, 2)),
        ("DSUB", (35, 10, 5)),
    ],
)
def test_the_cards_default_collections_hold_out_two_test_insertions(
    card: str, sizes: tuple[int, int, int]
) -> None:
    """Each card's default collection splits as its comment says, with >= 2 test insertions
    (one insertion's samples share one plant variation: one test insertion is one draw)."""
    c = load_card(card)
    n = c.collection.insertions
    got = split_sizes(n, val=c.training.val_fraction, test=c.training.test_fraction)
    assert got == sizes and got[2] >= 2


def test_appending_moves_few_insertions() -> None:
    before = split_by_insertion(IDS, val=0.2, seed=1)
    after = split_by_insertion(
        [*IDS, "ins010", "ins011", "ins012", "ins013", "ins014"], val=0.2, seed=1
    )
    kept = set(before["train"]) & set(after["train"])
    assert len(kept) >= 6  # keyed by a hash of the id, not by position


def test_bad_ratios() -> None:
    with pytest.raises(SplitError, match=r"val: must lie in \[0, 1\)"):
        split_by_insertion(IDS, val=1.0)
    with pytest.raises(SplitError, match="keep one for train"):
        split_by_insertion(IDS[:2], val=0.5, test=0.5)
    with pytest.raises(SplitError, match="duplicates"):
        split_by_insertion(["a", "a", "b"], val=0.5)


def test_explicit_ids() -> None:
    splits = split_by_ids(IDS, val=["ins003"], test=["ins007", "ins008"])
    assert splits["val"] == ["ins003"] and splits["test"] == ["ins007", "ins008"]
    assert len(splits["train"]) == 7
    with pytest.raises(SplitError, match="unknown insertion id 'nope'"):
        split_by_ids(IDS, val=["nope"])
    with pytest.raises(SplitError, match="'ins003' also in split 'val'"):
        split_by_ids(IDS, val=["ins003"], test=["ins003"])


def test_cli_split_by_ratio_and_ids(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "ds", insertions=5, samples=3)
    proc = run_cli("split", root, "--val", "0.2", "--seed", "3")
    assert proc.returncode == 0, proc.stderr
    assert "train 4 (12 samples), val 1 (3 samples)" in proc.stdout
    ds = Dataset.open(root)
    assert ds.splits == split_by_insertion(ds.insertion_ids, val=0.2, seed=3)
    assert ds.verify() == []
    proc = run_cli("split", root, "--val-ids", "ins000,ins001", "--test-ids", "ins004", "--json")
    assert proc.returncode == 0, proc.stderr
    ds.refresh()
    assert ds.splits == {
        "train": ["ins002", "ins003"],
        "val": ["ins000", "ins001"],
        "test": ["ins004"],
    }


def test_cli_split_bad_input_changes_nothing(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "ds", insertions=3, samples=2)
    before = tree(root)
    for args, needle in [
        (["--val", "1.5"], "val: must lie in [0, 1)"),
        (["--val-ids", "nope"], "unknown insertion id 'nope'"),
        (["--val-ids", "ins000", "--test-ids", "ins000"], "splits are disjoint"),
        (["--val", "0.9", "--test", "0.5"], "keep one for train"),
        (["--val", "0.2", "--val-ids", "ins000"], "either --val/--test fractions or"),
        ([], "--val (a fraction) or --val-ids is required"),
        (["--val", "abc"], "invalid float value"),
    ]:
        assert_clean_error(run_cli("split", root, *args), needle)
    assert tree(root) == before
