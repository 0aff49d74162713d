"""Network specifications: feed-forward MLPs, fully connected as the thesis uses them, or with
receptive fields on the first layer.

An :class:`MLPSpec` is frozen and hashable. ``MLPSpec.parse("1924-7-11")`` is the thesis's
monolith: 1924 inputs, 7 sigmoid hidden units, 11 sigmoid outputs. ``fields`` (optional) gives
each first-hidden-layer unit the input columns it connects to -- its receptive field, as sorted,
disjoint ``(start, stop)`` column ranges -- for the "patterns of connectivity" the thesis names as
a search axis (3.3, appendix B 2.1.6); every other layer is fully connected. A unit's fan-in is its
field's size: its initial weights and its step scale by that, as a dense unit's do by all inputs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, get_args

from mammoth_core.exceptions import SpecError

__all__ = ["Activation", "ACTIVATIONS", "MLPSpec", "Fields", "Layout", "count_connections", "row_fields", "fields_for"]

Fields = tuple[tuple[tuple[int, int], ...], ...]
"""Per first-hidden-layer unit, the ``(start, stop)`` input column ranges it connects to."""
Layout = tuple[tuple[int, tuple[int, ...]], ...]
"""A net's raw inputs as blocks in order, each ``(width, image shape)`` (shape ``()``: not an image)."""


def count_connections(layers: Sequence[int], fields: Sequence[Sequence[Sequence[int]]] = ()) -> int:
    """Weights between layers, biases not counted (the thesis's count); a first layer with receptive
    ``fields`` counts the weights its units have. The one rule, for specs and for records of them."""
    full = sum(a * b for a, b in zip(layers, layers[1:]))
    if not fields:
        return full
    return full - layers[0] * layers[1] + sum(b - a for f in fields for a, b in f)

Activation = Literal["sigmoid", "tanh", "relu", "linear", "softmax"]  # softmax: the output layer's only
ACTIVATIONS: tuple[Activation, ...] = get_args(Activation)


@dataclass(frozen=True)
class MLPSpec:
    """Layer sizes ``(inputs, hidden..., outputs)`` and one activation per non-input layer.

    Every layer is fully connected to the next. Weight count follows the thesis: connections
    between layers, biases not counted (``connections``); ``parameters`` adds the biases.
    """

    layers: tuple[int, ...]
    activations: tuple[Activation, ...] = field(default=())
    fields: tuple[tuple[tuple[int, int], ...], ...] = field(default=())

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
        if "softmax" in acts[:-1] or (acts[-1] == "softmax" and layers[-1] < 2):
            raise SpecError("softmax is an output activation of 2 or more outputs (a distribution over classes), "
                            f"got activations {acts} for layers {layers}")
        object.__setattr__(self, "activations", acts)
        fields = tuple(tuple((int(a), int(b)) for a, b in f) for f in self.fields)
        object.__setattr__(self, "fields", fields)
        if fields:
            if len(layers) < 3 or len(fields) != layers[1]:
                raise SpecError(f"receptive fields are given per first-hidden-layer unit: {layers} needs "
                                f"{layers[1] if len(layers) > 2 else 0}, got {len(fields)}")
            for j, f in enumerate(fields):
                ends = [x for r in f for x in r]
                if not f or ends != sorted(ends) or any(a >= b for a, b in f) or ends[0] < 0 or ends[-1] > layers[0]:
                    raise SpecError(f"unit {j}'s receptive field {[list(r) for r in f]} is not sorted, disjoint, "
                                    f"non-empty column ranges within the {layers[0]} inputs")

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
        """Weights between layers, biases not counted (the thesis's weight count); a first layer
        with receptive fields counts the weights its units have."""
        return count_connections(self.layers, self.fields)

    def fan_ins(self) -> tuple[int, ...]:
        """Each first-hidden-layer unit's inputs: its receptive field's size (all inputs without fields)."""
        if not self.fields:
            return (self.layers[0],) * self.layers[1]
        return tuple(sum(b - a for a, b in f) for f in self.fields)

    @property
    def parameters(self) -> int:
        """Weights plus biases, for those who count that way."""
        return self.connections + sum(self.layers[1:])

    def __str__(self) -> str:
        return "-".join(str(n) for n in self.layers)


def fields_for(connectivity: str, layout: Layout, hidden: int) -> Fields:
    """A first layer's receptive fields under a descriptor's ``connectivity`` (``full``: none)."""
    if connectivity == "full":
        return ()
    if connectivity == "rows":
        return row_fields(layout, hidden)
    raise SpecError(f"unknown connectivity {connectivity!r}; choose full or rows")


def row_fields(layout: Layout, hidden: int) -> Fields:
    """Receptive fields over image rows, as Navlab's nets looked at bands of their road images: each
    of ``hidden`` first-layer units sees one band of every image's rows -- unit ``j`` of ``H`` the
    rows ``[floor(j R / H), ceil((j + 1) R / H))`` widened by a row on each side, so neighbouring
    bands overlap -- in every channel; an input block without an image shape is seen whole.

    ``layout``: the inputs' blocks in order, each ``(width, shape)`` with ``shape`` ``(rows, cols)``,
    ``(channels, rows, cols)`` or ``()``."""
    out = []
    for j in range(hidden):
        ranges: list[tuple[int, int]] = []
        start = 0
        for width, shape in layout:
            if not shape:
                ranges.append((start, start + width))
            else:
                *channels, rows, cols = shape
                lo = max(0, j * rows // hidden - 1)
                hi = min(rows, max(j * rows // hidden + 1, -(-(j + 1) * rows // hidden)) + 1)
                for c in range(channels[0] if channels else 1):
                    base = start + c * rows * cols
                    ranges.append((base + lo * cols, base + hi * cols))
            start += width
        merged: list[tuple[int, int]] = []
        for a, b in ranges:  # adjacent blocks become one range
            if merged and merged[-1][1] == a:
                merged[-1] = (merged[-1][0], b)
            else:
                merged.append((a, b))
        out.append(tuple(merged))
    return tuple(out)
