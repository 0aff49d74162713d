"""Worker-side processes: the worker daemon, the Trainer child, availability policies."""

from __future__ import annotations

__all__: list[str] = []
