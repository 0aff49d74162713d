"""Pruners (angel.pruning) and the Monitor's pruning: contract tests over every pruner, the
Judge's gathering of repeats, and the Monitor ending pruned nets through their Trainers, across a
lost worker and a coordinator restart. In-process: no sockets, no files, no clock."""

from __future__ import annotations

import math
import random

import pytest

from angel import events as E
from angel import monitor as M
from angel import protocol as P
from angel.descriptor import loads
from angel.netmaker.maker import Maker
from angel.netmaker.state import ResumeRun
from angel.pruning import (
    AshaPruner,
    HalvingPruner,
    HyperbandPruner,
    Judge,
    MedianPruner,
    PrunerConfig,
    judged_epochs,
    make_pruner,
)
from angel.store import RunState
from mammoth_core.state import NetStatus
from mammoth_core.summary import NetSummary
from tests.angel.test_monitor import RUN, Farm, upload
from workers.trainer import job_from_spec

KINDS = ["median", "asha", "halving", "hyperband"]


def cfg(kind: str, **kw: int) -> PrunerConfig:
    base: dict[str, int] = {"min_epochs": 10, "max_epochs": 1000, "eta": 3, "startup": 3}
    base.update(kw)
    return PrunerConfig(kind, **base)  # type: ignore[arg-type]


def drive(kind: str, seed: int, units: int = 30) -> list[tuple[int, tuple[str, ...]]]:
    """A stream of arrivals (random batches, random values) through a fresh pruner: its verdicts."""
    rng = random.Random(seed)
    pruner = make_pruner(cfg(kind, seed=seed))
    assert pruner is not None
    out = []
    alive = [f"u{i}" for i in range(units)]
    for epoch in pruner.epochs():
        rng.shuffle(alive)
        batches = [alive[i:i + rng.randint(1, 6)] for i in range(0, len(alive), 6)]
        left = len(alive)
        survivors = []
        for batch in batches:
            left -= len(batch)
            pruned = pruner.judge(epoch, {u: rng.random() for u in batch}, left)
            out.append((epoch, tuple(sorted(pruned))))
            survivors += [u for u in batch if u not in pruned]
        alive = [u for u in survivors if not any(u in p for _, p in out)]
    return out


# ----------------------------------------------------------------------------------------------
# the contract every pruner keeps
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_a_pruner_is_deterministic_given_its_seed_and_the_results(kind: str) -> None:
    assert drive(kind, 1) == drive(kind, 1)
    assert any(p for _, p in drive(kind, 1)), "the stream should prune something"


@pytest.mark.parametrize("kind", KINDS)
def test_no_net_is_judged_before_min_epochs_nor_at_max_epochs(kind: str) -> None:
    epochs = judged_epochs(cfg(kind, min_epochs=25, max_epochs=800))
    assert epochs and min(epochs) == 25 and max(epochs) < 800 and list(epochs) == sorted(set(epochs))


@pytest.mark.parametrize("kind", KINDS)
def test_the_best_unit_at_an_epoch_is_never_pruned_there(kind: str) -> None:
    for seed in range(20):
        rng = random.Random(seed)
        pruner = make_pruner(cfg(kind, seed=seed))
        assert pruner is not None
        epoch = pruner.epochs()[0]
        values = {f"u{i}": rng.random() for i in range(12)}
        pruned: set[str] = set()
        for u, v in values.items():
            pruned |= pruner.judge(epoch, {u: v}, 0)
        best = min(values, key=lambda u: values[u])
        assert best not in pruned


@pytest.mark.parametrize("kind", ["asha", "halving"])
def test_one_bundle_at_a_rung_keeps_exactly_its_best_third(kind: str) -> None:
    pruner = make_pruner(cfg(kind))
    assert pruner is not None
    values = {f"u{i}": v for i, v in enumerate([0.9, 0.1, 0.5, 0.3, 0.7, 0.2, 0.8, 0.6, 0.4])}
    pruned = pruner.judge(10, values, 0)
    assert set(values) - pruned == {"u1", "u5", "u3"}  # 0.1, 0.2, 0.3


