"""Training cost in *weight adjustments*, as the thesis counts it.

A net's weight count is its connections between layers, biases not counted (1924-7-11 has
1924*7 + 7*11 = 13,545). One weight adjustment is one weight updated once: in batch training
every weight is adjusted once per epoch, so a net's cost to peak is ``connections * epochs``.

MAMMOTH trains its FeNNs independently and in parallel, then trains the Task Net on the FeNNs'
cached last-hidden-layer activations (plus optional raw inputs). So::

    sequential = max(FeNN costs) + Task Net cost     # wall-clock, given one machine per FeNN
    total      = sum(FeNN costs) + Task Net cost     # all the work done anywhere
    ratio      = sequential / monolith

Everything here is integer arithmetic on Python ints; only ``ratio`` is a float.
"""

from __future__ import annotations

import operator
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

from mammoth_core.exceptions import SpecError
from mammoth_core.spec import MLPSpec

__all__ = [
    "Net",
    "Role",
    "NetCost",
    "MammothCost",
    "connections",
    "parameters",
    "weight_adjustments",
    "net_cost",
    "mammoth_cost",
    "parse_net_epochs",
]

Role = Literal["fenn", "tasknet", "monolith", "net"]
Net = MLPSpec | Sequence[int]
"""Anything with layer sizes: an :class:`MLPSpec` or a sequence such as ``[1924, 7, 11]``."""


def _whole(value: object, what: str) -> int:
    """``value`` as an int, refusing floats, bools and strings rather than truncating them."""
    if isinstance(value, bool):
        raise SpecError(f"{what} must be a whole number, got {value!r}")
    try:
        return operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        raise SpecError(f"{what} must be a whole number, got {value!r}") from None


def _layers(net: Net) -> tuple[int, ...]:
    if isinstance(net, MLPSpec):
        return net.layers  # already validated by MLPSpec
    if isinstance(net, (str, bytes)):
        raise SpecError(f"expected layer sizes, got the string {net!r}; use MLPSpec.parse()")
    layers = tuple(_whole(n, "a layer size") for n in net)
    if len(layers) < 2:
        raise SpecError(f"an MLP needs at least an input and an output layer, got {layers}")
    if any(n < 1 for n in layers):
        raise SpecError(f"every layer needs at least one unit, got {layers}")
    return layers


def _epochs(epochs: object) -> int:
    n = _whole(epochs, "epochs")
    if n < 0:
        raise SpecError(f"epochs cannot be negative, got {n}")
    return n


def _name(net: Net) -> str:
    return "-".join(str(n) for n in _layers(net))


def connections(net: Net) -> int:
    """Weights between layers, biases not counted: ``connections([1924, 7, 11]) == 13545`` (an
    :class:`MLPSpec` with receptive fields counts the weights its first-layer units have)."""
    if isinstance(net, MLPSpec):
        return net.connections
    layers = _layers(net)
    return sum(a * b for a, b in zip(layers, layers[1:]))


def parameters(net: Net) -> int:
    """Weights *plus* biases (one per non-input unit): ``parameters([1924, 7, 11]) == 13563``.

    Not the thesis's count; given for comparison with frameworks that count this way.
    """
    return connections(net) + sum(_layers(net)[1:])


def weight_adjustments(net: Net, epochs: int) -> int:
    """``connections * epochs``: each weight is adjusted once per epoch of batch training."""
    return connections(net) * _epochs(epochs)


@dataclass(frozen=True)
class NetCost:
    """One net's row in a cost sheet."""

    role: Role
    net: str
    epochs: int
    connections: int
    parameters: int
    weight_adjustments: int

    def to_dict(self) -> dict[str, Any]:
        return {
            "role": self.role,
            "net": self.net,
            "epochs": self.epochs,
            "connections": self.connections,
            "parameters": self.parameters,
            "weight_adjustments": self.weight_adjustments,
        }


def net_cost(net: Net, epochs: int, role: Role = "net") -> NetCost:
    """The cost row for ``net`` trained for ``epochs`` epochs."""
    n = _epochs(epochs)
    return NetCost(
        role=role,
        net=_name(net),
        epochs=n,
        connections=connections(net),
        parameters=parameters(net),
        weight_adjustments=weight_adjustments(net, n),
    )


