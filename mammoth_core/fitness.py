"""The built-in fitness routines, for one net or a whole bundle at once.

Each is a function of a net's outputs and the targets, lower is better, and broadcasts over
leading dimensions: ``outputs`` is ``(..., exemplars, outputs)`` (one net, or ``(nets, exemplars,
outputs)`` for a bundle), ``targets`` ``(exemplars, outputs)``; the result has the leading shape.
``sse`` and ``classification_error`` take numpy arrays or torch tensors alike (the engine runs them
where its outputs are, without a copy); ``steering_deviation`` takes numpy arrays.
The fused engine runs them on its held-out sets as the nets train (:class:`~mammoth_core.bundle.Bundle`'s
``routines``), so each is a curve like the errors; :mod:`angel.fitness` names them for descriptors
and adds the routines other packages install.

* ``sse`` -- summed squared output error ``sum((y - t)**2)`` over exemplars and outputs, the error
  the thesis stops training on (3.3.3);
* ``steering_deviation`` -- mean ``|decoded(y) - decoded(t)|`` as a percent of the full steering
  range, both decoded with :func:`mammoth_core.steering.decode` (7.6.2.3);
* ``classification_error`` -- percent of exemplars classified wrongly: one output column is
  thresholded at 0.5, several are read by their largest unit.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["Array", "sse", "steering_deviation", "classification_error", "CURVES", "curve_key", "SPLITS", "at_best"]

Array = npt.NDArray[np.float64]


def sse(outputs: Array, targets: Array) -> Array:
    """Summed squared output error over every exemplar and output unit."""
    return ((outputs - targets) ** 2).sum((-2, -1))  # type: ignore[no-any-return]


def steering_deviation(outputs: Array, targets: Array) -> Array:
    """Mean steering deviation, percent of the full steering range (0 perfect, 100 opposite hard turns)."""
    if outputs.shape[-2] == 0:
        return np.zeros(outputs.shape[:-2])
    from mammoth_core import steering  # here, not at import: steering imports torch

    dev = steering.deviation_percent(steering.decode(outputs), steering.decode(targets))
    return np.asarray(np.mean(dev, axis=-1))


def classification_error(outputs: Array, targets: Array) -> Array:
    """Percent wrong: one column thresholded at 0.5, several by the most active unit."""
    n = outputs.shape[-2]
    if n == 0:
        return np.zeros(outputs.shape[:-2])
    if outputs.shape[-1] == 1:
        wrong = (outputs[..., 0] >= 0.5) != (targets[..., 0] >= 0.5)
    else:  # (methods, not numpy functions: a torch tensor stays one)
        wrong = outputs.argmax(-1) != targets.argmax(-1)
    return wrong.sum(-1) * (100.0 / n)  # type: ignore[no-any-return]


CURVES: Mapping[str, Callable[[Any, Any], Any]] = MappingProxyType({  # (numpy arrays, or tensors: ON_TENSORS)
    "sse": sse, "steering_deviation": steering_deviation, "classification_error": classification_error})
"""The routines the engine follows as curves, by name."""

ON_TENSORS = frozenset({"sse", "classification_error"})
"""The routines that run on torch tensors as they are (the others get float64 numpy copies)."""

CURVE_POINTS = 20
"""A curve's points by default (``fitness_every`` 0): about this many over ``max_epochs``. What
the routines cost, on the Figure 4 shapes (12 nets, 800 epochs, best of 3, one thread): at 20
points classification_error added 1.7% to training and steering_deviation 7.8%; at 50 points
4.6% and 23% (steering_deviation decodes every output vector; its cost is per net and exemplar,
not per input, so wider nets pay less of their time)."""


def curve_every(fitness_every: int, eval_every: int, max_epochs: int) -> int:
    """Epochs between a net's curve points: ``fitness_every`` where set, else about
    :data:`CURVE_POINTS` over its ``max_epochs``; always a multiple of ``eval_every`` (the
    routines run only where the held-out sets are evaluated). The last epoch is a point too."""
    want = fitness_every or max(1, -(-max_epochs // CURVE_POINTS))
    return max(1, -(-want // eval_every)) * eval_every

SPLITS = ("validation", "test")


def at_best(curves: Mapping[str, list[float]], best_epoch: int | None, validated: bool) -> dict[str, float]:
    """Each routine's value at ``best_epoch`` on the split that selected it (validation where the
    data had one, else test), from a net's ``curves``: what choosers rank on (finite values only)."""
    if best_epoch is None:
        return {}
    split = "validation" if validated else "test"
    out = {}
    for key, values in curves.items():
        routine, _, on = key.rpartition(":")
        if on == split and best_epoch < len(values) and np.isfinite(values[best_epoch]):
            out[routine] = float(values[best_epoch])
    return out


def curve_key(routine: str, split: str) -> str:
    """A routine's curve on one held-out split, as :attr:`NetState.curves` names it: ``"classification_error:test"``."""
    return f"{routine}:{split}"
