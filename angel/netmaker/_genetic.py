"""Genetic search over hidden units, hidden layers and learning parameters ("The Future of ANGEL").

"By modifying just the Chooser part of the NetMaker ... ANGEL could perform genetic searches not
just on the network architecture, but also on a whole range of parameters" (appendix B 2.1.6).

An individual is a point of the stage's space -- genes: FeNN-winner combination, extra hidden
layers, first-hidden-layer size, learning rate, momentum, which raw modalities feed the net
(automatic FeNN generation) and the resolution they are read at, each an index into the stage's
sorted choices; a net's cost (connections x epochs) follows its genes, so a half-resolution net
costs what its fewer inputs cost -- and its fitness aggregates its ``repeats`` nets as the stage's ``winners.by`` says
(``consistent``: the mean, ``best``: the minimum; a failed net counts as infinitely bad).

* Generation 0: ``population`` distinct points drawn at random.
* Generation g > 0 is bred only once every net of generations < g has its result: parents are
  the ``population`` best points evaluated so far (elitist, mu + lambda), sorted by (fitness,
  point) so ties break canonically; each child takes two tournament winners (of two), crosses
  them gene by gene with probability ``crossover``, then moves each gene with probability
  ``mutation`` (at least one gene always) along its sorted axis by ``1 + |N(0, s)|`` places, ``s``
  the parents' spread on that axis: broad moves while the parents disagree, small ones (8 hidden
  units to 7 or 9) once they agree. A child already evaluated, or already in the generation, is bred again; if
  that keeps failing, a random unseen point takes its place. Every generation thus trains
  ``population`` new points, so the search costs what a random search of
  ``population x generations`` samples costs.
* **FeNN mutation.** A Task Net that reads several FeNN stages has one gene per FeNN (which of
  that stage's winners, best first): a child takes each FeNN from one parent or the other, and a
  mutation moves one FeNN to a neighbouring winner of its stage.
* Each generation's randomness comes from a generator seeded by (run seed, stage, generation):
  the same results give the same next generation, in whatever order they arrived.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator

import numpy as np

from angel.netmaker._base import History, Index, NetChoice, StageChooser, StageSpace, derive_seed
from angel.netmaker._random import sample_points

__all__ = ["GeneticChooser"]

_BREED_TRIES = 50  # per child, before a random unseen point stands in


class GeneticChooser(StageChooser):
    def __init__(self, space: StageSpace, seed: int, budget: int | None = None, *, population: int = 8,
                 generations: int = 5, mutation: float = 0.3, crossover: float = 0.7) -> None:
        super().__init__(space, seed, budget)
        self.population = population
        self.generations = generations
        self.mutation = mutation
        self.crossover = crossover
        self._bred: dict[int, list[Index]] = {}  # generation -> its points (fixed once bred)

    def planned(self) -> tuple[int, int, int]:
        """What it breeds is unknown before results: its ``population x generations`` cheapest
        points to its dearest."""
        k = min(self.population * self.generations, self.space.size)
        classes = sorted((conns * self.space.max_epochs, n) for _, n, conns in self.space.classes())

        def take(items: list[tuple[int, int]]) -> int:
            left, total = k, 0
            for cost, n in items:
                used = min(n, left)
                total += used * cost
                left -= used
                if not left:
                    break
            return total

        r = self.space.repeats
        return k * r, take(classes) * r, take(classes[::-1]) * r

    # -- the sequence ----------------------------------------------------------------------
    def sequence(self, history: History) -> Iterator[NetChoice]:
        evaluated: dict[Index, float] = {}
        for g in range(self.generations):
            points = self._generation(g, evaluated)
            if not points:
                return
            choices = [[self.space.choice(p, r) for r in range(self.space.repeats)] for p in points]
            for group in choices:
                yield from group
            for p, group in zip(points, choices):
                results = [history.result(c) for c in group]
                if any(r is None for r in results):
                    return  # generation g is not in yet: g + 1 cannot be bred
                values = [r.value(self.space.fitness, self.space.lower_is_better) for r in results if r]
                evaluated[p] = self._aggregate(values)

    def _aggregate(self, values: list[float]) -> float:
        if self.space.winners_by == "best":
            return min(values)
        return math.inf if any(math.isinf(v) for v in values) else math.fsum(values) / len(values)

    def _generation(self, g: int, evaluated: dict[Index, float]) -> list[Index]:
        if g not in self._bred:
            rng = np.random.default_rng(derive_seed(self.seed, self.space.stage, "genetic", g))
            if g == 0:
                self._bred[g] = sample_points(self.space, self.population, rng)
            else:
                self._bred[g] = self._breed(rng, evaluated)
        return self._bred[g]

    # -- breeding --------------------------------------------------------------------------
    def _breed(self, rng: np.random.Generator, evaluated: dict[Index, float]) -> list[Index]:
        ranked = sorted(evaluated.items(), key=lambda kv: (kv[1], kv[0]))
        pool = [p for p, _ in ranked[: self.population]]
        rank = {p: i for i, p in enumerate(pool)}
        spread = [float(np.std([p[axis] for p in pool])) for axis in range(len(self.space.dims))]
        # FeNN mutation: the parents' spread on each FeNN's winners
        digit_spread = [float(np.std([self._digits(p[0])[i] for p in pool])) for i in range(len(self._radices))]
        seen = set(evaluated)
        want = min(self.population, self.space.size - len(seen))
        children: list[Index] = []
        while len(children) < want:
            child = None
            for _ in range(_BREED_TRIES):
                a = self._tournament(rng, pool, rank)
                b = self._tournament(rng, pool, rank)
                c = self._cross(rng, a, b, self._genes) if rng.random() < self.crossover else a
                c = self._mutate(rng, c, spread, digit_spread)
                if c not in seen:
                    child = c
                    break
            if child is None:
                fill = sample_points(self.space, 1, rng, exclude=seen)
                if not fill:
                    break
                child = fill[0]
            seen.add(child)
            children.append(child)
        return children

    @staticmethod
    def _tournament(rng: np.random.Generator, pool: list[Index], rank: dict[Index, int]) -> Index:
        i, j = (int(x) for x in rng.integers(len(pool), size=2))
        return min(pool[i], pool[j], key=rank.__getitem__)

    @property
    def _genes(self) -> int:
        """Genes crossed: the first five axes, and inputs, resolution and connectivity where the stage
        varies them (so a space without those axes breeds as it did before they existed)."""
        return len(self.space.dims) if any(d > 1 for d in self.space.dims[5:]) else 5

    @functools.cached_property
    def _radices(self) -> tuple[int, ...]:
        """FeNN mutation: a Task Net reading several FeNN stages has its winner combination as one
        gene per FeNN (that stage's winners, best first), so breeding swaps one FeNN at a time and
        a child can take one parent's range FeNN and the other's colour FeNN. () for one FeNN."""
        combos = self.space.combos
        if len(combos) < 2 or len(combos[0]) < 2:
            return ()
        radices = tuple(len(dict.fromkeys(c[i] for c in combos)) for i in range(len(combos[0])))
        return radices if math.prod(radices) == len(combos) else ()

    def _digits(self, flat: int) -> list[int]:
        """A combination's index as one winner index per FeNN (itertools.product order)."""
        out = []
        for d in reversed(self._radices):
            flat, r = divmod(flat, d)
            out.append(r)
        return out[::-1]

    def _flat(self, digits: list[int]) -> int:
        flat = 0
        for x, d in zip(digits, self._radices):
            flat = flat * d + x
        return flat

    def _cross(self, rng: np.random.Generator, a: Index, b: Index, genes: int) -> Index:
        take = list(rng.random(genes) < 0.5) + [True] * (len(a) - genes)
        child = [x if t else y for x, y, t in zip(a, b, take)]
        if self._radices:  # FeNN by FeNN
            pick = rng.random(len(self._radices)) < 0.5
            child[0] = self._flat([x if t else y for x, y, t in zip(self._digits(a[0]), self._digits(b[0]), pick)])
        return tuple(child)  # type: ignore[return-value]

    def _mutate(self, rng: np.random.Generator, p: Index, spread: list[float], digit_spread: list[float]) -> Index:
        out = list(p)
        axes = [a for a, d in enumerate(self.space.dims) if d > 1]
        moved_any = False
        for axis in axes:
            if rng.random() < self.mutation:
                out[axis] = self._move(rng, axis, out[axis], spread[axis], digit_spread)
                moved_any = True
        if axes and not moved_any:  # every child differs from its parents somewhere
            axis = axes[int(rng.integers(len(axes)))]
            out[axis] = self._move(rng, axis, out[axis], spread[axis], digit_spread)
        return tuple(out)  # type: ignore[return-value]

    def _move(self, rng: np.random.Generator, axis: int, at: int, spread: float, digit_spread: list[float]) -> int:
        """One gene moved; a Task Net's FeNN combination by one of its FeNNs, along that stage's
        winners (FeNN mutation)."""
        if axis != 0 or not self._radices:
            return self._step(rng, at, self.space.dims[axis], spread)
        digits = self._digits(at)
        movable = [i for i, d in enumerate(self._radices) if d > 1]
        i = movable[int(rng.integers(len(movable)))]
        digits[i] = self._step(rng, digits[i], self._radices[i], digit_spread[i])
        return self._flat(digits)

    @staticmethod
    def _step(rng: np.random.Generator, at: int, d: int, spread: float) -> int:
        """Move along a sorted axis of ``d`` choices by ``1 + |N(0, spread)|`` places, either way:
        ``spread`` is the parents' spread on that axis, so steps shrink as the parents converge."""
        step = 1 + int(abs(rng.normal(0.0, spread)))
        sign = 1 if rng.random() < 0.5 else -1
        moved = at + sign * step
        if not 0 <= moved < d:
            moved = at - sign * step
        return min(max(moved, 0), d - 1)