@dataclass(frozen=True)
class MammothCost:
    """The cost of one MAMMOTH net (FeNNs + Task Net), optionally beside a monolith."""

    fenns: tuple[NetCost, ...]
    task_net: NetCost
    monolith_net: NetCost | None = None
    additional_inputs: int = 0

    @property
    def nets(self) -> tuple[NetCost, ...]:
        """Every row: FeNNs, then the Task Net, then the monolith if any."""
        rest = (self.monolith_net,) if self.monolith_net is not None else ()
        return (*self.fenns, self.task_net, *rest)

    @property
    def slowest_fenn(self) -> NetCost:
        """The FeNN with the most weight adjustments (the first such, on a tie)."""
        return max(self.fenns, key=lambda c: c.weight_adjustments)

    @property
    def mammoth_sequential(self) -> int:
        """Slowest FeNN + Task Net: the cost when every FeNN trains in parallel."""
        return self.slowest_fenn.weight_adjustments + self.task_net.weight_adjustments

    @property
    def mammoth_total(self) -> int:
        """All FeNNs + Task Net: the work done across every machine."""
        return sum(c.weight_adjustments for c in self.fenns) + self.task_net.weight_adjustments

    @property
    def monolith(self) -> int | None:
        """The monolith's weight adjustments, or None when no monolith was given."""
        return None if self.monolith_net is None else self.monolith_net.weight_adjustments

    @property
    def ratio(self) -> float | None:
        """Sequential MAMMOTH cost / monolith cost; None without a monolith or at 0 epochs."""
        if not self.monolith:  # None, or a monolith trained for 0 epochs
            return None
        return self.mammoth_sequential / self.monolith  # int / int: correctly rounded

    def to_dict(self) -> dict[str, Any]:
        return {
            "fenns": [c.to_dict() for c in self.fenns],
            "task_net": self.task_net.to_dict(),
            "monolith_net": None if self.monolith_net is None else self.monolith_net.to_dict(),
            "additional_inputs": self.additional_inputs,
            "slowest_fenn": self.slowest_fenn.net,
            "mammoth_sequential": self.mammoth_sequential,
            "mammoth_total": self.mammoth_total,
            "monolith": self.monolith,
            "ratio": self.ratio,
        }


def mammoth_cost(
    fenns: Sequence[tuple[MLPSpec, int]],
    task: tuple[MLPSpec, int],
    monolith: tuple[MLPSpec, int] | None = None,
    additional_inputs: int = 0,
) -> MammothCost:
    """Cost sheet for FeNNs ``(spec, epochs)`` feeding ``task``, optionally against ``monolith``.

    The Task Net's inputs must be exactly the FeNNs' last hidden layers plus
    ``additional_inputs`` raw inputs; every FeNN therefore needs a hidden layer.
    Raises :class:`SpecError` otherwise.
    """
    extra = _whole(additional_inputs, "additional inputs")
    if extra < 0:
        raise SpecError(f"additional inputs cannot be negative, got {extra}")
    if not fenns:
        raise SpecError("a MAMMOTH net needs at least one FeNN")
    hidden: list[int] = []
    for spec, _ in fenns:
        layers = _layers(spec)
        if len(layers) < 3:
            raise SpecError(
                f"FeNN {_name(spec)} has no hidden layer: "
                "the Task Net is trained on each FeNN's last hidden layer"
            )
        hidden.append(layers[-2])
    task_spec, task_epochs = task
    task_inputs = _layers(task_spec)[0]
    if task_inputs != sum(hidden) + extra:
        given = " + ".join(str(h) for h in hidden)
        if len(hidden) > 1:
            given = f"the FeNNs give {given} = {sum(hidden)} hidden units"
        else:
            given = f"the FeNN gives {given} hidden units"
        raise SpecError(
            f"Task Net {_name(task_spec)} has {task_inputs} inputs but {given} "
            f"(+{extra} additional inputs)"
        )
    return MammothCost(
        fenns=tuple(net_cost(spec, epochs, "fenn") for spec, epochs in fenns),
        task_net=net_cost(task_spec, task_epochs, "tasknet"),
        monolith_net=None if monolith is None else net_cost(*monolith, "monolith"),
        additional_inputs=extra,
    )


def parse_net_epochs(text: str, default_epochs: int | None = None) -> tuple[MLPSpec, int]:
    """Read ``"1024-7-11:600"`` as ``(MLPSpec(1024, 7, 11), 600)``.

    Without ``:EPOCHS`` the net takes ``default_epochs``; with neither, it is a :class:`SpecError`.
    """
    net, sep, tail = text.partition(":")
    spec = MLPSpec.parse(net)
    if not sep:
        if default_epochs is None:
            raise SpecError(f"missing epochs for {text!r}: write NET:EPOCHS, e.g. {spec}:500")
        return spec, _epochs(default_epochs)
    try:
        epochs = int(tail)
    except ValueError:
        raise SpecError(
            f"cannot read epochs from {text!r}: expected NET:EPOCHS, e.g. {spec}:500"
        ) from None
    return spec, _epochs(epochs)
