"""The Chooser interface: what has happened so far -> the next nets to train (appendix B 2.1.1).

A :class:`Chooser` sees an immutable :class:`History` -- every net chosen so far and the results
that have come back, with their fitness -- and proposes up to ``n`` more :class:`NetChoice`\\ s.

Contract, for every implementation (``tests/angel/test_netmaker_contract.py`` checks it on all):

* **Deterministic.** Proposals are a function of the chooser's construction (its stage's search
  space, the run's seed, its budget) and of the *set* of results in the history: not of the order
  results arrived in, nor of how the proposals were split between calls. Randomness comes only
  from generators seeded by :func:`derive_seed` from the run seed and fixed labels; collections
  are sorted canonically before anything depends on their order; nothing reads a clock.
* **No repeats.** Nothing already in ``history.chosen`` is proposed, nor anything twice.
* **Limits.** At most ``n`` choices per call; the planned cost (weight adjustments at max
  epochs) of all the stage's chosen nets never exceeds the chooser's budget.
* **Done.** :meth:`Chooser.done` is true once the chooser will never propose again and every net
  it chose has a result.

A chooser serves one run, whose history only grows; it may cache what it derived from results it
has seen (they never change).
"""

from __future__ import annotations

import hashlib
import itertools
import math
from abc import ABC, abstractmethod
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Literal

from angel.outcomes import Ending
from angel.ranking import OK_STATUSES, Point, Repeat, rank, repeat_value, score
from mammoth_core.accounting import connections
from mammoth_core.spec import Fields, Layout, count_connections, fields_for

__all__ = [
    "Index", "Winner", "NetChoice", "ChoiceResult", "History", "StageSpace", "Chooser", "StageChooser",
    "derive_seed", "select_winners", "fmt_number", "OK_STATUSES",
]

Index = tuple[int, int, int, int, int, int, int, int]
"""A point of a stage's space by axis: (winner combination, extra-layer alternative, first-hidden-layer
size, learning rate, momentum, raw-input alternative, resolution, connectivity) -- each an index into
the space's list for that axis."""



def derive_seed(*parts: object) -> int:
    """A 63-bit seed from labels (run seed, stage, architecture, repeat, ...): same labels, same seed."""
    text = "\x1f".join(str(p) for p in parts).encode()
    return int.from_bytes(hashlib.sha256(text).digest()[:8], "big") & (2**63 - 1)


def fmt_number(x: float) -> str:
    """Short, exact-enough text for a learning rate or momentum in a net id (``0.002``, ``1e-05``)."""
    return f"{x:.6g}"


@dataclass(frozen=True, order=True)
class Winner:
    """A trained FeNN a Task Net reads: where it came from, its rank there, its net id and layers.

    ``source`` is the fenn stage's name, or ``run:RUN_ID`` for a FeNN reused from an earlier run.
    Its last hidden layer's units are the Task Net inputs it gives. ``inputs`` are the modalities it
    reads where its stage chose them (empty: its stage's only set), ``resolution`` the factor its
    images are reduced by.
    """

    source: str
    rank: int
    net_id: str
    layers: tuple[int, ...]
    inputs: tuple[str, ...] = ()
    resolution: int = 1

    @property
    def hidden(self) -> int:
        return self.layers[-2]