def test_asha_never_waits_and_judges_late_units_against_those_recorded() -> None:
    pruner = AshaPruner(cfg("asha"))
    assert pruner.judge(10, {"a": 0.5}, waiting=8) == set()  # the first one alone: it goes on
    assert pruner.judge(10, {"b": 0.9}, waiting=7) == {"b"}  # worse than the best 1/3 of two
    assert pruner.judge(10, {"c": 0.1}, waiting=6) == set()
    assert pruner.epochs() == (10, 30, 90, 270, 810)


def test_synchronous_halving_waits_for_every_live_unit() -> None:
    pruner = HalvingPruner(cfg("halving"))
    assert pruner.judge(10, {"a": 0.5, "b": 0.9}, waiting=1) == set()
    assert pruner.judge(10, {"c": 0.1}, waiting=0) == {"a", "b"}  # the best third of three: c
    assert pruner.judge(10, {"d": 0.2}, waiting=0) == {"d"}  # late: meets the rung's cut-off (0.1)


def test_the_median_rule_waits_for_startup_values_then_prunes_above_the_median() -> None:
    pruner = MedianPruner(cfg("median", startup=3, interval=10))
    assert pruner.epochs()[:3] == (10, 20, 30)
    assert pruner.judge(10, {"a": 0.9, "b": 0.8, "c": 0.1}, 0) == set()  # each has two others only
    assert pruner.judge(10, {"d": 0.95}, 0) == {"d"}  # median of 0.9, 0.8, 0.1 is 0.8
    assert pruner.judge(10, {"e": 0.5}, 0) == set()


def test_hyperband_puts_units_in_brackets_by_seed_more_in_the_aggressive_ones() -> None:
    one, two = HyperbandPruner(cfg("hyperband", seed=1)), HyperbandPruner(cfg("hyperband", seed=1))
    units = [f"u{i}" for i in range(600)]
    assert [one.bracket(u) for u in units] == [two.bracket(u) for u in units]
    counts = [sum(1 for u in units if one.bracket(u) == b) for b in range(len(one.brackets))]
    assert len(counts) == 5 and all(c > 0 for c in counts[:3]) and counts[0] > counts[-1]
    other = HyperbandPruner(cfg("hyperband", seed=2))
    assert [one.bracket(u) for u in units] != [other.bracket(u) for u in units]
    # a unit is judged only at its own bracket's rungs
    u = next(u for u in units if one.bracket(u) == 1)
    assert one.judge(10, {u: 99.0}, 0) == set() and 10 not in one.brackets[1].epochs()


# ----------------------------------------------------------------------------------------------
# the Judge: repeats judged together
# ----------------------------------------------------------------------------------------------
def test_repeats_of_a_point_are_judged_on_their_mean_and_pruned_together() -> None:
    judge = Judge(AshaPruner(cfg("asha")))
    for p in "abc":
        for r in range(2):
            judge.add(f"{p}{r}", p)
    assert judge.heard([("a0", 10, 0.1)]) == []  # its repeat has not got there
    assert judge.heard([("a1", 10, 0.3)]) == []  # a: 0.2, the first unit there
    assert judge.heard([("b0", 10, 0.05)]) == []
    (verdict,) = judge.heard([("b1", 10, 0.95)])  # b: 0.5, worse than a: one unlucky seed sinks it
    assert verdict.net_ids == ("b0", "b1") and verdict.epoch == 10
    assert judge.heard([("b0", 30, 0.01)]) == []  # pruned units are not judged again
    judge.ended("c0", math.inf)  # a failed repeat counts as infinitely bad
    (verdict,) = judge.heard([("c1", 10, 0.0)])
    assert verdict.net_ids == ("c1",)  # c0 has ended already


def test_nets_reported_together_are_judged_together() -> None:
    judge = Judge(AshaPruner(cfg("asha")))
    for u in "abcdef":
        judge.add(u, u)
    (verdict,) = judge.heard([(u, 10, v) for u, v in zip("abcdef", [0.6, 0.5, 0.4, 0.3, 0.2, 0.1])])
    assert set(verdict.net_ids) == set("abcd")  # the best third of six go on: e and f
    one_by_one = Judge(AshaPruner(cfg("asha")))
    for u in "abcdef":
        one_by_one.add(u, u)
    alone = [v for u, x in zip("abcdef", [0.6, 0.5, 0.4, 0.3, 0.2, 0.1]) for v in one_by_one.heard([(u, 10, x)])]
    assert not any("a" in v.net_ids for v in alone)  # the first to arrive alone always goes on


