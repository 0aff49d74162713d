"""Data sets: an in-memory train/test pair with a content hash, and built-in generators."""

from __future__ import annotations

from mammoth_core.data.dataset import Dataset, Modality
from mammoth_core.data.edges import make_edges

__all__ = ["Dataset", "Modality", "make_edges"]