@dataclass(frozen=True, order=True)
class NetChoice:
    """One net to train: its stage, layers, learning parameters, repeat and (Task Nets) FeNN winners.

    Frozen, hashable and ordered: the field order is the canonical order choices sort in.
    ``layers`` runs inputs first; a Task Net's inputs are its winners' hidden units plus its
    additional raw inputs. ``inputs`` names the raw modalities read where the stage chooses among
    alternatives (empty: the stage's only set); ``resolution`` is the factor its raw images are
    reduced by. Repeats of one point differ only in ``repeat`` (their initial weights).
    """

    stage: str
    layers: tuple[int, ...]
    learning_rate: float
    momentum: float
    winners: tuple[Winner, ...]
    repeat: int
    max_epochs: int = field(compare=False)
    inputs: tuple[str, ...] = ()
    resolution: int = 1
    connectivity: str = "full"  # or "rows": receptive fields over bands of image rows
    weights: int = field(default=0, compare=False)  # its connections where not dense (0: dense)

    @property
    def architecture(self) -> str:
        return "-".join(str(n) for n in self.layers)

    @property
    def hidden(self) -> tuple[int, ...]:
        return self.layers[1:-1]

    @property
    def point(self) -> tuple[object, ...]:
        """Everything but the repeat: what repeats of one architecture share."""
        return (self.stage, self.layers, self.learning_rate, self.momentum, self.winners, self.inputs, self.resolution,
                self.connectivity)

    @property
    def connections(self) -> int:
        return self.weights or connections(self.layers)

    @property
    def cost(self) -> int:
        """Planned weight adjustments: connections x max epochs (what budgets count)."""
        return self.connections * self.max_epochs


@dataclass(frozen=True)
class ChoiceResult:
    """How a chosen net ended: its status and the fitness routines' values at its best epoch."""

    choice: NetChoice
    status: Ending = "finished"
    fitness: Mapping[str, float] = field(default_factory=dict)
    best_epoch: int | None = None
    epochs: int = 0
    weight_adjustments: int = 0
    reason: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "fitness", MappingProxyType(dict(self.fitness)))

    @property
    def ok(self) -> bool:
        return self.status in OK_STATUSES

    def value(self, name: str, lower_is_better: bool = True) -> float:
        """The fitness to rank on, lower better: inf for a failed net or a missing/NaN value
        (:mod:`angel.ranking`, rule 1)."""
        return repeat_value(self.fitness.get(name), self.ok, lower_is_better)


class _Core:
    """The shared, append-only record behind every :class:`History` of one lineage.

    ``chosen`` and ``log`` only ever grow, so a history is a prefix of them (its two lengths).
    The aggregates (``current`` results, ``pending`` and planned ``cost`` per stage) describe the
    *head*, the longest history, so that the history a coordinator keeps extending answers in
    constant time however many nets it holds; an older history computes the same from its prefix.
    """

    __slots__ = ("chosen", "pos", "by_stage", "log", "at", "current", "pending", "cost")

    def __init__(self) -> None:
        self.chosen: list[NetChoice] = []
        self.pos: dict[NetChoice, int] = {}
        self.by_stage: dict[str, list[NetChoice]] = {}
        self.log: list[tuple[NetChoice, ChoiceResult | None]] = []  # results in order; None: forgotten
        self.at: dict[NetChoice, list[int]] = {}  # choice -> its entries in ``log``
        self.current: dict[NetChoice, ChoiceResult] = {}
        self.pending: dict[str, set[NetChoice]] = {}
        self.cost: dict[str, int] = {}

    def choose(self, more: list[NetChoice]) -> None:
        seen = set()
        for c in more:
            if c in self.pos or c in seen:
                raise ValueError("a net was chosen twice")
            seen.add(c)
        for c in more:
            self.pos[c] = len(self.chosen)
            self.chosen.append(c)
            self.by_stage.setdefault(c.stage, []).append(c)
            self.cost[c.stage] = self.cost.get(c.stage, 0) + c.cost
            if c not in self.current:
                self.pending.setdefault(c.stage, set()).add(c)

    def record(self, more: list[ChoiceResult]) -> None:
        seen = set()
        for r in more:
            if r.choice in self.current or r.choice in seen:
                raise ValueError(f"two results for {r.choice}")
            seen.add(r.choice)
        for r in more:
            self._entry(r.choice, r)
            self.current[r.choice] = r
            self.pending.get(r.choice.stage, set()).discard(r.choice)

    def forget(self, choices: Iterable[NetChoice]) -> None:
        for c in dict.fromkeys(choices):
            if c in self.current:
                self._entry(c, None)
                del self.current[c]
                if c in self.pos:
                    self.pending.setdefault(c.stage, set()).add(c)

    def _entry(self, c: NetChoice, r: ChoiceResult | None) -> None:
        self.at.setdefault(c, []).append(len(self.log))
        self.log.append((c, r))