def test_a_unit_whose_repeats_all_ended_is_not_judged() -> None:
    judge = Judge(AshaPruner(cfg("asha")))
    judge.add("a0", "a")
    judge.add("b0", "b")
    judge.heard([("a0", 10, 0.1)])
    assert judge.ended("b0", 0.9) == []  # stopped by patience before the rung: nothing to save


def test_halving_judges_a_rung_when_the_last_live_unit_ends_before_it() -> None:
    judge = Judge(HalvingPruner(cfg("halving")))
    for u in "abcd":
        judge.add(u, u)
    for u, v in zip("abc", [0.3, 0.1, 0.2]):
        assert judge.heard([(u, 10, v)]) == []  # d has not got there
    verdicts = judge.ended("d", math.inf)  # d diverged: nobody left to wait for
    assert [v.net_ids for v in verdicts] == [("a", "c")]


# ----------------------------------------------------------------------------------------------
# the Monitor
# ----------------------------------------------------------------------------------------------
PRUNED_RUN = """
data:
  edges:
    generate: {scenario: edges, exemplars: 50}
stages:
  edges:
    kind: plain
    data: edges
    hidden: {from: 1, to: 9}
    winners: {by: best}
    pruner: {kind: asha, min_epochs: 10, eta: 3}
    train: {max_epochs: 90}
"""


def judged(a: M.SendAssign, worker: str, epoch: int, best: dict[str, float]) -> M.FitnessHeard:
    ids = [n.net_id for n in a.nets if n.net_id in best]
    return M.FitnessHeard(P.FitnessReport(run_id=a.run_id, job_id=a.job_id, worker_id=worker, net_ids=ids,
                                          epoch=epoch, epochs=[epoch] * len(ids), train_error=[1.0] * len(ids),
                                          test_error=[best[n] for n in ids], best_test_error=[best[n] for n in ids]))


def summaries(a: M.SendAssign, status: dict[str, NetStatus], epoch: dict[str, int]) -> tuple[NetSummary, ...]:
    return tuple(NetSummary(job_from_spec(n), epoch[n.net_id], 5, 0.5, status[n.net_id], None,
                            [1.0] * epoch[n.net_id], [0.5] * epoch[n.net_id]) for n in a.nets)


def rung_values(a: M.SendAssign) -> dict[str, float]:
    return {n.net_id: 0.1 * (i + 1) for i, n in enumerate(a.nets)}  # the first nets are best


def test_the_monitor_prunes_through_the_trainer_and_records_pruned_nets() -> None:
    farm = Farm()
    farm.submit(PRUNED_RUN)
    a = farm.start(farm.only_job(), "w1")
    assert a.judge_epochs == (10, 30) and len(a.nets) == 9
    farm.feed(judged(a, "w1", 10, rung_values(a)))
    (ev,) = farm.events(E.NetJudged)
    assert ev.epochs == [10] * 9  # type: ignore[attr-defined]
    (worker, control), = [c for c in farm.controls if c[1].action == "prune_nets"]
    worst = {n.net_id for n in a.nets[3:]}
    assert worker == "w1" and set(control.net_ids) == worst and control.job_id == a.job_id
    assert all(farm.book.nets[n].pruning for n in worst) and farm.book.nets[a.nets[0].net_id].pruning is None
    farm.feed(judged(a, "w1", 10, rung_values(a)))  # told twice: judged once
    assert len(farm.events(E.NetJudged)) == 1 and len([c for c in farm.controls if c[1].action == "prune_nets"]) == 1
    # the Trainer ends them at its next epoch and the rest train on; the result says so
    status = {n.net_id: NetStatus.PRUNED if n.net_id in worst else NetStatus.FINISHED for n in a.nets}
    epochs = {n.net_id: 11 if n.net_id in worst else 90 for n in a.nets}
    farm.feed(upload(a, "w1", summaries(a, status, epochs)))
    (fin,) = farm.events(E.NetFinished)
    assert {r.net_id: r.outcome for r in fin.results} == {n: "pruned" if n in worst else "finished"  # type: ignore[attr-defined]
                                                          for n in status}
    (stop,) = [e for e in farm.events(E.NetStopped) if e.reason == "pruned"]  # type: ignore[attr-defined]
    assert set(stop.net_ids) == worst and stop.by == "monitor" and "asha at epoch 10" in stop.detail  # type: ignore[attr-defined]
    assert {farm.book.nets[n].state for n in worst} == {"pruned"}
    _, rows, _ = farm.monitor.status(P.StatusRequest())
    assert sorted(r[3] for r in rows) == ["finished"] * 3 + ["pruned"] * 6
    record = RunState.fold(farm.log)
    assert {record.nets[n].outcome for n in worst} == {"pruned"} and all(record.nets[n].phase.is_finished() for n in worst)


