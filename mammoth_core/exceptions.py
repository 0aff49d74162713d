"""Errors raised by mammoth_core. Bad input gets one of these, never a crash deep in training.

::

    MammothError
    ├── SpecError          an impossible network or training configuration
    ├── DataError          a data set with the wrong shape, NaNs, overlapping train/test, ...
    └── CheckpointError    a checkpoint that is missing, corrupt, or for another net
"""

from __future__ import annotations

__all__ = ["MammothError", "SpecError", "DataError", "CheckpointError"]


class MammothError(Exception):
    """Base of every error mammoth_core raises on purpose."""


class SpecError(MammothError, ValueError):
    """A network or training configuration that cannot be trained."""


class DataError(MammothError, ValueError):
    """A data set that cannot be trained on. Names the source, the array and the problem."""

    def __init__(self, problem: str, *, source: str | None = None, array: str | None = None):
        self.problem = problem
        self.source = source
        self.array = array
        where = ": ".join(p for p in (source, array) if p)
        super().__init__(f"{where}: {problem}" if where else problem)


class CheckpointError(MammothError):
    """A checkpoint that cannot be used."""
