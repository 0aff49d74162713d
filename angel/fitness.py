"""Fitness routines: named functions of a net's outputs and targets, evaluated on the test set.

A descriptor names the routines a stage reports (``fitness: [sse, steering_deviation]``); it never
carries code. The Trainer runs each built-in one on the net's validation and test outputs as it
trains, at about 20 evaluated epochs (``train.fitness_every``; appendix B 2.1.3: "a fitness evaluator which runs whatever
routines are provided by the user"): they are curves in the fitness table and the reports, and the
value at a net's best epoch, on the set it is selected on, is what choosers rank it by
(``winners.fitness``, default the stage's first). A routine another package installs runs once,
when the net ends, on the coordinator (its code need not be on the workers).

Built in (defined in :mod:`mammoth_core.fitness`):

* ``sse`` -- summed squared output error ``sum((y - t)**2)`` over exemplars and outputs, the
  error the thesis stops training on (3.3.3);
* ``steering_deviation`` -- mean ``|decoded(y) - decoded(t)|`` as a percent of the full steering
  range, both decoded with :func:`mammoth_core.steering.decode` (7.6.2.3);
* ``classification_error`` -- percent of exemplars classified wrongly: one output column is
  thresholded at 0.5, several are read by their largest unit.

Third parties add routines through the entry point group ``angel.fitness``. In a package's
``pyproject.toml``::

    [project.entry-points."angel.fitness"]
    hit_rate = "mypkg.fitness:hit_rate"

The entry point may name a :class:`FitnessRoutine` or a plain function
``(outputs, targets) -> float`` (arrays ``(exemplars, outputs)``; lower is better). Built-in names
cannot be overridden. Validation only lists the installed names; nothing third-party is imported
until a routine is used.
"""

from __future__ import annotations

import importlib.metadata
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np
import numpy.typing as npt

from angel.exceptions import UsageError
from mammoth_core import fitness as curves  # the built-ins' one definition (numpy; no torch at import)

__all__ = [
    "ENTRY_POINT_GROUP", "FitnessFn", "FitnessRoutine", "BUILTIN", "sse", "steering_deviation",
    "classification_error", "installed", "names", "get", "evaluate",
]

ENTRY_POINT_GROUP = "angel.fitness"

Array = npt.NDArray[np.float64]
FitnessFn = Callable[[Array, Array], float]


@dataclass(frozen=True)
class FitnessRoutine:
    """A named fitness function. ``min_outputs``: the fewest output units it makes sense for."""

    name: str
    fn: FitnessFn
    description: str = ""
    unit: str = ""
    min_outputs: int = 1
    lower_is_better: bool = True

    def __call__(self, outputs: Any, targets: Any) -> float:
        y = _matrix(outputs, "outputs")
        t = _matrix(targets, "targets")
        if y.shape != t.shape:
            raise UsageError(f"fitness {self.name}: outputs {y.shape} and targets {t.shape} differ in shape")
        return float(self.fn(y, t))

    def score(self, value: float) -> float:
        """``value`` turned so that lower is better (what choosers sort on)."""
        return value if self.lower_is_better else -value


def _matrix(x: Any, what: str) -> Array:
    if hasattr(x, "detach"):  # a torch tensor
        x = x.detach().cpu().double().numpy()
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise UsageError(f"fitness {what}: expected (exemplars, outputs), got shape {a.shape}")
    return a


def sse(outputs: Array, targets: Array) -> float:
    """Summed squared output error over every exemplar and output unit."""
    return float(curves.sse(outputs, targets))


def steering_deviation(outputs: Array, targets: Array) -> float:
    """Mean steering deviation, percent of the full steering range (0 perfect, 100 opposite hard turns)."""
    return float(curves.steering_deviation(outputs, targets))


def classification_error(outputs: Array, targets: Array) -> float:
    """Percent wrong: one column thresholded at 0.5, several by the most active unit."""
    return float(curves.classification_error(outputs, targets))


BUILTIN: Mapping[str, FitnessRoutine] = MappingProxyType({
    "sse": FitnessRoutine("sse", sse, "summed squared output error on the test set", ""),
    "steering_deviation": FitnessRoutine(
        "steering_deviation", steering_deviation,
        "mean steering deviation from the target direction, % of the steering range", "%", min_outputs=2),
    "classification_error": FitnessRoutine(
        "classification_error", classification_error, "exemplars classified wrongly", "%"),
})


def _entry_points() -> Iterable[importlib.metadata.EntryPoint]:
    return importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)


def installed() -> dict[str, importlib.metadata.EntryPoint]:
    """Third-party routines by name (not imported), built-in names excluded."""
    return {ep.name: ep for ep in _entry_points() if ep.name not in BUILTIN}


def names() -> tuple[str, ...]:
    """Every routine a descriptor may name: the built-ins, then the installed ones, sorted."""
    return (*BUILTIN, *sorted(installed()))


def get(name: str) -> FitnessRoutine:
    """The routine called ``name``, importing a third-party one on first use."""
    if name in BUILTIN:
        return BUILTIN[name]
    ep = installed().get(name)
    if ep is None:
        raise UsageError(f"unknown fitness routine {name!r}; known: {', '.join(names())}")
    try:
        obj = ep.load()
    except Exception as e:  # a third-party import can fail in any way; report it, don't crash
        raise UsageError(f"fitness routine {name!r} ({ep.value}) failed to load: {type(e).__name__}: {e}") from None
    if isinstance(obj, FitnessRoutine):
        return obj if obj.name == name else FitnessRoutine(name, obj.fn, obj.description, obj.unit,
                                                          obj.min_outputs, obj.lower_is_better)
    if callable(obj):
        return FitnessRoutine(name, obj, getattr(obj, "__doc__", None) or "")
    raise UsageError(f"fitness routine {name!r} ({ep.value}) is neither a FitnessRoutine nor a function")


def evaluate(routines: Iterable[str], outputs: Any, targets: Any) -> dict[str, float]:
    """Every named routine on one net's outputs: ``{name: value}``."""
    return {name: get(name)(outputs, targets) for name in routines}