def test_a_pruned_net_whose_worker_is_lost_ends_at_its_next_attempts_first_epoch() -> None:
    farm = Farm()
    farm.submit(PRUNED_RUN)
    job = farm.only_job()
    a = farm.start(job, "w1")
    farm.feed(judged(a, "w1", 10, rung_values(a)))
    farm.feed(M.WorkerGone("w1", (job.key,)))  # before its Trainer ended them
    b = farm.start(job, "w2")
    worst = {n.net_id for n in a.nets[3:]}
    assert set(b.prune_nets) == worst and len(b.nets) == 9  # in the attempt, to hand back their states
    farm.feed(judged(b, "w2", 10, rung_values(b)))  # the replayed rung changes nothing
    assert [c for c in farm.controls if c[1].job_id == b.job_id and c[1].action == "prune_nets"] == []


def test_a_restarted_monitor_replays_the_record_and_prunes_the_same_nets() -> None:
    farm = Farm()
    farm.submit(PRUNED_RUN)
    a = farm.start(farm.only_job(), "w1")
    farm.feed(judged(a, "w1", 10, rung_values(a)))
    pruned = {n for n, e in farm.book.nets.items() if e.pruning}
    record = RunState.fold(farm.log)
    assert [len(reports) for what, reports in record.judgements if what == "judged"] == [9]
    again = Farm()
    loaded = farm.book.loaded
    chosen = [c for e in farm.events(E.NetsChosen) for c in e.nets]  # type: ignore[attr-defined]
    choices = tuple(farm.book.nets[c.net_id].made.choice for c in chosen)
    batches = tuple(tuple(c.net_id for c in e.nets) for e in farm.events(E.NetsChosen))  # type: ignore[attr-defined]
    made, original = Maker(loaded).remake(choices, batches)
    again.netmaker.handle(ResumeRun(RUN, loaded, choices))
    again.feed(M.RunRecovered(RUN, loaded, 0.0, 2, tuple(made), original, dict(record.nets),
                              frozenset({("w1", a.job_id)}), tuple(record.judgements)))
    assert {n for n, e in again.book.nets.items() if e.pruning} == pruned
    again.feed(M.FitnessHeard(P.FitnessReport(
        run_id=RUN, job_id=a.job_id, worker_id="w1", net_ids=[n.net_id for n in a.nets], epoch=12,
        epochs=[12] * 9, train_error=[1.0] * 9, test_error=None)))
    (control,) = [c for _, c in again.controls if c.action == "prune_nets"]  # the adopted Trainer is told
    assert set(control.net_ids) == pruned


def test_a_descriptor_pruner_that_could_never_judge_is_refused() -> None:
    from angel.exceptions import DescriptorError

    with pytest.raises(DescriptorError, match="min_epochs 90 is not below max_epochs 90"):
        loads(PRUNED_RUN.replace("min_epochs: 10", "min_epochs: 90"))
    with pytest.raises(DescriptorError, match="at most 1000"):
        loads(PRUNED_RUN.replace("{kind: asha, min_epochs: 10, eta: 3}", "{kind: median, min_epochs: 1, interval: 1}")
              .replace("max_epochs: 90", "max_epochs: 5000"))
    assert loads(PRUNED_RUN.replace("{kind: asha, min_epochs: 10, eta: 3}", "asha")).descriptor.stages["edges"].pruner.kind == "asha"


