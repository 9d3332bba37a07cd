"""Exceptions of the data layer: one type per kind of problem, each with a precise message."""

from __future__ import annotations


class VsdataError(Exception):
    """Base of every error raised by :mod:`vsdata`; the CLI turns it into exit code 2."""


class CardError(VsdataError):
    """A component card is missing, malformed or fails validation."""

    def __init__(self, source: str, field: str, problem: str) -> None:
        self.source = source
        self.field = field
        self.problem = problem
        where = f"{source}: {field}: " if field else f"{source}: "
        super().__init__(where + problem)


class CalibrationError(VsdataError):
    """A camera calibration is malformed or physically impossible."""


class DatasetError(VsdataError):
    """A dataset directory is missing, malformed or inconsistent."""


class InsertionExistsError(DatasetError):
    """An insertion id is already present; datasets never overwrite an insertion."""


class SchemaError(DatasetError):
    """An array handed to the writer has the wrong shape, dtype or non-finite values."""


class SplitError(DatasetError):
    """A split request is impossible (bad ratios, unknown ids, overlapping splits)."""


class SourceError(VsdataError):
    """A dataset source is unknown or its input is unusable."""


class IncompleteBuildError(VsdataError):
    """A build stopped before it had every insertion asked for (its workers kept dying, too
    many insertions failed, the cluster went away).  Not bad input: what it committed is
    kept, the dataset at ``out`` is valid, and ``vsdata build ... --append`` continues it
    where ``resumable``.  The CLI prints one line and exits 1."""

    def __init__(self, message: str, out: object, *, resumable: bool = True) -> None:
        self.out = out
        self.resumable = resumable
        super().__init__(message)


class PerturbError(VsdataError):
    """A perturbation spec is malformed (unknown name, strength out of range) or its
    photographs are unusable (a folder with no readable image)."""


class FleetError(VsdataError):
    """Running on a Ray cluster is impossible as asked: Ray is not installed, the cluster
    cannot be reached, a worker lacks a card or cannot write a shared path, a bad worker
    count; or a torch.distributed launch failed."""


class PoseError(VsdataError):
    """A pose, rotation, camera or plane is malformed or impossible: NaN or inf, a matrix
    that is not a rotation, a plane that does not lie in front of the camera."""
