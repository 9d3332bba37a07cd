"""Reading a dataset's files, checked: the top-level manifest's shape and version, and an
array's dtype and shape (memory-mapped).  The reader, the loader and ``verify`` all read
through these."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from vsdata._info import check_version
from vsdata.errors import DatasetError


def parse_manifest(raw: bytes, where: str) -> dict[str, Any]:
    """Parse and shape-check the top-level manifest."""
    try:
        manifest = json.loads(raw)
    except ValueError as exc:
        raise DatasetError(f"{where}: unreadable manifest: {exc}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != "pegvs-dataset":
        raise DatasetError(f"{where}: not a pegvs-dataset manifest")
    check_version(str(manifest.get("version")), where)
    for key, kind in (("info", dict), ("insertions", dict), ("splits", dict)):
        if not isinstance(manifest.get(key), kind):
            raise DatasetError(f"{where}: field {key!r} missing or not an object")
    for ident, entry in manifest["insertions"].items():
        if (
            not isinstance(entry, dict)
            or not isinstance(entry.get("manifest_sha256"), str)
            or not isinstance(entry.get("samples"), int)
        ):
            raise DatasetError(f"{where}: insertion {ident!r}: malformed entry")
    return manifest


def load_array(path: Path, dtype: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """``np.load(mmap_mode="r")`` with a dtype/shape check (``None`` matches any length)."""
    try:
        array = np.load(path, mmap_mode="r", allow_pickle=False)
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing") from None
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: not a readable .npy array: {exc}") from None
    if str(array.dtype) != dtype:
        raise DatasetError(f"{path}: dtype {array.dtype}, expected {dtype}")
    if len(array.shape) != len(shape) or any(
        want is not None and got != want for got, want in zip(array.shape, shape, strict=False)
    ):
        expected = tuple("N" if s is None else s for s in shape)
        raise DatasetError(f"{path}: shape {array.shape}, expected {expected}")
    return array
