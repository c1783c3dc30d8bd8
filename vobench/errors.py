"""Exception types raised by vobench.

Every error that bad input can cause is a subclass of :class:`VobenchError`, so the CLI can
turn it into one readable line (exit code 2) and a library user can catch a specific kind.
"""

from __future__ import annotations

__all__ = [
    "VobenchError",
    "FileFormatError",
    "TrajectoryError",
    "GeometryError",
    "AssociationError",
    "AlignmentError",
    "MetricError",
    "DataError",
    "ConfigError",
    "CheckpointError",
]


class VobenchError(Exception):
    """Base class of every error vobench raises on bad input."""


class FileFormatError(VobenchError):
    """A file does not follow its format; the message names the file, the line and what was expected."""

    def __init__(self, path, line: int | None, message: str):
        self.path = str(path)
        self.line = line
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")


class TrajectoryError(VobenchError):
    """A trajectory is malformed: non-finite values, non-orthonormal rotations, bad timestamps."""


class GeometryError(VobenchError):
    """A geometric operation got input outside its domain (e.g. not a rotation matrix)."""


class AssociationError(VobenchError):
    """Two trajectories could not be associated (no timestamps match, or counts differ)."""


class AmbiguousAssociationError(AssociationError):
    """A timestamp lies within the tolerance of two frames, or a frame is matched twice."""


class AlignmentError(VobenchError):
    """An alignment is impossible (too few poses, degenerate point configuration)."""


class MetricError(VobenchError):
    """A metric cannot be computed (empty pair list, unknown relation or unit)."""


class DataError(VobenchError):
    """A dataset folder is missing a table, a file or a reference, or holds a broken record."""


class ConfigError(VobenchError):
    """A configuration value or name is invalid."""


class CheckpointError(VobenchError):
    """A checkpoint is missing, corrupt or belongs to another method or configuration."""


class ConfigChangedError(CheckpointError):
    """A run folder's ``last.pt`` was trained with another config than the one asked to resume it.

    ``run_dir`` is that folder: ``vobench benchmark`` moves it aside and trains afresh (a changed
    preset), where ``vobench train --resume`` reports it.
    """

    def __init__(self, message: str, run_dir):
        super().__init__(message)
        self.run_dir = run_dir
