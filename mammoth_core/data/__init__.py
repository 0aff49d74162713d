"""Data sets: an in-memory train/test pair with a content hash, and built-in generators."""

from __future__ import annotations

from mammoth_core.data.dataset import Dataset, Modality

__all__ = ["Dataset", "Modality"]
