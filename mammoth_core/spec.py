"""Network specifications: fully connected feed-forward MLPs, as the thesis uses them.

An :class:`MLPSpec` is frozen and hashable. ``MLPSpec.parse("1924-7-11")`` is the thesis's
monolith: 1924 inputs, 7 sigmoid hidden units, 11 sigmoid outputs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, get_args

from mammoth_core.exceptions import SpecError

__all__ = ["Activation", "ACTIVATIONS", "MLPSpec"]

Activation = Literal["sigmoid", "tanh", "relu", "linear"]
ACTIVATIONS: tuple[Activation, ...] = get_args(Activation)


@dataclass(frozen=True)
class MLPSpec:
    """Layer sizes ``(inputs, hidden..., outputs)`` and one activation per non-input layer.

    Every layer is fully connected to the next. Weight count follows the thesis: connections
    between layers, biases not counted (``connections``); ``parameters`` adds the biases.
    """

    layers: tuple[int, ...]
    activations: tuple[Activation, ...] = field(default=())

    def __post_init__(self) -> None:
        layers = tuple(int(n) for n in self.layers)
        object.__setattr__(self, "layers", layers)
        if len(layers) < 2:
            raise SpecError(f"an MLP needs at least an input and an output layer, got {layers}")
        if any(n < 1 for n in layers):
            raise SpecError(f"every layer needs at least one unit, got {layers}")
        acts = tuple(self.activations) or ("sigmoid",) * (len(layers) - 1)
        if len(acts) != len(layers) - 1:
            raise SpecError(
                f"{len(layers) - 1} activations needed for layers {layers}, got {len(acts)}"
            )
        for a in acts:
            if a not in ACTIVATIONS:
                raise SpecError(f"unknown activation {a!r}; choose from {', '.join(ACTIVATIONS)}")
        object.__setattr__(self, "activations", acts)

    @classmethod
    def parse(cls, text: str, activations: tuple[Activation, ...] = ()) -> MLPSpec:
        """Parse ``"1924-7-11"``: dash-separated layer sizes, inputs first."""
        parts = text.strip().split("-")
        try:
            layers = tuple(int(p) for p in parts)
        except ValueError:
            raise SpecError(f"cannot read layer sizes from {text!r}: expected e.g. 1924-7-11") from None
        return cls(layers, activations)

    @property
    def inputs(self) -> int:
        return self.layers[0]

    @property
    def outputs(self) -> int:
        return self.layers[-1]

    @property
    def hidden(self) -> tuple[int, ...]:
        return self.layers[1:-1]

    @property
    def depth(self) -> int:
        """Number of weight layers."""
        return len(self.layers) - 1

    @property
    def connections(self) -> int:
        """Weights between layers, biases not counted (the thesis's weight count)."""
        return sum(a * b for a, b in zip(self.layers, self.layers[1:]))

    @property
    def parameters(self) -> int:
        """Weights plus biases, for those who count that way."""
        return self.connections + sum(self.layers[1:])

    def __str__(self) -> str:
        return "-".join(str(n) for n in self.layers)
