"""One ranking rule (issue 12): the NetMaker's winners, the sweep summary and the report's best nets
name the same winner for the same results.

One stage's results, fed to all three:

=====  ===========  ====  ================================  ==========================================
point  layers       lr    repeats (r0, r1)                  what it tests
=====  ===========  ====  ================================  ==========================================
A      4-2-4        0.1   1.0, diverged (0.5 before)        a failed repeat: mean infinite; the 0.5 never counts
B      4-3-4        0.1   4.0, 2.0                          mean 3 like C, D, E, F; best 2 (its r1)
F      4-3-4        0.2   2.0, 4.0                          ties B on mean, best and connections: B's lr first
C      4-5-4        0.1   4.5, 1.5                          mean 3, best 1.5: wins the tie on mean by its best
D      4-9-10-4     0.1   2.5, 3.5                          ties E on mean, best and connections (166 each):
E      4-10-9-4     0.1   2.5, 3.5                          layers in numeric order, D first (not "4-10-..." first)
H      4-6-4        0.2   3.5, 3.5                          a tie between repeats: r0 represents it
I      4-2-4        0.2   5.0, not trained yet              a missing repeat is not counted (mean 5)
G      4-4-4        0.1   killed (0.1 before), never        nothing usable: never ranked
                            evaluated
=====  ===========  ====  ================================  ==========================================

Each path is asked for its winner on these results, then again with the first winner's point
taken out, and so on: so the paths agree on the whole ranking, not only its head.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from angel.netmaker import ChoiceResult, History, NetChoice, StageSpace, select_winners
from angel.report import NetView, RunInfo, StageInfo, best_nets
from angel.store import NetCurve
from angel.sweep import summarize
from mammoth_core.spec import MLPSpec
from mammoth_core.state import NetJob, NetStatus, TrainConfig, init_state
from tests.mammoth_core.helpers import teacher_data

# status of a repeat, and the best test error it reached (before it failed, for a failed one)
Outcome = tuple[str, float | None]
POINTS: dict[str, tuple[tuple[int, ...], float, tuple[Outcome, ...]]] = {
    "A": ((4, 2, 4), 0.1, (("finished", 1.0), ("diverged", 0.5))),
    "B": ((4, 3, 4), 0.1, (("finished", 4.0), ("finished", 2.0))),
    "F": ((4, 3, 4), 0.2, (("finished", 2.0), ("finished", 4.0))),
    "C": ((4, 5, 4), 0.1, (("finished", 4.5), ("finished", 1.5))),
    "D": ((4, 9, 10, 4), 0.1, (("finished", 2.5), ("finished", 3.5))),
    "E": ((4, 10, 9, 4), 0.1, (("finished", 2.5), ("finished", 3.5))),
    "H": ((4, 6, 4), 0.2, (("finished", 3.5), ("finished", 3.5))),
    "I": ((4, 2, 4), 0.2, (("finished", 5.0), ("pending", None))),
    "G": ((4, 4, 4), 0.1, (("killed", 0.1), ("finished", None))),
}
# the rule, worked by hand
EXPECTED = {
    # mean, then best, then connections, then canonical order; A's failed repeat puts it last
    "consistent": ["C/r1", "B/r1", "F/r0", "D/r0", "E/r0", "H/r0", "I/r0", "A/r0"],
    # best, then connections, then canonical order
    "best": ["A/r0", "C/r1", "B/r1", "F/r0", "D/r0", "E/r0", "H/r0", "I/r0"],
}
MOMENTUM = 0.5
STAGE = "s"


def space(by: str) -> StageSpace:
    return StageSpace(STAGE, "plain", 4, 4, (2, 3, 4, 5, 6, 9, 10), ((), (9,), (10,)), (0.1, 0.2), (MOMENTUM,), 2,
                      100, winners_by=by, winners_count=1)  # type: ignore[arg-type]


def nets(names: list[str]) -> list[tuple[str, NetChoice, str, float | None]]:
    """(point name, choice, status, best test error) of every repeat, in an order of no meaning
    (points reversed, repeats last first): no path may depend on it."""
    out = []
    for name in reversed(names):
        layers, lr, repeats = POINTS[name]
        for r, (status, value) in reversed(list(enumerate(repeats))):
            out.append((name, NetChoice(STAGE, layers, lr, MOMENTUM, (), r, 100), status, value))
    return out


def label(net_id: str) -> str:
    """``s/4-3-4/lr0.2/r0`` -> ``F/r0``."""
    for name, (layers, lr, _) in POINTS.items():
        for r in range(2):
            if space("best").net_id(NetChoice(STAGE, layers, lr, MOMENTUM, (), r, 100)) == net_id:
                return f"{name}/r{r}"
    raise AssertionError(net_id)


# -- the three paths ---------------------------------------------------------------------------
def netmaker_ranking(by: str, names: list[str]) -> list[str]:
    chosen, results = [], []
    for _, c, status, value in nets(names):
        chosen.append(c)
        if status != "pending":
            fitness = {"sse": value} if status == "finished" and value is not None else {}
            results.append(ChoiceResult(c, status, fitness))  # type: ignore[arg-type]
    winners = select_winners(space(by), History(chosen, results), count=len(POINTS))
    return [label(w.net_id) for w in winners]


def report_winner(by: str, names: list[str]) -> str | None:
    views = []
    for _, c, status, value in nets(names):
        net_id = space(by).net_id(c)
        curve = None
        if value is not None:
            e = np.arange(2, dtype=np.int32)
            test = np.array([value + 1.0, value])
            curve = NetCurve(net_id, e, test + 1.0, test, e.astype(np.int64))
        phase, outcome = {"pending": ("queued", None), "diverged": ("diverged", "diverged")}.get(
            status, ("finished", status))
        views.append(NetView(net_id, STAGE, c.layers, c.repeat, c.repeat, c.learning_rate, c.momentum, (), phase,
                             outcome, 0 if curve is None else 1, curve))
    (b,) = best_nets(views, RunInfo(None, {STAGE: StageInfo(STAGE, "plain", "d", None, by)}))
    assert (b.best is None) == (b.consistent is None)
    if b.best is not None and b.consistent is not None:  # both orders are shown whichever the stage wins by
        other = "consistent" if by == "best" else "best"
        assert label((b.consistent if other == "consistent" else b.best).net_id) == top(other, names)
    return None if b.chosen is None else label(b.chosen.net_id)


def sweep_winner(by: str, names: list[str]) -> str | None:
    data = teacher_data(n_in=4, n_out=4, n_train=8, n_test=8)
    states = []
    for _, c, status, value in nets(names):
        s = init_state(NetJob(space(by).net_id(c), MLPSpec(c.layers), seed=c.repeat,
                              config=TrainConfig(max_epochs=2, learning_rate=c.learning_rate, momentum=c.momentum)))
        s.status = NetStatus.RUNNING if status == "pending" else NetStatus(status)
        if value is not None:
            s.epoch, s.best_epoch, s.best_test_error = 2, 1, value
            s.train_error, s.test_error = [value + 2, value + 1], [value + 1, value]
        elif status != "pending":
            s.epoch = 2
        states.append(s)
    summary = summarize(states, data, seconds=1.0)
    if by == "best":
        return label(summary.best.net_id)
    got = label(summary.consistent.net_id)
    hidden = POINTS[got.split("/")[0]][0][1]
    return got if summary.consistent_hidden == hidden else f"{got}, consistent_hidden {summary.consistent_hidden}"


def top(by: str, names: list[str]) -> str | None:
    ranking = netmaker_ranking(by, names)
    return ranking[0] if ranking else None


# -- the test ----------------------------------------------------------------------------------
@pytest.mark.parametrize("by", ["consistent", "best"])
def test_netmaker_sweep_and_report_name_the_same_winners(by: str) -> None:
    names = list(POINTS)
    assert netmaker_ranking(by, names) == EXPECTED[by]
    disagreements = []
    for k, want in enumerate(EXPECTED[by]):
        left = [n for n in names if n not in {w.split("/")[0] for w in EXPECTED[by][:k]}]
        assert top(by, left) == want  # the NetMaker's count=n ranking is its winner, then the next
        for path, winner in (("report", report_winner), ("sweep", sweep_winner)):
            try:
                got = winner(by, left)
            except (AssertionError, AttributeError, ValueError) as e:
                got = f"{type(e).__name__}: {e}"
            if got != want:
                disagreements.append(f"{path}, {by}, points {''.join(left)}: {got} (the NetMaker: {want})")
    assert not disagreements, "\n".join(disagreements)


# -- the rule on its own -----------------------------------------------------------------------
def test_a_repeat_value_is_infinite_unless_it_ended_well_with_a_number() -> None:
    from angel.ranking import repeat_value

    assert repeat_value(2.0) == 2.0 and repeat_value(2.0, lower_is_better=False) == -2.0
    assert repeat_value(2.0, ok=False) == math.inf  # failed, diverged, killed: its value before never counts
    assert repeat_value(None) == math.inf and repeat_value(math.nan) == math.inf


def test_rank_orders_and_representatives() -> None:
    from angel.ranking import Point, Repeat, rank, score

    def point(order: int, connections: int, *values: float) -> Point[str] | None:
        return score((order,), connections, [Repeat(r, v, f"{order}/r{r}") for r, v in enumerate(values)])

    points = [point(0, 10, 1.0, math.inf), point(1, 20, 2.0, 2.0), point(2, 10, 3.0, 1.0), point(3, 10, 2.0, 2.0),
              point(4, 10, math.inf, math.inf)]
    assert points[4] is None  # nothing usable: not ranked
    assert [p.top.net for p in rank(points, "consistent")] == ["2/r1", "3/r0", "1/r0", "0/r0"]
    assert [p.top.net for p in rank(points, "best")] == ["0/r0", "2/r1", "3/r0", "1/r0"]
    failed = points[0]
    assert failed is not None and failed.mean == math.inf and failed.failed == 1 and failed.best == 1.0
    assert score((9,), 1, []) is None


def test_the_in_process_sweep_ranks_on_the_validation_error_where_the_data_has_a_set() -> None:
    import math

    from mammoth_core.train import train

    v = teacher_data(n_train=60, n_in=4, n_out=4).with_validation(0.25, seed=1)
    jobs = [NetJob(f"h{h}-r{r}", MLPSpec((4, h, 4)), seed=10 * h + r, config=TrainConfig(max_epochs=150, learning_rate=1.0,
                                                                                          eval_every=3))
            for h in (1, 2, 5) for r in range(2)]
    states = train(jobs, v)
    summary = summarize(states, v, seconds=1.0)
    by_val = min(states, key=lambda s: (s.best_validation_error, s.spec.connections))
    assert summary.best.net_id == by_val.net_id
    assert summary.best.best_test_error == by_val.best_test_error  # the test error at the epoch validation picked
    for row in summary.by_hidden:
        mine = [s for s in states if s.spec.layers[1] == row.hidden]
        assert row.min_best_test_error == min(s.best_test_error for s in mine)
        assert math.isclose(row.mean_best_test_error or math.nan, sum(s.best_test_error for s in mine) / len(mine))
