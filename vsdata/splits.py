"""Splits by insertion: every sample of one insertion lands in the same split, never in two.

:func:`split_by_insertion` is deterministic for a seed and independent of the
order of the ids given: each id gets a key ``sha256(f"{seed}:{id}")``, ids are
ordered by key and the first ones go to test, the next to val, the rest to
train.  Appending insertions to a dataset therefore moves few old ones.
"""

from __future__ import annotations

import hashlib
import math
import re
from collections.abc import Collection, Iterable, Mapping

from vsdata.errors import SplitError

_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]{0,63}$")


def _count(n: int, fraction: float, name: str) -> int:
    if not isinstance(fraction, int | float) or isinstance(fraction, bool):
        raise SplitError(f"{name}: expected a fraction, got {fraction!r}")
    if not math.isfinite(fraction) or not 0.0 <= fraction < 1.0:
        raise SplitError(f"{name}: must lie in [0, 1), got {fraction}")
    if fraction == 0.0:
        return 0
    return max(1, round(fraction * n))


def split_sizes(n: int, *, val: float, test: float = 0.0) -> tuple[int, int, int]:
    """``(train, val, test)`` insertion counts that :func:`split_by_insertion` gives ``n`` ids.

    A positive ratio gets ``max(1, round(ratio * n))`` insertions; train must keep
    at least one, else :class:`SplitError`.
    """
    n_val, n_test = _count(n, val, "val"), _count(n, test, "test")
    if n_val + n_test >= n:
        raise SplitError(
            f"{n} insertions cannot give {n_val} val + {n_test} test and keep one for train"
        )
    return n - n_val - n_test, n_val, n_test


def split_by_insertion(
    ids: Iterable[str], *, val: float, test: float = 0.0, seed: int = 0
) -> dict[str, list[str]]:
    """Deterministic train/val/test split of insertion ids by ratio (each split sorted).

    A positive ratio gets at least one insertion; train must keep at least one.
    """
    given = list(ids)
    unique = sorted(set(given))
    if len(unique) != len(given):
        raise SplitError("ids: contain duplicates")
    _, n_val, n_test = split_sizes(len(unique), val=val, test=test)
    order = sorted(unique, key=lambda i: hashlib.sha256(f"{seed}:{i}".encode()).hexdigest())
    out = {
        "train": sorted(order[n_test + n_val :]),
        "val": sorted(order[n_test : n_test + n_val]),
    }
    if n_test:
        out["test"] = sorted(order[:n_test])
    return out


def split_by_ids(
    ids: Iterable[str], *, val: Iterable[str], test: Iterable[str] = ()
) -> dict[str, list[str]]:
    """Explicit split: ``val`` and ``test`` as given, every other id to train."""
    everything = sorted(set(ids))
    val_ids, test_ids = sorted(set(val)), sorted(set(test))
    splits = {"train": [], "val": val_ids, **({"test": test_ids} if test_ids else {})}
    held = set(val_ids) | set(test_ids)
    splits["train"] = [i for i in everything if i not in held]
    check_splits(splits, everything)
    if not splits["train"]:
        raise SplitError("no insertion left for train")
    return splits


def check_splits(splits: object, known: Collection[str]) -> dict[str, list[str]]:
    """Validate named splits against the known ids: names, unknown ids, duplicates, overlaps."""
    if not isinstance(splits, Mapping):
        raise SplitError(f"splits: expected a mapping of name -> ids, got {type(splits).__name__}")
    seen: dict[str, str] = {}
    clean: dict[str, list[str]] = {}
    for name, members in splits.items():
        if not isinstance(name, str) or not _NAME.match(name):
            raise SplitError(f"split name {name!r}: use letters, digits, '_' or '-'")
        if isinstance(members, str) or not isinstance(members, Iterable):
            raise SplitError(f"split {name!r}: expected a list of insertion ids")
        members = list(members)
        for ident in members:
            if not isinstance(ident, str):
                raise SplitError(f"split {name!r}: id {ident!r} is not a string")
            if ident not in known:
                raise SplitError(f"split {name!r}: unknown insertion id {ident!r}")
            if ident in seen:
                where = "twice" if seen[ident] == name else f"also in split {seen[ident]!r}"
                raise SplitError(
                    f"split {name!r}: insertion {ident!r} {where}; splits are disjoint"
                )
            seen[ident] = name
        clean[name] = sorted(members)
    return clean
