"""Running a trained MLP: the forward pass from raw inputs, and its hidden activations.

Weights are ``(out, in)`` per layer, as :class:`~mammoth_core.state.NetState` holds them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

import mammoth_core._numerics  # noqa: F401  (denormals flushed before torch starts its threads)
from mammoth_core.spec import Activation

__all__ = ["forward", "hidden_activations"]

def _linear(t: torch.Tensor) -> torch.Tensor:
    return t


def _softmax(t: torch.Tensor) -> torch.Tensor:
    return torch.softmax(t, dim=-1)


_F: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    "sigmoid": torch.sigmoid, "tanh": torch.tanh, "relu": torch.relu, "linear": _linear, "softmax": _softmax}


def hidden_activations(
    weights: Sequence[torch.Tensor], biases: Sequence[torch.Tensor], activations: Sequence[Activation],
    x: torch.Tensor,
) -> list[torch.Tensor]:
    """Every layer's activations for inputs ``x`` ``(exemplars, inputs)``; the last is the output."""
    out = []
    h = x.to(weights[0].dtype)
    with torch.no_grad():
        for w, b, act in zip(weights, biases, activations):
            h = _F[act](torch.addmm(b, h, w.t()))  # (exemplars, out)
            out.append(h)
    return out


def forward(
    weights: Sequence[torch.Tensor], biases: Sequence[torch.Tensor], activations: Sequence[Activation],
    x: torch.Tensor,
) -> torch.Tensor:
    """Outputs of the net for inputs ``x``."""
    return hidden_activations(weights, biases, activations, x)[-1]
