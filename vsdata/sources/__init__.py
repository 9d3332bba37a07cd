"""Dataset sources for ``vsdata build --source NAME``, found through entry points.

Packages register a source under the entry-point group ``pegvs.sources``
(``name = "module:Class"``); vsdata lists them without importing them, and
imports one only when it is selected, so a source whose package is missing or
broken is an error for that source alone.  The built-in ``pngdir`` source is
available even where the distribution's metadata is not installed.
"""

from __future__ import annotations

import argparse
import importlib
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from vsdata.errors import SourceError

ENTRY_POINT_GROUP = "pegvs.sources"
BUILTIN: dict[str, str] = {"pngdir": "vsdata.sources.pngdir:PngDirSource"}


@runtime_checkable
class Source(Protocol):
    """What ``vsdata build`` needs of a source."""

    name: str
    help: str

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        """Add the source's own options to the ``vsdata build`` parser."""

    def build(self, args: argparse.Namespace, out: Path, progress: bool) -> dict[str, Any]:
        """Write the dataset at ``out`` with :class:`vsdata.DatasetWriter`; return a JSON summary.

        Bad input raises a :class:`vsdata.errors.VsdataError` (the CLI exits 2
        and removes what it created at ``out``).
        """


@dataclass(frozen=True)
class SourceEntry:
    """A registered source, not yet imported."""

    name: str
    target: str  # "module:attribute"

    def load(self) -> Source:
        """Import the source; failures become one :class:`SourceError` naming the source."""
        module_name, _, attr = self.target.partition(":")
        try:
            obj: Any = importlib.import_module(module_name)
            for part in attr.split(".") if attr else []:
                obj = getattr(obj, part)
        except Exception as exc:  # any import-time failure of a third-party source
            raise SourceError(
                f"source {self.name!r} ({self.target}) cannot be loaded:"
                f" {type(exc).__name__}: {exc}"
            ) from None
        source = obj() if isinstance(obj, type) else obj
        if not isinstance(source, Source):
            raise SourceError(
                f"source {self.name!r} ({self.target}) lacks name/help/add_arguments/build"
            )
        return source


def registered_sources() -> dict[str, SourceEntry]:
    """Every registered source by name (entry points, plus the built-in ones), none imported."""
    found = {name: SourceEntry(name, target) for name, target in BUILTIN.items()}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        found[ep.name] = SourceEntry(ep.name, ep.value)
    return dict(sorted(found.items()))


def load_source(name: str) -> Source:
    """The source registered as ``name`` (:class:`SourceError` if unknown or not loadable)."""
    sources = registered_sources()
    if name not in sources:
        raise SourceError(f"unknown source {name!r} (available: {', '.join(sources) or 'none'})")
    return sources[name].load()


def describe_sources() -> list[tuple[str, str]]:
    """``(name, help)`` of every registered source; an unloadable one says why instead."""
    out = []
    for name, entry in registered_sources().items():
        try:
            out.append((name, entry.load().help))
        except SourceError as exc:
            out.append((name, f"(unavailable: {exc})"))
    return out


__all__ = [
    "ENTRY_POINT_GROUP",
    "Source",
    "SourceEntry",
    "describe_sources",
    "load_source",
    "registered_sources",
]
