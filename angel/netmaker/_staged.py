"""Stages that depend on earlier stages' winners: one chooser per stage, composed in stage order.

A :class:`StagedChooser` asks each stage's chooser in the descriptor's dependency order. A stage
proposes nothing until every stage it depends on is done -- a Task Net's FeNN stages (and any
``after``) have chosen all their nets and every one has a result -- because a Task Net's inputs
are its FeNN stages' winners' hidden units. Then the Task Net's space is built once, from
:func:`~angel.netmaker._base.select_winners` on each FeNN stage (results sorted canonically,
so arrival order does not matter), and its chooser made.

The budget is split between stages ahead of time, in stage order: each stage may spend up to the
most its chooser could plan (a Task Net's with the largest winners its FeNN stages could give),
out of what earlier stages left. The split is fixed before anything trains, so what a stage may
spend never depends on how fast another stage's results come back.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping
from types import MappingProxyType

from angel.descriptor import (
    ChooserSpec,
    FennSource,
    GeneticChooser as GeneticSpec,
    LoadedDescriptor,
    OptunaChooser as OptunaSpec,
    RandomChooser as RandomSpec,
    TaskNetStage,
)
from angel.fitness import BUILTIN
from angel.netmaker._base import Chooser, History, NetChoice, StageChooser, StageSpace, Winner, select_winners
from angel.netmaker._genetic import GeneticChooser
from angel.netmaker._grid import GridChooser
from angel.netmaker._optuna import OptunaChooser
from angel.netmaker._random import RandomChooser
from mammoth_core.data.modality import layout_at

__all__ = ["CHOOSERS", "StagedChooser", "make_chooser", "stage_space", "task_template", "budget_split"]

ChooserFactory = Callable[[ChooserSpec, StageSpace, int, "int | None"], StageChooser]


def _grid(spec: ChooserSpec, space: StageSpace, seed: int, budget: int | None) -> StageChooser:
    return GridChooser(space, seed, budget)


def _random(spec: ChooserSpec, space: StageSpace, seed: int, budget: int | None) -> StageChooser:
    assert isinstance(spec, RandomSpec)
    return RandomChooser(space, seed, budget, samples=spec.samples)


def _genetic(spec: ChooserSpec, space: StageSpace, seed: int, budget: int | None) -> StageChooser:
    assert isinstance(spec, GeneticSpec)
    return GeneticChooser(space, seed, budget, population=spec.population, generations=spec.generations,
                          mutation=spec.mutation, crossover=spec.crossover)


def _optuna(spec: ChooserSpec, space: StageSpace, seed: int, budget: int | None) -> StageChooser:
    assert isinstance(spec, OptunaSpec)
    return OptunaChooser(space, seed, budget, sampler=spec.sampler, trials=spec.trials, batch=spec.batch)


CHOOSERS: Mapping[str, ChooserFactory] = MappingProxyType({"grid": _grid, "random": _random, "genetic": _genetic,
                                                           "optuna": _optuna})
"""The descriptor's ``chooser.kind`` -> how to build that chooser for one stage."""


def make_chooser(spec: ChooserSpec, space: StageSpace, seed: int, budget: int | None = None) -> StageChooser:
    return CHOOSERS[spec.kind](spec, space, seed, budget)


def stage_space(loaded: LoadedDescriptor, name: str,
                combos: tuple[tuple[Winner, ...], ...] = ((),)) -> StageSpace:
    """A stage's search space; a Task Net's with the given FeNN-winner combinations."""
    stage = loaded.stage(name)
    routine = BUILTIN.get(stage.winners_fitness)
    sets = loaded.input_sets(name)
    resolutions = stage.resolutions()
    chosen = len(sets) > 1
    # a net's input width depends on its gene where there is a choice of inputs or of resolution,
    # and on the stage's one resolution where that is not 1 (a 1024-pixel image read at 1/2 is 256)
    varied = chosen or resolutions != (1,)
    layouts = tuple(tuple(layout_at(ms, f) for f in resolutions) for ms in sets) \
        if varied or "rows" in stage.connectivity else ()
    return StageSpace(
        stage=name,
        kind=stage.kind,
        inputs=sum(m.width for m in sets[0]),
        input_sets=tuple(tuple(m.name for m in ms) for ms in sets) if chosen else ((),),
        resolutions=resolutions,
        input_widths=(tuple(tuple(sum(w for w, _ in lay) for lay in per) for per in layouts)
                      if varied else ()),
        connectivities=stage.connectivities(),
        input_layouts=layouts if "rows" in stage.connectivity else (),
        outputs=loaded.outputs(name),
        hidden=stage.hidden_values(),
        extra=tuple(tuple(e) for e in stage.extra_layers),
        learning_rates=tuple(stage.train.learning_rate),
        momenta=tuple(stage.train.momentum),
        repeats=stage.repeats,
        max_epochs=stage.train.max_epochs,
        winners_by=stage.winners.by,
        winners_count=stage.winners.count,
        fitness=stage.winners_fitness,
        lower_is_better=routine.lower_is_better if routine is not None else True,
        combos=combos,
    )


