"""The Chooser contract, run over every chooser (optuna-style: one suite, a params fixture).

Same seed -> same choices whatever order results arrive in and however proposals are batched;
never re-proposes a net; at most n per call; within budget; done once everything has a result.
"""

from __future__ import annotations

import itertools
import math
import random
from collections.abc import Callable

import pytest

from angel.descriptor import loads
from angel.netmaker import (
    ChoiceResult,
    Chooser,
    GeneticChooser,
    GridChooser,
    History,
    NetChoice,
    OptunaChooser,
    RandomChooser,
    StagedChooser,
    StageSpace,
    Winner,
    derive_seed,
)

SPACE = StageSpace(stage="s", kind="plain", inputs=20, outputs=3, hidden=tuple(range(1, 13)), extra=((), (4,)),
                   learning_rates=(0.01, 0.1), momenta=(0.5,), repeats=2, max_epochs=100)
GENES = StageSpace(stage="s", kind="plain", inputs=20, outputs=3, hidden=tuple(range(1, 9)), extra=((),),
                   learning_rates=(0.01, 0.1), momenta=(0.5,), repeats=2, max_epochs=100,
                   input_sets=(("a",), ("b",), ("a", "b")), resolutions=(1, 2),
                   input_widths=((16, 4), (20, 5), (36, 9)))  # the wider search: inputs and resolution as genes
FENNS = StageSpace(stage="t", kind="tasknet", inputs=0, outputs=3, hidden=(2, 4, 6), extra=((),),
                   learning_rates=(0.01,), momenta=(0.5,), repeats=2, max_epochs=100,
                   combos=tuple(itertools.product(*[[Winner(src, r, f"{src}/{r}", (9, h, 3)) for r, h in enumerate((3, 5, 7))]
                                                    for src in ("a", "b")])))  # FeNN mutation: one gene per FeNN

STAGED = """
seed: {seed}
budget: {budget}
data:
  e: {{generate: {{scenario: conflicting_site2, exemplars: 50}}}}
stages:
  a:
    kind: fenn
    data: e
    inputs: [range]
    hidden: {{from: 1, to: 6}}
    repeats: 2
    train: {{max_epochs: 50}}
    winners: {{by: consistent, count: 2}}
  b:
    kind: fenn
    data: e
    inputs: [colour]
    hidden: [2, 4, 8]
    repeats: 2
    train: {{max_epochs: 50}}
    chooser: {{kind: genetic, population: 2, generations: 2}}
  t:
    kind: tasknet
    data: e
    fenns: [a, b]
    hidden: [1, 2, 3]
    repeats: 2
    train: {{max_epochs: 50}}
    chooser: {{kind: random, samples: 4}}
"""


def _staged(seed: int, budget: int | None) -> Chooser:
    return StagedChooser(loads(STAGED.format(seed=seed, budget="null" if budget is None else budget)))


FACTORIES: dict[str, Callable[[int, int | None], Chooser]] = {
    "grid": lambda seed, budget: GridChooser(SPACE, seed, budget),
    "random": lambda seed, budget: RandomChooser(SPACE, seed, budget, samples=10),
    "genetic": lambda seed, budget: GeneticChooser(SPACE, seed, budget, population=4, generations=3),
    "genetic-genes": lambda seed, budget: GeneticChooser(GENES, seed, budget, population=4, generations=3),
    "genetic-fenns": lambda seed, budget: GeneticChooser(FENNS, seed, budget, population=4, generations=3),
    "optuna-tpe-genes": lambda seed, budget: OptunaChooser(GENES, seed, budget, sampler="tpe", trials=12, batch=3),
    "staged": _staged,
    **{f"optuna-{s}": (lambda s: lambda seed, budget: OptunaChooser(SPACE, seed, budget, sampler=s,
                                                                     trials=6 if s == "gp" else 12, batch=3))(s)
       for s in ("tpe", "cmaes", "gp", "nsga2")},
}


@pytest.fixture(params=sorted(FACTORIES))
def make(request: pytest.FixtureRequest) -> Callable[[int, int | None], Chooser]:
    return FACTORIES[request.param]


def _key(c: NetChoice) -> tuple[object, ...]:
    """What a simulated outcome hangs on: the net's fields as the first choosers knew them."""
    return (c.stage, c.layers, c.learning_rate, c.momentum, tuple((w.source, w.rank, w.net_id, w.layers)
                                                                  for w in c.winners), c.repeat, c.max_epochs)