class History:
    """What has happened so far: nets chosen (in the order chosen) and results (a mapping, no order).

    Immutable; ``with_chosen`` / ``with_results`` / ``without_results`` return new histories.
    Results are keyed by choice, so two histories holding the same results are equal whatever
    order they came in. Extending the newest history of a lineage costs O(added), not O(held):
    histories share one append-only record (an older one is a prefix of it), and extending an
    older one copies its prefix first.
    """

    __slots__ = ("_core", "_n", "_m", "_cache")

    def __init__(self, chosen: Iterable[NetChoice] = (), results: Iterable[ChoiceResult] = ()) -> None:
        core = _Core()
        core.choose(list(chosen))
        core.record(list(results))
        self._core, self._n, self._m = core, len(core.chosen), len(core.log)
        self._cache: dict[str, object] = {}

    @classmethod
    def _view(cls, core: _Core, n: int, m: int) -> History:
        h = cls.__new__(cls)
        h._core, h._n, h._m, h._cache = core, n, m, {}
        return h

    @property
    def _head(self) -> bool:
        return self._n == len(self._core.chosen) and self._m == len(self._core.log)

    def _fork(self) -> History:
        return History(self.chosen, self.results.values())

    @property
    def chosen(self) -> tuple[NetChoice, ...]:
        if "chosen" not in self._cache:
            self._cache["chosen"] = tuple(self._core.chosen[: self._n])
        return self._cache["chosen"]  # type: ignore[return-value]

    @property
    def results(self) -> Mapping[NetChoice, ChoiceResult]:
        if "results" not in self._cache:
            if self._head:
                res = dict(self._core.current)
            else:
                res = {}
                for c, r in self._core.log[: self._m]:
                    if r is None:
                        res.pop(c, None)
                    else:
                        res[c] = r
            self._cache["results"] = MappingProxyType(res)
        return self._cache["results"]  # type: ignore[return-value]

    def __len__(self) -> int:
        return self._n

    def __contains__(self, choice: object) -> bool:
        i = self._core.pos.get(choice)  # type: ignore[call-overload]
        return i is not None and i < self._n

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, History):
            return NotImplemented
        return set(self.chosen) == set(other.chosen) and dict(self.results) == dict(other.results)

    __hash__ = None  # type: ignore[assignment]

    def result(self, choice: NetChoice) -> ChoiceResult | None:
        if self._head:
            return self._core.current.get(choice)
        for i in reversed(self._core.at.get(choice, ())):
            if i < self._m:
                return self._core.log[i][1]
        return None

    def pending(self, stage: str | None = None) -> tuple[NetChoice, ...]:
        """Chosen nets without a result (of one stage, or all), in the order chosen."""
        pool = self.chosen if stage is None else self.for_stage(stage)
        return tuple(c for c in pool if self.result(c) is None)

    def has_pending(self, stage: str | None = None) -> bool:
        """Whether any chosen net (of one stage, or any) still waits for its result."""
        if not self._head:
            return bool(self.pending(stage))
        p = self._core.pending
        return any(p.values()) if stage is None else bool(p.get(stage))

    def pending_count(self) -> int:
        """How many chosen nets still wait for their result."""
        if not self._head:
            return len(self.pending())
        return sum(len(p) for p in self._core.pending.values())

    def for_stage(self, stage: str) -> tuple[NetChoice, ...]:
        key = f"stage:{stage}"
        if key not in self._cache:
            members = self._core.by_stage.get(stage, [])
            if self._n < len(self._core.chosen):
                members = [c for c in members if self._core.pos[c] < self._n]
            self._cache[key] = tuple(members)
        return self._cache[key]  # type: ignore[return-value]

    def stage_cost(self, stage: str) -> int:
        """Planned weight adjustments of the stage's chosen nets."""
        if self._n == len(self._core.chosen):
            return self._core.cost.get(stage, 0)
        return sum(c.cost for c in self.for_stage(stage))

    def with_chosen(self, more: Iterable[NetChoice]) -> History:
        more = list(more)
        if not more:
            return self
        core = self._core
        if self._m == len(core.log) and core.chosen[self._n: self._n + len(more)] == more:
            return History._view(core, self._n + len(more), self._m)  # already there (a sibling made it)
        if not self._head:
            return self._fork().with_chosen(more)
        core.choose(more)
        return History._view(core, len(core.chosen), self._m)

    def with_results(self, more: Iterable[ChoiceResult]) -> History:
        more = list(more)
        if not more:
            return self
        if not self._head:
            return self._fork().with_results(more)
        self._core.record(more)
        return History._view(self._core, self._n, len(self._core.log))

    def without_results(self, choices: Iterable[NetChoice]) -> History:
        """The same nets chosen, these ones' results forgotten (a user restarted them)."""
        if not self._head:
            return self._fork().without_results(choices)
        before = len(self._core.log)
        self._core.forget(choices)
        return self if len(self._core.log) == before else History._view(self._core, self._n, len(self._core.log))

    def __repr__(self) -> str:
        return f"History({self._n} chosen, {len(self.results)} results)"


