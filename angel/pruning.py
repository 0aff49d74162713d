"""Pruners: the Monitor ends nets whose test error is poor before their stop rule does (thesis
B 2.1.4: "kill off networks whose current fitness is low").

A stage's ``pruner:`` judges *units* at fixed epochs. A unit is one net, or, where the stage's
``winners.by`` is ``consistent``, every repeat of one point (layers, learning rate, momentum)
judged together on their mean, so one unlucky seed does not end a good size. A unit's value at an
epoch is its best test error up to that epoch (lower is better): the fitness ANGEL selects nets on.
No unit is judged before ``min_epochs`` (the grace period that guards late bloomers).

* ``median`` (Optuna's ``MedianPruner``): at ``min_epochs`` and every ``interval`` epochs after,
  a unit worse than the median of the other units' values at that epoch is pruned, once at least
  ``startup`` others have one.
* ``asha`` (asynchronous successive halving, Ray Tune's rule): rungs at ``min_epochs x eta^k``; a
  unit reaching a rung continues only if it is among the best ``1/eta`` of the values recorded at
  that rung so far (itself included, at least one kept). Units that arrive together (the nets of
  one fused bundle reach a rung in the same epoch) are judged together, so a stage trained as one
  bundle is halved exactly as synchronous halving would.
* ``halving`` (synchronous successive halving): the same rungs, but a rung is judged only when
  every live unit has reached it; units that arrive after it was judged meet its cut-off.
* ``hyperband``: asha brackets whose first rungs are ``min_epochs x eta^b``, each unit in one
  bracket, drawn from the run's seed and the unit (more units in the aggressive brackets, as
  Hyperband sizes them).

Everything here is pure and deterministic: the same calls in the same order give the same answers,
so a restarted Monitor that replays a run's record (its ``net_judged`` and ``net_finished`` events)
asks the same questions and prunes the same nets.
"""

from __future__ import annotations

import hashlib
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import ClassVar, Final, Literal

__all__ = ["PrunerKind", "PrunerConfig", "Pruner", "MedianPruner", "AshaPruner", "HalvingPruner", "HyperbandPruner",
           "make_pruner", "Judge", "Verdict", "MAX_JUDGED_EPOCHS", "judged_epochs", "cost_bounds", "Judgement",
           "replay"]

PrunerKind = Literal["none", "median", "halving", "asha", "hyperband"]
MAX_JUDGED_EPOCHS: Final = 1000  # epochs a stage's nets are judged at (each one a fitness report per bundle)


@dataclass(frozen=True)
class PrunerConfig:
    """A stage's pruner with its defaults filled in (``descriptor.PrunerSpec.config``)."""

    kind: PrunerKind
    min_epochs: int
    max_epochs: int
    eta: int = 3
    interval: int = 0  # median: epochs between judgements (0: min_epochs)
    startup: int = 5  # median: other units with a value before any is pruned
    seed: int = 0  # hyperband: the run's seed, for the brackets' draw

    @property
    def every(self) -> int:
        return self.interval or self.min_epochs


def _rungs(first: int, eta: int, max_epochs: int) -> tuple[int, ...]:
    """``first x eta^k`` below ``max_epochs`` (a net at max_epochs has ended: nothing to save)."""
    out, r = [], first
    while r < max_epochs:
        out.append(r)
        r *= eta
    return tuple(out)


def _brackets(cfg: PrunerConfig) -> int:
    return max(1, len(_rungs(cfg.min_epochs, cfg.eta, cfg.max_epochs)))


def judged_epochs(cfg: PrunerConfig) -> tuple[int, ...]:
    """Every epoch a unit may be judged at, ascending: where a Trainer reports its nets' best test
    errors exactly, whatever its live stream's rate."""
    if cfg.kind == "none":
        return ()
    if cfg.kind == "median":
        return tuple(range(cfg.min_epochs, cfg.max_epochs, cfg.every))
    if cfg.kind == "hyperband":
        first = _rungs(cfg.min_epochs, cfg.eta, cfg.max_epochs)
        return tuple(sorted({r for b in range(len(first)) for r in _rungs(first[b], cfg.eta, cfg.max_epochs)}))
    return _rungs(cfg.min_epochs, cfg.eta, cfg.max_epochs)