def test_a_pruned_net_the_user_restarts_trains_on_and_stays_unpruned_after_a_replay() -> None:
    farm = Farm()
    farm.submit(PRUNED_RUN)
    a = farm.start(farm.only_job(), "w1")
    farm.feed(judged(a, "w1", 10, rung_values(a)))
    worst = [n.net_id for n in a.nets[3:]]
    status = {n.net_id: NetStatus.PRUNED if n.net_id in worst else NetStatus.FINISHED for n in a.nets}
    farm.feed(upload(a, "w1", summaries(a, status, {n.net_id: 11 if n.net_id in worst else 90 for n in a.nets})))
    reply = farm.feed(M.RestartAsked(P.Restart(net_id=worst[0], run_id=RUN)))
    assert isinstance(reply, P.SimpleReply) and reply.ok, reply
    again = farm.book.nets[worst[0]]
    assert again.state == "queued" and again.pruning is None
    record = RunState.fold(farm.log)
    assert record.judgements[-1] == ("restarted", ((worst[0], 0, 0.0),))


# ----------------------------------------------------------------------------------------------
# what a pruner may save, before anything runs
# ----------------------------------------------------------------------------------------------
def test_cost_bounds_of_each_pruner() -> None:
    from angel.pruning import cost_bounds

    units = [1, 2, 3, 4, 5, 6, 7, 8, 9]
    grid = 45 * 1000
    assert cost_bounds(cfg("none"), units) == (grid, grid)
    # halving keeps 3, then 1, of 9: rungs 10, 30, 90, 270, 810
    least = 45 * 10 + 6 * 20 + 1 * (1000 - 30)
    most = 45 * 10 + 24 * 20 + 9 * (1000 - 30)
    assert cost_bounds(cfg("halving"), units) == (least, most)
    assert cost_bounds(cfg("asha"), units) == (1 * 1000 + 44 * 10, grid)
    assert cost_bounds(cfg("median", startup=3), units) == (6 * 1000 + 39 * 10, grid)


def test_the_plan_says_what_a_pruner_may_save() -> None:
    from angel.planning import make_plan

    plan = make_plan(loads(PRUNED_RUN.replace("winners: {by: best}", "repeats: 2")))
    (stage,) = plan.stages
    assert stage.pruned is not None and stage.pruned.lo < stage.pruned.hi == stage.weight_adjustments.hi
    assert "asha from epoch 10, eta 3" in stage.pruner and "repeats' mean" in stage.pruner
    as_json = stage.to_dict()["pruner"]
    assert as_json["weight_adjustments"] == {"min": stage.pruned.lo, "max": stage.pruned.hi}
    # 9 points of 2 nets (49-h-1: 50h connections): all but the cheapest end at epoch 10
    assert stage.pruned.lo == 2 * 50 * 1 * 90 + 2 * 50 * sum(range(2, 10)) * 10
    assert make_plan(loads(PRUNED_RUN.replace("pruner: {kind: asha, min_epochs: 10, eta: 3}", ""))
                     ).stages[0].to_dict()["pruner"] is None


def test_the_report_marks_the_pareto_front_of_error_and_cost() -> None:
    from angel.report.data._best import PointRow, _mark_pareto

    def row(h: int, err: float | None, wa: float) -> PointRow:
        return PointRow(net=f"9-{h}-1", hidden=h, extra_layers=[], learning_rate=0.1, momentum=0.5, parents=[],
                        nets=1, failed=0 if err is not None else 1, mean_best_test_error=err,
                        std_best_test_error=None, min_best_test_error=err, mean_best_epoch=None,
                        relative_mean_best_test_error=None, connections=10 * h, mean_weight_adjustments=wa)

    rows = _mark_pareto([row(1, 0.9, 100), row(2, 0.5, 200), row(3, 0.6, 300), row(4, 0.4, 400), row(5, None, 1)])
    assert [r.hidden for r in rows if r.pareto] == [1, 2, 4]  # 3 is beaten by 2 on both; 5 failed


