"""Exhaustive search, the thesis's own: every point of the stage's space, each trained ``repeats`` times.

ANGEL's original Chooser "simply keeps track of the last number of hidden units and increments it
each time a new network is requested" (appendix B 2.1.1). This one does the same over every axis:
first repeat 0 of every point in canonical order (combination, extra layers, hidden units
ascending, learning rate, momentum), then repeat 1, and so on -- so a farm that can run only some
nets at once sees the whole fitness surface early, then its spread across initial weights.
"""

from __future__ import annotations

from collections.abc import Iterator

from angel.netmaker._base import History, NetChoice, StageChooser, StageSpace

__all__ = ["GridChooser"]


class GridChooser(StageChooser):
    def __init__(self, space: StageSpace, seed: int, budget: int | None = None) -> None:
        super().__init__(space, seed, budget)
        points = list(space.indices())
        self._all = [space.choice(idx, r) for r in range(space.repeats) for idx in points]

    def sequence(self, history: History) -> Iterator[NetChoice]:
        return iter(self._all)
