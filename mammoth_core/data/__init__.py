"""Data sets: an in-memory train/test pair with a content hash, and built-in generators."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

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


def __getattr__(name: str) -> Any:
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(where), name)
    globals()[name] = value
    return value


__all__ = ["Dataset", "Modality", "make_edges"]
