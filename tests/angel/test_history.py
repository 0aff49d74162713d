"""History: shared append-only storage, yet every history behaves as an immutable value.

A naive model (tuples and dicts copied on every step) is the reference; random programs extend
the newest history and older ones alike, and every query must agree with the model.
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from angel.netmaker import ChoiceResult, History, NetChoice

CHOICES = [NetChoice(stage, (4, h, 1), 0.1, 0.5, (), r, 10 * h) for stage in ("a", "b") for h in (1, 2, 3)
           for r in (0, 1)]


class Model:
    def __init__(self, chosen: tuple[NetChoice, ...] = (), results: dict[NetChoice, ChoiceResult] | None = None) -> None:
        self.chosen, self.results = chosen, dict(results or {})

    def with_chosen(self, more: list[NetChoice]) -> Model:
        if any(c in self.chosen for c in more) or len(set(more)) != len(more):
            raise ValueError
        return Model(self.chosen + tuple(more), self.results)

    def with_results(self, more: list[ChoiceResult]) -> Model:
        if any(r.choice in self.results for r in more) or len({r.choice for r in more}) != len(more):
            raise ValueError
        return Model(self.chosen, {**self.results, **{r.choice: r for r in more}})

    def without_results(self, choices: list[NetChoice]) -> Model:
        return Model(self.chosen, {c: r for c, r in self.results.items() if c not in choices})


def _agree(h: History, m: Model) -> None:
    assert h.chosen == m.chosen and dict(h.results) == m.results and len(h) == len(m.chosen)
    for c in CHOICES:
        assert (c in h) == (c in m.chosen)
        assert h.result(c) == m.results.get(c)
    for stage in (None, "a", "b"):
        pending = tuple(c for c in m.chosen if c not in m.results and (stage is None or c.stage == stage))
        assert h.pending(stage) == pending and h.has_pending(stage) == bool(pending)
    assert h.pending_count() == len(h.pending())
    for stage in ("a", "b"):
        assert h.for_stage(stage) == tuple(c for c in m.chosen if c.stage == stage)
        assert h.stage_cost(stage) == sum(c.cost for c in m.chosen if c.stage == stage)


op = st.tuples(st.sampled_from(["choose", "result", "forget"]), st.integers(0, 1000),
               st.lists(st.sampled_from(CHOICES), max_size=3), st.sampled_from(["finished", "failed", "killed"]))


@settings(max_examples=300, deadline=None)
@given(st.lists(op, max_size=25))
def test_every_history_agrees_with_a_naive_model(program: list[tuple[str, int, list[NetChoice], str]]) -> None:
    lineage: list[tuple[History, Model]] = [(History(), Model())]
    for kind, pick, choices, status in program:
        h, m = lineage[pick % len(lineage)]  # the newest as often as an older one
        try:
            expect = (m.with_chosen(choices) if kind == "choose" else
                      m.with_results([ChoiceResult(c, status=status) for c in choices]) if kind == "result" else  # type: ignore[arg-type]
                      m.without_results(choices))
        except ValueError:
            with pytest.raises(ValueError):
                if kind == "choose":
                    h.with_chosen(choices)
                else:
                    h.with_results([ChoiceResult(c, status=status) for c in choices])  # type: ignore[arg-type]
            continue
        got = (h.with_chosen(choices) if kind == "choose" else
               h.with_results([ChoiceResult(c, status=status) for c in choices]) if kind == "result" else  # type: ignore[arg-type]
               h.without_results(choices))
        lineage.append((got, expect))
        for old_h, old_m in lineage:  # nothing changed under an older history
            _agree(old_h, old_m)


def test_extending_the_newest_history_does_not_copy() -> None:
    """50,000 nets chosen and finished one at a time: linear, not quadratic (a copy per step would
    be 1.25e9 element copies and take minutes; this takes well under a second)."""
    choices = [NetChoice("s", (4, 1 + i % 50, 1), 0.1, 0.5, (), i // 50, 10) for i in range(50_000)]
    h = History()
    for c in choices:
        h = h.with_chosen([c])
    for c in choices:
        h = h.with_results([ChoiceResult(c)])
        assert not h.has_pending("s") or c is not choices[-1]
    assert len(h) == 50_000 and not h.has_pending() and h.stage_cost("s") == sum(c.cost for c in choices)
