"""Exceptions of the model zoo; the ``vszoo`` CLI turns each into one line and exit code 2."""

from __future__ import annotations


class ModelsError(Exception):
    """Base of every error raised by :mod:`models`."""


class ArchitectureError(ModelsError):
    """An architecture name is unknown or its options are invalid."""


class CheckpointError(ModelsError):
    """A pretrained (torchvision-format) checkpoint cannot be read or does not fit the backbone."""


class TrainingError(ModelsError):
    """Training cannot run on the given data or settings (no split, too few samples, bad config)."""


class InputError(ModelsError):
    """Crops handed to a regressor have the wrong dtype, shape or resolution."""


class RegistryError(ModelsError):
    """A registry directory is missing, malformed or an operation on it is impossible."""


class ModelRefError(RegistryError):
    """A model reference (``LED``, ``LED@deployed``, ``LED/3``) is malformed or names nothing."""


class IntegrityError(RegistryError):
    """A stored artifact is missing, truncated or its sha256 differs from the manifest."""


class GateError(RegistryError):
    """A version fails the deploy gate (its test error is not below the card's threshold, or it
    has no test figure)."""


class ExportError(ModelsError):
    """A model cannot be exported to the requested form (or the form needs a missing package)."""


class TaskError(ModelsError):
    """A model of one task used as the other: a pose model where an in-plane regressor is
    wanted, or the reverse (also a dataset of the other task)."""
