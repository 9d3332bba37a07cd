"""Exceptions of the model zoo; the ``vszoo`` CLI turns each into one line and exit code 2."""

from __future__ import annotations


class ModelsError(Exception):
    """Base of every error raised by :mod:`models`."""