@dataclass(frozen=True)
class StageSpace:
    """One stage's search space, with its shapes resolved: every point a chooser may pick.

    Axes (see :data:`Index`): ``combos`` (a Task Net's FeNN-winner combinations; ``((),)``
    otherwise), ``extra`` (hidden layers after the first), ``hidden`` (first-hidden-layer sizes,
    ascending), ``learning_rates``, ``momenta``, ``input_sets`` (alternatives of raw modalities;
    ``((),)``: the stage's one set) and ``resolutions`` (reduction factors, ascending). Each point
    trains ``repeats`` times. ``inputs`` is the raw inputs' width; where the stage has more than one
    input set or resolution, ``input_widths[s][r]`` is set ``s``'s width at resolution ``r``. A Task
    Net adds its combination's FeNN hidden units.
    """

    stage: str
    kind: str
    inputs: int
    outputs: int
    hidden: tuple[int, ...]
    extra: tuple[tuple[int, ...], ...]
    learning_rates: tuple[float, ...]
    momenta: tuple[float, ...]
    repeats: int
    max_epochs: int
    winners_by: Literal["best", "consistent"] = "consistent"
    winners_count: int = 1
    fitness: str = "sse"
    lower_is_better: bool = True
    combos: tuple[tuple[Winner, ...], ...] = ((),)
    input_sets: tuple[tuple[str, ...], ...] = ((),)
    resolutions: tuple[int, ...] = (1,)
    input_widths: tuple[tuple[int, ...], ...] = ()
    connectivities: tuple[str, ...] = ("full",)
    # [input set][resolution]: the raw inputs' blocks, each (width, image shape), where rows is tried
    input_layouts: tuple[tuple[Layout, ...], ...] = ()

    def __post_init__(self) -> None:
        want = (len(self.input_sets), len(self.resolutions))
        if want != (1, 1) and (len(self.input_widths) != want[0] or any(len(w) != want[1] for w in self.input_widths)):
            raise ValueError(f"input_widths must be {want[0]} x {want[1]} (input sets x resolutions)")
        if "rows" in self.connectivities and (len(self.input_layouts) != want[0]
                                               or any(len(x) != want[1] for x in self.input_layouts)):
            raise ValueError(f"input_layouts must be {want[0]} x {want[1]} (input sets x resolutions) where rows is tried")

    @property
    def dims(self) -> tuple[int, int, int, int, int, int, int, int]:
        return (len(self.combos), len(self.extra), len(self.hidden), len(self.learning_rates), len(self.momenta),
                len(self.input_sets), len(self.resolutions), len(self.connectivities))

    @property
    def size(self) -> int:
        return math.prod(self.dims)

    def indices(self) -> Iterator[Index]:
        """Every point in canonical order (combination, extra layers, hidden units, rate, momentum,
        inputs, resolution)."""
        yield from itertools.product(*(range(d) for d in self.dims))

    def unravel(self, flat: int) -> Index:
        out = []
        for d in reversed(self.dims):
            flat, r = divmod(flat, d)
            out.append(r)
        return tuple(reversed(out))  # type: ignore[return-value]

    def raw_width(self, s: int, r: int) -> int:
        """Raw inputs of input set ``s`` at resolution ``r`` (indices)."""
        return self.input_widths[s][r] if self.input_widths else self.inputs

    def layers(self, idx: Index) -> tuple[int, ...]:
        c, e, h, _, _, s, r, _ = idx
        fed = sum(w.hidden for w in self.combos[c])
        return (self.raw_width(s, r) + fed, self.hidden[h], *self.extra[e], self.outputs)

    def fields(self, idx: Index) -> Fields:
        """The first layer's receptive fields at this point (() where it is dense)."""
        _, _, h, _, _, s, r, k = idx
        if self.connectivities[k] == "full":
            return ()
        return fields_for(self.connectivities[k], self.input_layouts[s][r], self.hidden[h])

    def connections(self, idx: Index) -> int:
        """Its weights (biases not counted): a first layer with receptive fields counts its own."""
        return count_connections(self.layers(idx), self.fields(idx))

    def choice(self, idx: Index, repeat: int) -> NetChoice:
        c, _, _, lr, m, s, r, k = idx
        rows = self.connectivities[k] != "full"
        return NetChoice(self.stage, self.layers(idx), self.learning_rates[lr], self.momenta[m],
                         self.combos[c], repeat, self.max_epochs, self.input_sets[s], self.resolutions[r],
                         self.connectivities[k], self.connections(idx) if rows else 0)

    def classes(self) -> Iterator[tuple[tuple[int, ...], int, int]]:
        """Each architecture of the space (layers, per input set, resolution and connectivity) with
        how many points share it (rates x momenta) and its connections."""
        per = len(self.learning_rates) * len(self.momenta)
        c, e, h, _, _, s, r, k = self.dims
        for ci, ei, hi, si, ri, ki in itertools.product(range(c), range(e), range(h), range(s), range(r), range(k)):
            idx = (ci, ei, hi, 0, 0, si, ri, ki)
            yield self.layers(idx), per, self.connections(idx)

    def cost(self, idx: Index) -> int:
        return self.connections(idx) * self.max_epochs

    def net_id(self, choice: NetChoice) -> str:
        """Stable, readable: ``range_fenn/1024-9-11/lr0.002/r2``.

        Momentum appears when the stage sweeps it (``/m0.9``); Task Nets whose FeNN stages give
        more than one winner name the winners' ranks (``/w0.1``, in ``fenns`` order); a stage that
        chooses its raw inputs names them (``/range+colour``), one that sweeps resolution the
        reduction (``/res2``).
        """
        parts = [choice.stage]
        if len(self.combos) > 1:
            parts.append("w" + ".".join(str(w.rank) for w in choice.winners))
        if len(self.input_sets) > 1:
            parts.append("+".join(choice.inputs))
        if len(self.resolutions) > 1:
            parts.append(f"res{choice.resolution}")
        if len(self.connectivities) > 1 or choice.connectivity != "full":
            parts.append(choice.connectivity)
        parts += [choice.architecture, f"lr{fmt_number(choice.learning_rate)}"]
        if len(self.momenta) > 1:
            parts.append(f"m{fmt_number(choice.momentum)}")
        parts.append(f"r{choice.repeat}")
        return "/".join(parts)