def fitness(c: NetChoice) -> float:
    """A deterministic fitness of a choice: best near 5 hidden units, plus per-net noise."""
    noise = (derive_seed("noise", _key(c)) % 1000) / 1000
    return abs(c.hidden[0] - 5) + 0.3 * len(c.hidden) + noise


def run(chooser: Chooser, order_seed: int, *, max_calls: int = 10_000) -> History:
    """Drive a chooser like a farm would: random batch sizes, results back in random order."""
    rng = random.Random(order_seed)
    h = History()
    for _ in range(max_calls):
        n = rng.randint(0, 5)
        new = chooser.propose(h, n)
        assert len(new) <= n
        assert len(set(new)) == len(new), "proposed a net twice in one call"
        assert not any(c in h for c in new), "re-proposed a chosen net"
        h = h.with_chosen(new)
        pending = list(h.pending())
        rng.shuffle(pending)
        back = pending[: rng.randint(0, len(pending))]
        failed = {c for c in back if order_seed == -1 and derive_seed("fail", _key(c)) % 10 == 0}
        h = h.with_results(ChoiceResult(c, "diverged" if c in failed else "finished", {"sse": fitness(c)})
                           for c in back)
        if chooser.done(h):
            return h
    raise AssertionError("the chooser never finished")


def by_stage(h: History) -> dict[str, list[NetChoice]]:
    out: dict[str, list[NetChoice]] = {}
    for c in h.chosen:
        out.setdefault(c.stage, []).append(c)
    return out


def test_same_seed_same_choices_whatever_the_result_order(make: Callable[[int, int | None], Chooser]):
    runs = [run(make(11, None), order_seed) for order_seed in range(4)]
    first = by_stage(runs[0])
    assert first
    for other in runs[1:]:
        assert by_stage(other) == first  # per stage, the same nets in the same order
        assert set(other.chosen) == set(runs[0].chosen)


def test_a_fresh_chooser_replays_a_history(make: Callable[[int, int | None], Chooser]):
    h = run(make(3, None), 0)
    replay = make(3, None)
    assert replay.done(h)
    assert replay.propose(h, 100) == []


def test_a_fresh_chooser_mid_run_proposes_what_the_first_would(make: Callable[[int, int | None], Chooser]):
    """A restarted NetMaker rebuilds its chooser from the record: the same next nets."""
    first = make(7, None)
    h = History()
    for step in range(40):
        new = first.propose(h, 3)
        h = h.with_chosen(new)
        pending = sorted(h.pending(), key=repr)[: 2 if step % 2 else 5]  # some results back, some not
        h = h.with_results(ChoiceResult(c, "finished", {"sse": fitness(c)}) for c in pending)
        if step in (5, 17):
            fresh = make(7, None)
            assert fresh.propose(h, 100) == first.propose(h, 100)


def test_never_reproposes_and_respects_n(make: Callable[[int, int | None], Chooser]):
    chooser = make(5, None)
    h = History()
    assert chooser.propose(h, 0) == []
    first = chooser.propose(h, 3)
    assert 1 <= len(first) <= 3
    again = chooser.propose(h.with_chosen(first), 3)
    assert not set(first) & set(again)
    # asking again with the same history gives the same answer (no hidden state advanced)
    assert chooser.propose(h, 3) == first


def test_respects_the_budget(make: Callable[[int, int | None], Chooser]):
    unlimited = run(make(7, None), 1)
    total = sum(c.cost for c in unlimited.chosen)
    budget = total // 3
    h = run(make(7, budget), 1)
    spent = sum(c.cost for c in h.chosen)
    assert 0 < spent <= budget
    assert len(h.chosen) < len(unlimited.chosen)


def test_done_means_every_net_has_a_result(make: Callable[[int, int | None], Chooser]):
    h = run(make(2, None), 2)
    assert not h.pending()
    assert all(h.result(c) is not None for c in h.chosen)


def test_failed_nets_are_outcomes_not_crashes(make: Callable[[int, int | None], Chooser]):
    h = run(make(2, None), -1)  # order seed -1: about a tenth of the nets diverge
    assert any(not r.ok for r in h.results.values())
    assert all(math.isfinite(r.fitness["sse"]) for r in h.results.values())
