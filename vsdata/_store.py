"""On-disk layout of a dataset and the file primitives that make its writes atomic.

Layout::

    DIR/
      info.json                      dataset metadata (DatasetInfo), written once
      manifest.json                  the index: info.json's sha256, every complete insertion
                                     (with the sha256 of its own manifest) and the splits;
                                     replaced atomically (os.replace), so it is the snapshot
      insertions/<id>/               one immutable group per insertion
          crops.npy offsets.npy labels.npy success_tcp.npy [extra.<name>.npy]
          meta.json                  attempts, source, samples, extras
          manifest.json              sha256 + size of every file above, written last
      .tmp/                          insertions in flight (ignored by readers)
      .writer.lock                   flock held by the one writer

An insertion becomes visible only when the top-level manifest lists it, and it
is listed only after its directory was renamed into place with its own
manifest inside.  Readers never see a half-written insertion; a killed writer
leaves at most a directory under ``.tmp`` or an unlisted complete insertion,
which the next :meth:`DatasetWriter.open` adopts.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import secrets
from pathlib import Path
from typing import Any

from vsdata.errors import DatasetError, SchemaError

INFO = "info.json"
MANIFEST = "manifest.json"
INSERTIONS = "insertions"
TMP = ".tmp"
LOCK = ".writer.lock"
META = "meta.json"
ARRAYS = ("crops", "offsets", "labels", "success_tcp")
EXTRA_PREFIX = "extra."

_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")
_EXTRA = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,63}$")


def check_insertion_id(insertion_id: object) -> str:
    """An insertion id is a file-name-safe string: letters, digits, ``.``, ``_``, ``-``."""
    if not isinstance(insertion_id, str) or not _ID.match(insertion_id):
        raise SchemaError(
            f"insertion id {insertion_id!r}: use 1-128 letters, digits, '.', '_' or '-',"
            " starting with a letter or digit"
        )
    return insertion_id


def check_extra_name(name: object) -> str:
    """An extra array's name is an identifier (it becomes ``extra.<name>.npy``)."""
    if not isinstance(name, str) or not _EXTRA.match(name):
        raise SchemaError(f"extras: name {name!r} must be an identifier (letters, digits, '_')")
    return name


def sha256_file(path: Path, chunk: int = 1 << 22) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def fsync_dir(path: Path) -> None:
    """Make a rename or a new entry in ``path`` durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def canonical_json(data: Any) -> bytes:
    """Deterministic JSON bytes (sorted keys, no NaN), so equal content has equal sha256."""
    return (json.dumps(data, sort_keys=True, indent=1, allow_nan=False) + "\n").encode()


def write_atomic(path: Path, payload: bytes) -> None:
    """Write ``payload`` to ``path`` via a temp file in the same folder, fsync and os.replace."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(payload)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def read_json(path: Path, what: str) -> Any:
    """Parse a JSON file, turning every failure into one :class:`DatasetError` line."""
    try:
        return json.loads(path.read_bytes())
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing ({what})") from None
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: unreadable {what}: {exc}") from None


def file_entry(path: Path) -> dict[str, Any]:
    """The manifest entry of one file: its sha256 and size."""
    return {"sha256": sha256_file(path), "size": path.stat().st_size}


def empty_manifest(info_entry: dict[str, Any]) -> dict[str, Any]:
    """The manifest of a dataset with no insertion and no split."""
    from vsdata._info import FORMAT_NAME, FORMAT_VERSION

    return {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "info": info_entry,
        "insertions": {},
        "splits": {},
    }
