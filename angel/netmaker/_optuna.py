"""Model-based choosers through Optuna's ask-and-tell interface (``chooser: {kind: optuna, ...}``).

Optuna keeps the samplers (TPE, CMA-ES, Gaussian process, NSGA-II); this module only speaks to
an in-memory study it owns. A trial is a point of the stage's space: one integer parameter per
axis that has more than one choice (FeNN-winner combination, extra layers, first-hidden-layer
size, learning rate, momentum), each an index into the axis's sorted values. A point's value is
its repeats' fitness aggregated as ``winners.by`` says (``consistent``: the mean; ``best``: the
minimum); a point whose value is infinite (a repeat failed, diverged, was killed or pruned) is
told as a failed trial, which Optuna's samplers leave out. ``nsga2`` is multi-objective: the
value and the point's weight adjustments (connections x epochs its repeats trained, mean), so a
cheaper net that is nearly as good is kept on the Pareto front.

Determinism (the Chooser contract): points are asked in rounds of ``batch``; round r is asked only
once every point of the rounds before it has its results, and they are told in the order they
were asked. So the study, and every next point, is a function of the run's seed and the *set* of
results. A restarted NetMaker rebuilds the study from the run's record in the same order and asks
the same next points. Optuna may ask for a point already trained: it is told that point's value
and asked again (at most 10 times; then a random unseen point, seeded like the rest, is enqueued
and asked for), so no point is trained twice.

Optuna is an optional extra (``pip install 'angel-mammoth[optuna]'``); the descriptor check says so
when it is missing.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from angel.netmaker._base import History, Index, NetChoice, StageChooser, StageSpace, derive_seed
from angel.netmaker._random import sample_points

if TYPE_CHECKING:
    import optuna

__all__ = ["OptunaChooser", "SAMPLERS", "optuna_missing"]

Sampler = Literal["tpe", "cmaes", "gp", "nsga2"]
SAMPLERS: tuple[Sampler, ...] = ("tpe", "cmaes", "gp", "nsga2")
_ASK_TRIES = 10  # asks that repeat a point, before a random unseen one stands in (a GP fit costs ~0.1 s an ask)
_AXES = ("combo", "extra", "hidden", "lr", "momentum", "inputs", "resolution", "connectivity")  # Index order


def optuna_missing() -> str | None:
    """Why the Optuna chooser cannot run here (None: it can)."""
    try:
        import optuna  # noqa: F401
    except ImportError:
        return "the optuna chooser needs Optuna: pip install 'angel-mammoth[optuna]'"
    return None


class OptunaChooser(StageChooser):
    def __init__(self, space: StageSpace, seed: int, budget: int | None = None, *, sampler: Sampler = "tpe",
                 trials: int = 20, batch: int = 4) -> None:
        super().__init__(space, seed, budget)
        self.sampler = sampler
        self.trials = min(trials, space.size)
        self.batch = max(1, batch)
        self._rounds: list[list[Index]] = []  # asked points, round by round (fixed once asked)
        self._told: list[list[tuple[float, float]]] = []  # what each told round was told
        self._study: Any = None
        self._trials: list[Any] = []  # the last round's Optuna trials, not yet told

    def planned(self) -> tuple[int, int, int]:
        """Which points it asks for is unknown before results: its ``trials`` cheapest points to its dearest."""
        k = self.trials
        costs = sorted(c for _, n, conns in self.space.classes() for c in [conns * self.space.max_epochs] * n)
        r = self.space.repeats
        return k * r, sum(costs[:k]) * r, sum(costs[::-1][:k]) * r

    # -- the sequence ----------------------------------------------------------------------
    def sequence(self, history: History) -> Iterator[NetChoice]:
        self._check(history)
        r = asked = 0
        while asked < self.trials:
            points = self._round(r)
            if not points:
                return
            asked += len(points)
            groups = [[self.space.choice(p, k) for k in range(self.space.repeats)] for p in points]
            for group in groups:
                yield from group
            told = [self._value(history, group) for group in groups]
            if any(v is None for v in told):
                return  # round r is not in yet: round r + 1 cannot be asked
            if r == len(self._told):  # it came in: Optuna learns it, in the order it was asked
                for trial, v in zip(self._trials, told):
                    assert v is not None
                    self._tell(self._study, trial, v)
                self._told.append([v for v in told if v is not None])
                self._trials = []
            r += 1

    def _check(self, history: History) -> None:
        """Start again if ``history`` disagrees with what the study was told (another lineage)."""
        for pts, told in zip(self._rounds, self._told):
            got = [self._value(history, [self.space.choice(p, k) for k in range(self.space.repeats)]) for p in pts]
            if got != told:
                self._rounds, self._told, self._study, self._trials = [], [], None, []
                return

    def _value(self, history: History, group: list[NetChoice]) -> tuple[float, float] | None:
        """A point's (fitness, weight adjustments) from its repeats' results; None until all are in."""
        results = [history.result(c) for c in group]
        if any(x is None for x in results):
            return None
        fit = [x.value(self.space.fitness, self.space.lower_is_better) for x in results if x is not None]
        if self.space.winners_by == "best":
            v = min(fit)
        else:
            v = math.inf if any(math.isinf(f) for f in fit) else math.fsum(fit) / len(fit)
        cost = math.fsum(group[0].connections * x.epochs for x in results if x is not None) / len(results)
        return v, cost

    def _round(self, r: int) -> list[Index]:
        """Round ``r``'s points, asked once (every round before it has been told)."""
        if r < len(self._rounds):
            return self._rounds[r]
        assert r == len(self._told) == len(self._rounds)
        if self._study is None:
            self._new_study()
        known = {p: v for pts, vs in zip(self._rounds, self._told) for p, v in zip(pts, vs)}
        seen = set(known)
        want = min(self.batch, self.trials - len(seen), self.space.size - len(seen))
        rng = np.random.default_rng(derive_seed(self.seed, self.space.stage, "optuna-fill", r))
        points: list[Index] = []
        for _ in range(max(0, want)):
            trial, p = self._ask(self._study, seen, known, rng)
            if trial is None:
                break
            seen.add(p)
            points.append(p)
            self._trials.append(trial)
        self._rounds.append(points)
        return points

    # -- Optuna --------------------------------------------------------------------------------
    def _new_study(self) -> Any:
        import optuna

        optuna.logging.set_verbosity(optuna.logging.WARNING)
        seed = derive_seed(self.seed, self.space.stage, "optuna", self.sampler) % 2**32
        samplers: dict[str, Any] = {
            "tpe": lambda: optuna.samplers.TPESampler(seed=seed, n_startup_trials=min(10, max(2, self.trials // 3))),
            "cmaes": lambda: optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False),
            "gp": lambda: optuna.samplers.GPSampler(seed=seed, n_startup_trials=min(10, max(2, self.trials // 3))),
            "nsga2": lambda: optuna.samplers.NSGAIISampler(seed=seed, population_size=max(2, self.batch)),
        }
        self._study = optuna.create_study(sampler=samplers[self.sampler](),
                                          directions=["minimize", "minimize"] if self.sampler == "nsga2" else ["minimize"])
        return self._study

    def _distributions(self) -> dict[str, Any]:
        import optuna

        return {name: optuna.distributions.IntDistribution(0, d - 1)
                for name, d in zip(_AXES, self.space.dims) if d > 1}

    def _point(self, params: dict[str, Any]) -> Index:
        return tuple(int(params.get(name, 0)) for name in _AXES)  # type: ignore[return-value]

    def _ask(self, study: optuna.Study, seen: set[Index], values: dict[Index, tuple[float, float]],
             rng: np.random.Generator) -> tuple[Any, Index]:
        import optuna

        dists = self._distributions()
        for _ in range(_ASK_TRIES):
            trial = study.ask(dists)
            p = self._point(trial.params)
            if p not in seen:
                return trial, p
            if p in values:  # trained already: Optuna learns its value again and asks anew
                self._tell(study, trial, values[p])
            else:  # asked in this very round: not known yet
                study.tell(trial, state=optuna.trial.TrialState.FAIL)
        fill = sample_points(self.space, 1, rng, exclude=seen)
        if not fill:
            return None, (0, 0, 0, 0, 0, 0, 0, 0)
        p = fill[0]
        study.enqueue_trial({name: v for name, v, d in zip(_AXES, p, self.space.dims) if d > 1})
        return study.ask(dists), p

    def _tell(self, study: optuna.Study, trial: Any, value: tuple[float, float]) -> None:
        import optuna

        v, cost = value
        if not math.isfinite(v):
            study.tell(trial, state=optuna.trial.TrialState.FAIL)
        elif self.sampler == "nsga2":
            study.tell(trial, [v, cost])
        else:
            study.tell(trial, v)
