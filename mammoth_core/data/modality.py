"""A named block of input columns: what a data set's header says without its data (no torch)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Modality"]


@dataclass(frozen=True)
class Modality:
    """A named block of input columns, e.g. ``Modality("range", 1024)``."""

    name: str
    width: int