def _with_other_stage(pruner: str) -> str:
    """PRUNED_RUN and a second stage on the same data and shape, with its own ``pruner`` line."""
    return PRUNED_RUN + f"""
  other:
    kind: plain
    data: edges
    hidden: {{from: 1, to: 9}}
    winners: {{by: best}}
    {pruner}
    train: {{max_epochs: 90}}
"""


def test_stages_with_different_pruners_never_share_a_bundle_and_each_is_judged_by_its_own() -> None:
    farm = Farm()
    farm.submit(_with_other_stage("pruner: none"))
    jobs = list(farm.book.jobs.values())
    stages = [{farm.book.nets[n].made.stage for n in j.nets} for j in jobs]
    assert sorted(map(sorted, stages)) == [["edges"], ["other"]]  # same data and shape, apart
    farm2 = Farm()  # both stages with the same pruner...
    farm2.submit(_with_other_stage("pruner: {kind: asha, min_epochs: 10, eta: 3}"))
    (job,) = farm2.book.jobs.values()  # ...share one bundle, and each stage's judge hears its own nets
    a = farm2.start(job, "w1")
    farm2.feed(judged(a, "w1", 10, {n.net_id: 0.1 * (i % 9 + 1) for i, n in enumerate(a.nets)}))
    for stage in ("edges", "other"):
        judge = farm2.book.judge(stage)
        assert judge is not None and len(judge.pruner.recorded[10]) == 9
    pruned = [c for _, c in farm2.controls if c.action == "prune_nets"]
    assert sum(len(c.net_ids) for c in pruned) == 12  # 6 of each stage's 9


def test_a_stranger_or_a_net_outside_the_attempt_cannot_move_a_pruner() -> None:
    """Well-formed lies: a worker that was not given the attempt, and the right worker speaking for
    nets its attempt does not hold, are heard by no judge and logged nowhere."""
    farm = Farm()
    farm.submit(PRUNED_RUN + "max_bundle: 5\n")  # two bundles: two attempts
    first, second = list(farm.book.jobs.values())[:2]
    a = farm.start(first, "w1")
    farm.start(second, "w2")
    farm.feed(judged(a, "mallory", 10, rung_values(a)))  # a stranger, about a real attempt
    b = farm.assigns[-1]
    lie = M.FitnessHeard(P.FitnessReport(run_id=RUN, job_id=a.job_id, worker_id="w1",
                                         net_ids=[n.net_id for n in b.nets], epoch=10, epochs=[10] * len(b.nets),
                                         train_error=[1.0] * len(b.nets), test_error=[9.0] * len(b.nets),
                                         best_test_error=[9.0] * len(b.nets)))
    farm.feed(lie)  # the right worker, naming another attempt's nets
    judge = farm.book.judge("edges")
    assert judge is not None and judge.pruner.recorded[10] == {}
    assert not farm.events(E.NetJudged) and not [c for _, c in farm.controls if c.action == "prune_nets"]


def test_a_pruner_judges_on_the_validation_error_where_the_data_has_one() -> None:
    farm = Farm()
    farm.submit(PRUNED_RUN)
    a = farm.start(farm.only_job(), "w1")
    ids = [n.net_id for n in a.nets]
    test = {n: 0.1 * (i + 1) for i, n in enumerate(ids)}  # by test error the first nets are best ...
    val = {n: 0.1 * (len(ids) - i) for i, n in enumerate(ids)}  # ... by validation error the last
    farm.feed(M.FitnessHeard(P.FitnessReport(
        run_id=a.run_id, job_id=a.job_id, worker_id="w1", net_ids=ids, epoch=10, epochs=[10] * len(ids),
        train_error=[1.0] * len(ids), test_error=[test[n] for n in ids], best_test_error=[test[n] for n in ids],
        best_validation_error=[val[n] for n in ids])))
    (ev,) = farm.events(E.NetJudged)
    assert ev.values == [val[n] for n in ids]  # type: ignore[attr-defined]
    (_, control), = [c for c in farm.controls if c[1].action == "prune_nets"]
    assert set(control.net_ids) == set(ids[:6])  # the worst by validation go: the first six
