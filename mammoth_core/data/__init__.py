"""Data sets: an in-memory train/test pair with a content hash, and built-in generators."""

from __future__ import annotations

from typing import TYPE_CHECKING

from mammoth_core._lazy import attributes

if TYPE_CHECKING:
    from mammoth_core.data.dataset import Dataset, Modality
    from mammoth_core.data.edges import make_edges

# Names load on first use (PEP 562), so that importing the package (or a light module of it)
# does not import torch.
_WHERE: dict[str, str] = {
    "Dataset": "mammoth_core.data.dataset",
    "Modality": "mammoth_core.data.dataset",
    "make_edges": "mammoth_core.data.edges",
}


__getattr__ = attributes(__name__, _WHERE)


__all__ = ["Dataset", "Modality", "make_edges"]