def _point_scores(space: StageSpace, history: History) -> list[Point[NetChoice]]:
    """The stage's points with a result, scored by :mod:`angel.ranking` (unranked ones left out)."""
    groups: dict[tuple[object, ...], list[NetChoice]] = {}
    for c in history.for_stage(space.stage):
        if history.result(c) is not None:
            groups.setdefault(c.point, []).append(c)
    out = []
    for point, members in groups.items():
        repeats = []
        for c in members:
            r = history.result(c)
            assert r is not None
            repeats.append(Repeat(c.repeat, r.value(space.fitness, space.lower_is_better), c))
        scored = score(point, members[0].connections, repeats)
        if scored is not None:
            out.append(scored)
    return out


def select_winners(space: StageSpace, history: History, count: int | None = None) -> tuple[Winner, ...]:
    """The stage's winning nets, best first (at most ``count``, default the space's).

    Ranked by :mod:`angel.ranking` on the stage's ``winners_by`` (``best``: the point's best
    repeat; ``consistent``: the mean over its repeats, a failed repeat counting as infinitely bad;
    ties to the better best repeat (``consistent``), fewer connections, then canonical order). A
    point's winning net is its best repeat (the lowest repeat on a tie).
    """
    ranked = rank(_point_scores(space, history), space.winners_by)
    n = space.winners_count if count is None else count
    return tuple(Winner(space.stage, i, space.net_id(p.top.net), p.top.net.layers, p.top.net.inputs,
                        p.top.net.resolution) for i, p in enumerate(ranked[:n]))