def _cutoff(values: Iterable[float], eta: int) -> float:
    """The worst value among the best ``1/eta`` (at least one kept)."""
    ordered = sorted(values)
    return ordered[max(1, len(ordered) // eta) - 1]


def _worse(value: float, than: float) -> bool:
    return value > than or (math.isnan(value) and not math.isnan(than))


class Pruner(ABC):
    """One stage's pruning rule over units (opaque keys) and their values at judged epochs."""

    kind: ClassVar[PrunerKind]
    waits: ClassVar[bool] = False  # judges a rung only once no live unit is still to reach it

    def __init__(self, cfg: PrunerConfig) -> None:
        self.cfg = cfg
        self.recorded: dict[int, dict[str, float]] = {e: {} for e in self.epochs()}

    def epochs(self) -> tuple[int, ...]:
        return judged_epochs(self.cfg)

    @abstractmethod
    def judge(self, epoch: int, arrived: Mapping[str, float], waiting: int) -> set[str]:
        """Record ``arrived`` (units' values at ``epoch``, reached together; a unit already
        recorded there is not judged again) and return the units to prune now. ``waiting``: live
        units that have not reached ``epoch`` yet (only a synchronous rule waits for them; it is
        asked again, with nothing arrived, whenever that count falls)."""

    def _record(self, epoch: int, arrived: Mapping[str, float]) -> dict[str, float]:
        rec = self.recorded.get(epoch)
        if rec is None:
            return {}
        new = {u: v for u, v in sorted(arrived.items()) if u not in rec}
        rec.update(new)
        return new


class MedianPruner(Pruner):
    kind = "median"

    def judge(self, epoch: int, arrived: Mapping[str, float], waiting: int) -> set[str]:
        new = self._record(epoch, arrived)
        rec = self.recorded.get(epoch, {})
        out = set()
        for u, v in new.items():
            others = sorted(w for x, w in rec.items() if x != u)
            if len(others) < max(1, self.cfg.startup):
                continue
            k = len(others)
            median = others[k // 2] if k % 2 else (others[k // 2 - 1] + others[k // 2]) / 2
            if _worse(v, median):
                out.add(u)
        return out


class AshaPruner(Pruner):
    kind = "asha"

    def __init__(self, cfg: PrunerConfig, first: int | None = None) -> None:
        self._first = cfg.min_epochs if first is None else first
        super().__init__(cfg)

    def epochs(self) -> tuple[int, ...]:
        return _rungs(self._first, self.cfg.eta, self.cfg.max_epochs)

    def judge(self, epoch: int, arrived: Mapping[str, float], waiting: int) -> set[str]:
        new = self._record(epoch, arrived)
        if not new:
            return set()
        cut = _cutoff(self.recorded[epoch].values(), self.cfg.eta)
        return {u for u, v in new.items() if _worse(v, cut)}


class HalvingPruner(Pruner):
    kind = "halving"
    waits = True

    def __init__(self, cfg: PrunerConfig) -> None:
        super().__init__(cfg)
        self.cut: dict[int, float] = {}  # rungs judged -> their cut-off

    def epochs(self) -> tuple[int, ...]:
        return _rungs(self.cfg.min_epochs, self.cfg.eta, self.cfg.max_epochs)

    def judge(self, epoch: int, arrived: Mapping[str, float], waiting: int) -> set[str]:
        new = self._record(epoch, arrived)
        rec = self.recorded.get(epoch)
        if rec is None:
            return set()
        if epoch in self.cut:  # judged already: a late unit meets that rung's cut-off
            return {u for u, v in new.items() if _worse(v, self.cut[epoch])}
        if waiting > 0 or not rec:
            return set()
        cut = self.cut[epoch] = _cutoff(rec.values(), self.cfg.eta)
        return {u for u, v in rec.items() if _worse(v, cut)}


class HyperbandPruner(Pruner):
    kind = "hyperband"

    def __init__(self, cfg: PrunerConfig) -> None:
        first = _rungs(cfg.min_epochs, cfg.eta, cfg.max_epochs)
        self.brackets = [AshaPruner(cfg, r) for r in first]
        # Hyperband's bracket sizes: bracket b (b halvings fewer than the most aggressive) gets
        # ceil(B / (B - b) x eta^(B - 1 - b)) of every round's units
        n = len(first)
        self.weights = [math.ceil(n / (n - b) * cfg.eta ** (n - 1 - b)) for b in range(n)]
        self.of: dict[str, int] = {}
        super().__init__(cfg)

    def bracket(self, unit: str) -> int:
        b = self.of.get(unit)
        if b is None:
            digest = hashlib.sha256(f"{self.cfg.seed}:{unit}".encode()).digest()
            x = int.from_bytes(digest[:8], "big") % sum(self.weights)
            b = 0
            while x >= self.weights[b]:
                x -= self.weights[b]
                b += 1
            self.of[unit] = b
        return b

    def judge(self, epoch: int, arrived: Mapping[str, float], waiting: int) -> set[str]:
        self._record(epoch, arrived)
        out: set[str] = set()
        for b, pruner in enumerate(self.brackets):
            mine = {u: v for u, v in arrived.items() if self.bracket(u) == b}
            if mine:
                out |= pruner.judge(epoch, mine, waiting)
        return out


_KINDS: Final[dict[str, type[Pruner]]] = {"median": MedianPruner, "asha": AshaPruner, "halving": HalvingPruner,
                                          "hyperband": HyperbandPruner}


def make_pruner(cfg: PrunerConfig) -> Pruner | None:
    """The pruner a stage asks for (None for ``none``)."""
    return None if cfg.kind == "none" else _KINDS[cfg.kind](cfg)


@dataclass(frozen=True)
class Verdict:
    """Nets to prune: all live nets of the units a pruner ended at ``epoch``, with why."""

    net_ids: tuple[str, ...]
    epoch: int
    reason: str


class Judge:
    """One stage's pruner, fed net by net: repeats of a unit are gathered into its value (their
    mean; a repeat that ended is counted at its final best, or as infinitely bad where its
    fitness does not count), and a pruned unit's nets are named together.

    The Monitor tells it of every net of the stage (:meth:`add`), each judged epoch's best test
    error a Trainer reported (:meth:`heard`) and each net's end (:meth:`ended`)."""

    def __init__(self, pruner: Pruner) -> None:
        self.pruner = pruner
        self.epochs: frozenset[int] = frozenset(pruner.epochs())
        self.units: dict[str, list[str]] = {}  # unit -> its nets
        self.unit_of: dict[str, str] = {}
        self.values: dict[tuple[str, int], float] = {}  # (net, epoch) -> best test error to that epoch
        self.final: dict[str, float] = {}  # an ended net -> its value from then on
        self.pruned: dict[str, int] = {}  # pruned units -> the epoch they were pruned at
        self.live: set[str] = set()  # units not pruned with a net that has not ended
        self.arrived: dict[int, set[str]] = {e: set() for e in self.epochs}  # epoch -> live units judged there

    def add(self, net_id: str, unit: str) -> None:
        if net_id in self.unit_of:
            return
        self.unit_of[net_id] = unit
        self.units.setdefault(unit, []).append(net_id)
        if unit not in self.pruned:
            self.live.add(unit)

    def wants(self, net_id: str, epoch: int) -> bool:
        """Whether :meth:`heard` would take this (a net of the stage, a judged epoch, not yet told)."""
        return (net_id in self.unit_of and epoch in self.epochs and (net_id, epoch) not in self.values
                and net_id not in self.final)

    def heard(self, reports: Iterable[tuple[str, int, float]]) -> list[Verdict]:
        """One Trainer report: (net, judged epoch, its best test error up to there) for nets that
        got there together; the units it completes are judged together, epoch by epoch."""
        ready: dict[int, list[str]] = {}
        for net_id, epoch, value in reports:
            if self.wants(net_id, epoch):
                self.values[(net_id, epoch)] = value
                ready.setdefault(epoch, []).append(self.unit_of[net_id])
        out: list[Verdict] = []
        for epoch in sorted(ready):
            batch = {}
            for unit in dict.fromkeys(ready[epoch]):
                v = self._value(unit, epoch)
                if v is not None:
                    batch[unit] = v
            if batch:
                self.arrived[epoch].update(batch)
                verdict = self._decide(epoch, batch)
                if verdict is not None:
                    out.append(verdict)
        return out

    def ended(self, net_id: str, value: float) -> list[Verdict]:
        """``net_id`` ended; ``value``: its best test error (``inf`` where its fitness does not count)."""
        unit = self.unit_of.get(net_id)
        if unit is None or net_id in self.final:
            return []
        self.final[net_id] = value
        out: list[Verdict] = []
        if unit in self.live and all(n in self.final for n in self.units[unit]):
            self._gone(unit)
        for epoch in sorted(self.epochs):  # a unit whose last repeat ended may now have a value
            mean = self._value(unit, epoch)
            if mean is not None:
                self.arrived[epoch].add(unit)
                v = self._decide(epoch, {unit: mean})
                if v is not None:
                    out.append(v)
        if self.pruner.waits:  # one fewer to wait for
            for epoch in sorted(self.epochs):
                v = self._decide(epoch, {})
                if v is not None:
                    out.append(v)
        return out

    def waiting(self, epoch: int) -> int:
        return len(self.live) - len(self.arrived[epoch])

    def _gone(self, unit: str) -> None:
        self.live.discard(unit)
        for arrived in self.arrived.values():
            arrived.discard(unit)

    def _value(self, unit: str, epoch: int) -> float | None:
        """A live unit's value at ``epoch`` once every repeat has one (None before, or if judged there)."""
        if unit in self.pruned or unit not in self.live or unit in self.arrived[epoch]:
            return None
        vals = []
        for n in self.units[unit]:
            v = self.values.get((n, epoch))
            if v is None:
                v = self.final.get(n)
            if v is None:
                return None  # a repeat has not got there yet
            vals.append(v)
        if all(n in self.final for n in self.units[unit]):
            return None  # every repeat ended: nothing left to save
        return sum(vals) / len(vals)

    def _decide(self, epoch: int, arrived: dict[str, float]) -> Verdict | None:
        units = self.pruner.judge(epoch, arrived, self.waiting(epoch))
        units = {u for u in units if u not in self.pruned and u in self.live}
        if not units:
            return None
        nets: list[str] = []
        for u in sorted(units):
            self.pruned[u] = epoch
            self._gone(u)
            nets.extend(n for n in self.units[u] if n not in self.final)
        if not nets:
            return None
        values = [self.pruner.recorded[epoch][u] for u in sorted(units)]
        cfg = self.pruner.cfg
        return Verdict(tuple(nets), epoch, f"{cfg.kind} at epoch {epoch}: best test error "
                                           f"{_fmt(values)} against the stage's others")


Judgement = tuple[str, tuple[tuple[str, int, float], ...]]
"""One entry of a run's record as the pruners read it (the store's fold, ``RunState.judgements``):
``("judged", ((net, epoch, best test error), ...))`` for one Trainer report, ``("ended", ((net, 0,
value),))`` for a net's result, ``("restarted", ((net, 0, 0.0),))`` for a net a user restarted."""


def replay(record: Iterable[Judgement], judge_of: Callable[[str], Judge | None],
           failed: Iterable[str] = ()) -> Iterator[tuple[str, str, Verdict | None]]:
    """The stages' judges asked again what a run's record says they were asked, in its order:
    ``("pruned", net, verdict)`` for each verdict (``net``: a net it was about), ``("restarted", net,
    None)`` for a restart. ``judge_of``: a net's stage's judge (None: no pruner, or no such net);
    ``failed``: nets given up on, which the record's results do not hold (they end at ``inf``).
    A restarted Monitor and ``angel report`` replay through this one rule."""
    told: set[str] = set()
    for what, reports in record:
        if what == "judged":
            by_judge: dict[int, tuple[Judge, list[tuple[str, int, float]]]] = {}
            for item in reports:
                j = judge_of(item[0])
                if j is not None:
                    by_judge.setdefault(id(j), (j, []))[1].append(item)
            for j, items in by_judge.values():
                for v in j.heard(items):
                    yield "pruned", v.net_ids[0], v
            continue
        net = reports[0][0] if reports else None
        j = judge_of(net) if net is not None else None
        if net is None or j is None:
            continue
        if what == "restarted":
            yield "restarted", net, None
            continue
        told.add(net)
        for v in j.ended(net, reports[0][2]):
            yield "pruned", net, v
    for net in failed:
        if net not in told and (j := judge_of(net)) is not None:
            for v in j.ended(net, math.inf):
                yield "pruned", net, v


def _fmt(values: list[float]) -> str:
    if len(values) == 1:
        return f"{values[0]:.6g}"
    return f"{min(values):.6g}..{max(values):.6g}"


def cost_bounds(cfg: PrunerConfig, units: list[int]) -> tuple[int, int]:
    """(least, most) weight adjustments a stage can spend under ``cfg``: ``units`` holds each
    unit's connections (summed over its repeats); every net runs to ``max_epochs`` unless pruned
    (a stop rule may end nets sooner still, and a pruned net stops a few epochs after its rung).

    Synchronous halving keeps exactly ``max(1, n // eta)`` of ``n`` units at each rung: the least
    is the cheapest units surviving, the most the dearest. The others never wait and may keep every
    unit (the most is the whole grid); at the least, all but one unit (asha, hyperband) or all but
    ``startup`` (median) end at their first judgement."""
    top = cfg.max_epochs
    grid = sum(units) * top
    if cfg.kind == "none" or not units:
        return grid, grid
    cheap = sorted(units)
    if cfg.kind == "halving":
        rungs = _rungs(cfg.min_epochs, cfg.eta, top)

        def spend(order: list[int]) -> int:
            total, alive, start = 0, list(order), 0
            for r in rungs:
                total += sum(alive) * (r - start)
                alive, start = alive[:max(1, len(alive) // cfg.eta)], r
            return total + sum(alive) * (top - start)

        return spend(cheap), spend(cheap[::-1])
    keep = min(len(units), cfg.startup if cfg.kind == "median" else 1)
    least = sum(cheap[:keep]) * top + sum(cheap[keep:]) * cfg.min_epochs
    return least, grid