def _reused(src: FennSource) -> Winner:
    """A reused FeNN as the one winner of its source."""
    assert src.reuse is not None
    r = src.reuse
    return Winner(f"run:{r.run}", 0, r.net, r.layers, (), r.resolution)  # its inputs: the source's


def _last_hidden(loaded: LoadedDescriptor, fenn: str) -> tuple[int, int]:
    """The fewest and most units a fenn stage's nets can have in their last hidden layer."""
    stage = loaded.stage(fenn)
    lasts = [layers[-1] for layers in stage.hidden_layers()]
    return min(lasts), max(lasts)


def task_template(loaded: LoadedDescriptor, name: str, which: str) -> StageSpace:
    """A Task Net's space before its winners are known, with the smallest (``"min"``) or largest
    (``"max"``) winners its FeNN stages could give: for plans and budgets."""
    per_source: list[list[Winner]] = []
    for src in loaded.fenn_sources(name):
        if src.reuse is not None:
            per_source.append([_reused(src)])
            continue
        assert src.stage is not None
        lo, hi = _last_hidden(loaded, src.stage)
        h = lo if which == "min" else hi
        count = loaded.stage(src.stage).winners.count
        per_source.append([Winner(src.stage, r, f"{src.stage}/?", (0, h, 0)) for r in range(count)])
    return stage_space(loaded, name, tuple(itertools.product(*per_source)))


def _template(loaded: LoadedDescriptor, name: str, which: str) -> StageSpace:
    if isinstance(loaded.stage(name), TaskNetStage):
        return task_template(loaded, name, which)
    return stage_space(loaded, name)


def budget_split(loaded: LoadedDescriptor, seed: int) -> dict[str, int | None]:
    """Each stage's share of the descriptor's budget (None: no budget), fixed in stage order."""
    budget = loaded.descriptor.budget
    if budget is None:
        return dict.fromkeys(loaded.order)
    left = budget
    out: dict[str, int | None] = {}
    for name in loaded.order:
        chooser = make_chooser(loaded.chooser(name), _template(loaded, name, "max"), seed)
        share = min(left, chooser.planned()[2])
        out[name] = share
        left -= share
    return out


class StagedChooser(Chooser):
    """Every stage of a descriptor, each with its own chooser, in dependency order."""

    def __init__(self, loaded: LoadedDescriptor, *, seed: int | None = None) -> None:
        self.loaded = loaded
        self.seed = loaded.descriptor.seed if seed is None else seed
        self.budgets = budget_split(loaded, self.seed)
        self._choosers: dict[str, StageChooser] = {}
        self._spaces: dict[str, StageSpace] = {}
        for name in loaded.order:
            if not isinstance(loaded.stage(name), TaskNetStage):
                self._build(name, stage_space(loaded, name))

    def _build(self, name: str, space: StageSpace) -> StageChooser:
        chooser = make_chooser(self.loaded.chooser(name), space, self.seed, self.budgets[name])
        self._spaces[name] = space
        self._choosers[name] = chooser
        return chooser

    def space(self, name: str) -> StageSpace | None:
        """The stage's space, once known (a Task Net's once its FeNN stages are done)."""
        return self._spaces.get(name)

    def chooser(self, name: str, history: History) -> StageChooser | None:
        """The stage's chooser, or None while a stage it depends on is not done."""
        if name in self._choosers:
            if all(self._done(dep, history) for dep in self.loaded.dependencies(name)):
                return self._choosers[name]
            return None
        if not all(self._done(dep, history) for dep in self.loaded.dependencies(name)):
            return None
        return self._build(name, stage_space(self.loaded, name, self._combos(name, history)))

    def _done(self, name: str, history: History) -> bool:
        chooser = self.chooser(name, history)
        return chooser is not None and chooser.done(history)

    def _combos(self, name: str, history: History) -> tuple[tuple[Winner, ...], ...]:
        per_source: list[tuple[Winner, ...]] = []
        for src in self.loaded.fenn_sources(name):
            if src.reuse is not None:
                per_source.append((_reused(src),))
            else:
                assert src.stage is not None
                per_source.append(select_winners(self._spaces[src.stage], history))
        return tuple(itertools.product(*per_source))  # empty when a FeNN stage has no winner at all

    def winners(self, name: str, history: History) -> tuple[Winner, ...]:
        """A done stage's winners (empty while it is not done)."""
        if not self._done(name, history):
            return ()
        return select_winners(self._spaces[name], history)

    def propose(self, history: History, n: int) -> list[NetChoice]:
        out: list[NetChoice] = []
        h = history
        for name in self.loaded.order:
            if len(out) >= n:
                break
            chooser = self.chooser(name, h)
            if chooser is None:
                continue
            new = chooser.propose(h, n - len(out))
            out.extend(new)
            h = h.with_chosen(new)
        return out

    def done(self, history: History) -> bool:
        return all(self._done(name, history) for name in self.loaded.order)
