"""Random search: ``samples`` distinct points of the stage's space, each trained ``repeats`` times.

The sample is drawn once, from a generator seeded by the run's seed and the stage's name, so it
is the same whenever and however often the chooser is asked. Points come in the order drawn,
each with all its repeats together.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from angel.netmaker._base import History, Index, NetChoice, StageChooser, StageSpace, derive_seed

__all__ = ["RandomChooser", "sample_points"]

_DIRECT = 2_000_000  # spaces up to this size are sampled exactly without replacement


def sample_points(space: StageSpace, k: int, rng: np.random.Generator,
                  exclude: frozenset[Index] | set[Index] = frozenset()) -> list[Index]:
    """Up to ``k`` distinct points not in ``exclude``, uniformly at random, in the order drawn."""
    free = space.size - len(exclude)
    k = min(k, free)
    if k <= 0:
        return []
    if space.size <= _DIRECT:
        order = rng.permutation(space.size)
        out: list[Index] = []
        for flat in order:
            idx = space.unravel(int(flat))
            if idx not in exclude:
                out.append(idx)
                if len(out) == k:
                    break
        return out
    seen = set(exclude)
    picked: list[Index] = []
    while len(picked) < k:  # a huge space: rejection sampling hits a free point almost always
        drawn: Index = tuple(int(rng.integers(d)) for d in space.dims)  # type: ignore[assignment]
        if drawn not in seen:
            seen.add(drawn)
            picked.append(drawn)
    return picked


class RandomChooser(StageChooser):
    def __init__(self, space: StageSpace, seed: int, budget: int | None = None, *, samples: int) -> None:
        super().__init__(space, seed, budget)
        rng = np.random.default_rng(derive_seed(seed, space.stage, "random"))
        points = sample_points(space, samples, rng)
        self._all = [space.choice(idx, r) for idx in points for r in range(space.repeats)]

    def sequence(self, history: History) -> Iterator[NetChoice]:
        return iter(self._all)