class Chooser(ABC):
    """Decides the next nets to train from what has happened so far. See the module's contract."""

    @abstractmethod
    def propose(self, history: History, n: int) -> list[NetChoice]:
        """Up to ``n`` new nets to train, given ``history``; fewer (or none) when waiting or done."""

    def done(self, history: History) -> bool:
        """True once nothing more will be proposed and every chosen net has a result."""
        return not self.propose(history, 1) and not self._pending(history)

    def _pending(self, history: History) -> bool:
        return history.has_pending()


class StageChooser(Chooser):
    """A chooser for one stage: a deterministic sequence of choices, cut at the budget.

    Subclasses give :meth:`sequence` -- every choice they would make given the results so far,
    in order, ending early where the next ones depend on results not yet in. ``propose`` skips what
    was chosen already and stops at the first choice the budget cannot pay for.
    """

    def __init__(self, space: StageSpace, seed: int, budget: int | None = None) -> None:
        self.space = space
        self.seed = seed
        self.budget = budget
        self._prefix: list[NetChoice] = []  # leading choices of the sequence known to be chosen

    @abstractmethod
    def sequence(self, history: History) -> Iterator[NetChoice]:
        """The choices this chooser makes, in order, as far as the results in ``history`` allow."""

    def planned(self) -> tuple[int, int, int]:
        """(nets, least cost, most cost) it would choose without a budget, cost in weight adjustments."""
        seq = list(self.sequence(History()))
        cost = sum(c.cost for c in seq)
        return len(seq), cost, cost

    def propose(self, history: History, n: int) -> list[NetChoice]:
        if n <= 0:
            return []
        spent = history.stage_cost(self.space.stage)
        out: list[NetChoice] = []
        if self._prefix and self._prefix[-1] not in history:
            self._prefix = []  # another history than before: start again
        skip = len(self._prefix)
        for i, choice in enumerate(itertools.islice(self.sequence(history), skip, None), start=skip):
            if choice in history:
                if i == len(self._prefix):
                    self._prefix.append(choice)  # a history only grows: never look at it again
                continue
            if self.budget is not None and spent + choice.cost > self.budget:
                break
            out.append(choice)
            spent += choice.cost
            if len(out) >= n:
                break
        return out

    def _pending(self, history: History) -> bool:
        return history.has_pending(self.space.stage)
