"""Which points of a stage win: the one ranking rule.

The NetMaker's winners (:func:`angel.netmaker.select_winners`: what later stages train on), the
in-process sweep's summary (:func:`angel.sweep.summarize`) and the report's best nets
(:func:`angel.report.best_nets`, what ``angel report`` and ``angel demo`` print) all rank here,
so the same results give the same winner in all three. Pure: numbers in, an order out.

A *point* is a net but for its initial weights -- stage, layers, learning rate, momentum, FeNN
winners; its *repeats* are its nets, one per seed, numbered 0, 1, ...

**The rule.**

1. *A repeat's value* is its fitness (the winners' fitness routine: SSE at its best epoch unless
   the stage names another), lower better (a higher-is-better routine is negated). The SSE is its
   *selection error* (:func:`selection_error`): on the validation set where its data has one, else
   on the test set.
   A repeat that failed, diverged or was killed counts as infinitely bad (+inf), whatever it
   reached before; so does one that ended without a value (never evaluated, or NaN). A repeat
   with no result yet is not counted at all.
2. *A point's score*, from its counted repeats: ``best`` is their lowest value; ``mean`` is the
   mean of all of them, so one infinitely bad repeat makes it +inf. A point with no finite value
   is not ranked.
3. *The order.* ``winners_by: best`` ranks points by best, then fewer connections, then canonical
   order. ``consistent`` ranks them by mean, then best, then fewer connections, then canonical
   order: a point with a failed repeat ranks after every point without one (and among such points
   by best). Canonical order is (stage), layers, learning rate, momentum, FeNN winners, compared
   as numbers (4-9-10-4 before 4-10-9-4).
4. *The point's net* is its best repeat, the lowest repeat number on a tie. The stage's best single
   net is the net of the first point by ``best``.

(A report of a run still going may count a net in training with its best value so far:
:func:`status_value` does, and leaves out a net not yet evaluated. The NetMaker ranks a stage only
once every repeat is in.)
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from angel.outcomes import OK

__all__ = ["OK_STATUSES", "LIVE_STATUSES", "selection_error", "new_best", "repeat_value", "status_value", "Repeat", "Point",
           "score", "rank", "rank_key"]

T = TypeVar("T")

OK_STATUSES: frozenset[str] = OK
"""How a repeat may end and count by its value; any other end counts as infinitely bad."""
LIVE_STATUSES: frozenset[str] = frozenset({"chosen", "queued", "running"})
"""A net without a result yet."""


def selection_error(best_test_error: float | None, best_validation_error: float | None) -> float | None:
    """What picked a net's best epoch, and what it ranks on: its validation error there where its
    data had a validation set, else its (lowest) test error."""
    return best_validation_error if best_validation_error is not None else best_test_error


def new_best(test: float | None, validation: float | None, best_test: float | None,
             best_validation: float | None) -> bool:
    """Whether an evaluated epoch (its errors, None where not evaluated) is a net's new best epoch,
    as the engine picks it: by the validation error where there is one, else by the test error."""
    if validation is not None:
        return best_validation is None or validation < best_validation
    return test is not None and best_validation is None and (best_test is None or test < best_test)


def repeat_value(value: float | None, ok: bool = True, lower_is_better: bool = True) -> float:
    """Rule 1 for a repeat with a result: its value, lower better; +inf unless it ended ``ok``
    with a number."""
    if not ok or value is None or math.isnan(value):
        return math.inf
    return value if lower_is_better else -value


def status_value(value: float | None, status: str, lower_is_better: bool = True) -> float | None:
    """Rule 1 from a net's status (``finished``, ``stopped``, ``diverged``, ``killed``, ``pruned``, ``failed``, or
    a live one: ``chosen``, ``queued``, ``running``) and the best value it reached: None (not
    counted) for a live net with no finite value yet, its value so far for a live one that has one."""
    if status in LIVE_STATUSES:
        return None if value is None or not math.isfinite(value) else repeat_value(value, True, lower_is_better)
    return repeat_value(value, status in OK_STATUSES, lower_is_better)


@dataclass(frozen=True)
class Repeat(Generic[T]):
    """One counted repeat of a point: its number, its value (rule 1) and the caller's net."""

    number: int
    value: float
    net: T


@dataclass(frozen=True)
class Point(Generic[T]):
    """A ranked point (rule 2): its counted repeats by number, their mean and best, its net."""

    order: tuple[Any, ...]  # canonical order among the stage's points
    connections: int
    repeats: tuple[Repeat[T], ...]
    mean: float
    best: float
    top: Repeat[T]  # the best repeat, the lowest number on a tie (rule 4)

    @property
    def failed(self) -> int:
        """Repeats counting as infinitely bad."""
        return sum(1 for r in self.repeats if r.value == math.inf)

    @property
    def finite(self) -> tuple[Repeat[T], ...]:
        """The repeats with a finite value."""
        return tuple(r for r in self.repeats if math.isfinite(r.value))


def score(order: tuple[Any, ...], connections: int, repeats: Iterable[Repeat[T]]) -> Point[T] | None:
    """A point's score from its counted repeats; None when none has a finite value (not ranked)."""
    counted = tuple(sorted(repeats, key=lambda r: r.number))
    if not counted:
        return None
    top = min(counted, key=lambda r: (r.value, r.number))
    if not math.isfinite(top.value):
        return None
    values = [r.value for r in counted]
    mean = math.inf if math.inf in values else math.fsum(values) / len(values)
    return Point(order, connections, counted, mean, top.value, top)


def rank_key(point: Point[T], by: str) -> tuple[Any, ...]:
    """Rule 3: the sort key of a point when the stage's winners are ``by`` best or consistent."""
    if by == "best":
        return (point.best, point.connections, point.order)
    return (point.mean, point.best, point.connections, point.order)


def rank(points: Iterable[Point[T] | None], by: str) -> list[Point[T]]:
    """The ranked points, winner first (``by``: ``best``, else ``consistent``); None entries dropped."""
    return sorted((p for p in points if p is not None), key=lambda p: rank_key(p, by))
