"""ANGEL: the Automatic Network Generator & EvaLuator."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from angel.export import LoadedNet

__version__ = "0.1.0"
__all__ = ["__version__", "load"]


def load(run: str, net: str | None = None, **kw: Any) -> LoadedNet:
    """A net of a run as a ``torch.nn.Module`` that runs from raw inputs, with its spec, curve,
    weight adjustments and the descriptor it came from: :func:`angel.export.load` (imported when
    called, so ``import angel`` stays light)."""
    from angel.export import load as _load

    return _load(run, net, **kw)
