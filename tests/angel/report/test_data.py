"""The report's data against the hand-checked run of conftest.py: every figure worked out by hand."""

from __future__ import annotations

import math

import pytest

from angel.exceptions import StoreError
from angel.report import (
    NetView,
    RunInfo,
    StageInfo,
    best_nets,
    build_report,
    closed_loop,
    describe_stages,
    find_run,
    fitness_surfaces,
    read_run,
    resolve_throughput,
    time_savings,
)
from angel.store import FileRunStore, NetCurve

from .conftest import (
    COLOUR,
    DESCRIPTOR,
    HAND_NETS,
    M2R1,
    M3R0,
    PERFORMED,
    RANGE,
    RUN,
    TASK,
    HandNet,
    write_run,
)

N = 110.0  # 10 test exemplars x 11 outputs


@pytest.fixture
def report(hand_store: FileRunStore):  # type: ignore[no-untyped-def]
    return build_report(read_run(hand_store, RUN))


def test_relative_error_divides_by_test_exemplars_times_outputs(report) -> None:  # type: ignore[no-untyped-def]
    mono = next(s for s in report.surfaces if s.stage == "monolith")
    assert mono.divisor == N and mono.relative_to == "test exemplars x output units"
    assert "SSE / (test exemplars x outputs)" in mono.z_label
    assert mono.mean_test[0][0] == pytest.approx(1.0)  # 110 / 110 at epoch 0


def test_surface_best_cells(report) -> None:  # type: ignore[no-untyped-def]
    s = next(s for s in report.surfaces if s.stage == "monolith")
    assert s.hidden == [2, 3] and s.epochs == [0, 1, 2, 3, 4] and s.repeats == [2, 2]
    b = s.best_cell
    assert (b.hidden, b.epoch, b.net_id, b.repeat) == (3, 4, M3R0, 0)
    assert b.test_error == 5 and b.relative_test_error == pytest.approx(5 / N)
    assert b.relative_train_error == pytest.approx(4 / N)
    m = s.best_mean_cell
    # (3 hidden, epoch 4) has mean 5/110 but only one of its two repeats got there: not eligible
    assert (m.hidden, m.epoch, m.n) == (2, 3, 2)
    assert m.mean_test == pytest.approx(33 / N)
    assert m.std_test == pytest.approx(math.sqrt(2 * 11.0**2) / N)  # sample std of 44, 22
    assert m.mean_train == pytest.approx((20 + 25) / 2 / N)


def test_surface_mean_spread_and_counts_by_hand(report) -> None:  # type: ignore[no-untyped-def]
    s = next(s for s in report.surfaces if s.stage == "monolith")
    h3 = s.hidden.index(3)
    assert [x * N for x in s.mean_test[h3][:4]] == pytest.approx([110, 82.5, 55, 44])
    assert s.n[h3] == [2, 2, 2, 2, 1]
    assert s.mean_test[h3][4] == pytest.approx(5 / N)  # one repeat left
    assert s.std_test[h3][4] is None  # no spread from one value
    assert s.std_test[h3][1] * N == pytest.approx(math.sqrt((66 - 82.5) ** 2 + (99 - 82.5) ** 2))
    rows = list(s.csv_rows())
    assert rows[0] == (2, 0, 1.0, 0.0, 1.0, 2)
    assert len(rows) == 10


def test_one_surface_per_stage_and_the_training_error_beside_it(report) -> None:  # type: ignore[no-untyped-def]
    assert [s.slug for s in report.surfaces] == ["monolith", "range_fenn", "colour_fenn", "task"]
    task = report.surfaces[-1]
    assert task.kind == "tasknet" and task.inputs == 3 and task.parents == [RANGE, COLOUR]
    assert task.mean_train[0][12] == pytest.approx(88 / N)


def test_best_and_consistent_nets(report) -> None:  # type: ignore[no-untyped-def]
    mono = report.best[0]
    assert mono.stage == "monolith" and mono.nets == 4 and mono.winners_by == "consistent"
    assert mono.best.net_id == M3R0 and mono.best.best_epoch == 4 and mono.best.best_test_error == 5
    assert mono.best.weight_adjustments_to_peak == 5805 * 4
    cp = mono.consistent_point
    assert cp.hidden == 2 and cp.nets == 2 and cp.failed == 0
    assert cp.mean_best_test_error == pytest.approx(27.5)  # best per repeat: 33, 22
    assert cp.std_best_test_error == pytest.approx(math.sqrt(2 * 5.5**2))
    assert cp.mean_best_epoch == pytest.approx(2.5)
    assert mono.consistent.net_id == M2R1 and mono.consistent.best_epoch == 3
    assert mono.consistent.weight_adjustments_to_peak == 3870 * 3 == 11_610
    assert mono.chosen == mono.consistent
    h3 = next(p for p in mono.points if p.hidden == 3)
    assert h3.mean_best_test_error == pytest.approx((5 + 77) / 2)
    assert [b.stage for b in report.best] == ["monolith", "range_fenn", "colour_fenn", "task"]


def test_a_killed_repeat_counts_as_infinitely_bad(tmp_path) -> None:  # type: ignore[no-untyped-def]
    store = FileRunStore(tmp_path)
    write_run(store, outcomes={M2R1: "killed"})
    mono = build_report(read_run(store, RUN)).best[0]
    h2 = next(p for p in mono.points if p.hidden == 2)
    assert h2.failed == 1 and h2.mean_best_test_error is None and h2.min_best_test_error == 33
    assert mono.consistent_point.hidden == 3 and mono.consistent.net_id == M3R0
    assert mono.best.net_id == M3R0


def test_cost_table_arithmetic(hand_store) -> None:  # type: ignore[no-untyped-def]
    r = build_report(read_run(hand_store, RUN), throughput=1000.0, overhead_hours=0.5)
    (c,) = r.costs
    assert c.experiment == "task" and c.monolith_stage == "monolith" and c.fenn_stages == ["range_fenn", "colour_fenn"]
    rows = {x.net_id: x for x in c.rows}
    assert (rows[RANGE].epochs, rows[RANGE].connections, rows[RANGE].weight_adjustments) == (5, 2070, 10_350)
    assert (rows[COLOUR].epochs, rows[COLOUR].weight_adjustments) == (8, 7_288)
    assert (rows[TASK].net, rows[TASK].epochs, rows[TASK].weight_adjustments) == ("3-4-11", 10, 560)
    assert rows[M2R1].role == "monolith" and rows[M2R1].weight_adjustments == 11_610
    assert c.slowest_fenn == RANGE
    assert c.mammoth_sequential == 10_350 + 560 == 10_910
    assert c.mammoth_total == 10_350 + 7_288 + 560
    assert c.monolith == 11_610 and c.ratio == pytest.approx(10_910 / 11_610)
    s = c.savings
    assert s.networks == 25 and s.throughput == 1000.0 and s.overhead_hours == 0.5
    assert s.monolith_hours == pytest.approx(25 * 11_610 / 1000)  # 290.25
    assert s.mammoth_hours == pytest.approx(25 * 10_910 / 1000)  # 272.75
    assert s.mammoth_hours_with_overhead == pytest.approx(273.25)
    assert s.savings_hours == pytest.approx(17.0)
    assert s.savings_percent == pytest.approx(100 * 17 / 290.25)
    assert r.throughput.source == "option"
    # Figure 46 counts 25 nets of each (the thesis's assumption): the report says so, beside this run's own
    from angel.report.tables import figure46_rows, networks_said

    mono_nets = sum(1 for n in HAND_NETS if n.stage == "monolith")
    assert c.monolith_nets == mono_nets and c.task_nets == sum(1 for n in HAND_NETS if n.stage == "task")
    labels = [row[0] for row in figure46_rows(c, None)]
    assert f"Time to train 25 monolithic networks (Figure 46's count; this run trained {mono_nets})" in labels
    assert "the thesis's assumption, 7.7: five architectures, five nets each" in networks_said(c)


def test_measured_throughput_from_the_log(report) -> None:  # type: ignore[no-untyped-def]
    w = report.work
    assert w.weight_adjustments == PERFORMED == 92_886
    assert w.workers == 2 and w.attempts == 3
    assert w.busy_hours == pytest.approx(1.0)  # w1: 1800 + 900 s, w2: 900 s
    assert w.wall_hours == pytest.approx(4500 / 3600)
    assert w.per_worker_hour == pytest.approx(92_886)
    assert w.farm_per_hour == pytest.approx(92_886 / 1.25)
    assert report.throughput.source == "measured"
    assert report.costs[0].savings.monolith_hours == pytest.approx(25 * 11_610 / 92_886)
    assert report.overhead_hours == 0.0 and report.costs[0].savings.overhead_hours == 0.0


def test_throughput_choices(report) -> None:  # type: ignore[no-untyped-def]
    assert resolve_throughput(report.work, thesis=True).weight_adjustments_per_hour == 10_000_000
    assert resolve_throughput(report.work, 5e6, thesis=True).source == "option"
    with pytest.raises(ValueError, match="positive"):
        resolve_throughput(report.work, 0.0)


def test_an_untimed_log_gives_no_hours_but_says_why(tmp_path) -> None:  # type: ignore[no-untyped-def]
    store = FileRunStore(tmp_path)
    write_run(store, timed=False)
    r = build_report(read_run(store, RUN))
    assert r.work.weight_adjustments == 0 and r.throughput.source == "none"
    assert r.costs[0].savings is None and any("--thesis-throughput" in n for n in r.notes)
    assert build_report(read_run(store, RUN), thesis_throughput=True).costs[0].savings is not None


def test_time_savings_is_figure_46s_rule() -> None:
    # Figure 46 row 1 from its own bounds: 6.5 M and 4.5 M at 10 M an hour, 2 h overhead
    s = time_savings(6_500_000, 4_500_000, 10_000_000, 2.0)
    assert (s.monolith_hours, s.mammoth_hours, s.savings_hours) == pytest.approx((16.25, 11.25, 3.0))
    assert s.savings_percent == pytest.approx(18.46, abs=0.01)
    with pytest.raises(ValueError):
        time_savings(1, 1, 0)


def test_thesis_figures_come_with_a_thesis_descriptor(report) -> None:  # type: ignore[no-untyped-def]
    t = report.thesis
    assert t is not None and t.key == "conflicting_random" and t.section == "7.6.2.9.1"
    bad = {c.what: c for c in t.discrepancies}
    assert bad["monolith weight adjustments"].computed == 23_220_000
    assert bad["monolith weight adjustments"].printed_value == 22_320_000
    assert bad["Task Net weight adjustments"].computed == 598_000
    assert bad["MAMMOTH weight adjustments"].computed == 3_877_600
    assert report.best[0].thesis.hidden == 6 and report.best[0].thesis.epochs == 2000


def test_grouping_by_extra_layers_learning_rate_and_momentum() -> None:
    def view(net_id: str, layers: tuple[int, ...], lr: float, m: float, test: list[float]) -> NetView:
        import numpy as np

        e = np.arange(len(test), dtype=np.int32)
        curve = NetCurve(net_id, e, np.array(test) + 1, np.array(test), e.astype(np.int64))
        return NetView(net_id, "p", layers, 0, 0, lr, m, (), "finished", "finished", len(test) - 1, curve)

    views = [
        view("a", (4, 2, 1), 0.1, 0.5, [4, 3, 2]), view("b", (4, 3, 1), 0.1, 0.5, [4, 1.5, 3]),
        view("c", (4, 2, 1), 0.2, 0.5, [4, 1, 2]), view("d", (4, 2, 5, 1), 0.1, 0.5, [4, 3, 1]),
        view("e", (4, 2, 1), 0.1, 0.9, [4, 4, 4]),
    ]
    info = RunInfo(None, {"p": StageInfo("p", "plain", "d", None, "best")})
    surfaces = fitness_surfaces(views, info)
    assert sorted(s.slug for s in surfaces) == sorted(
        ["p-x0-lr0.1-m0.5", "p-x0-lr0.2-m0.5", "p-x5-lr0.1-m0.5", "p-x0-lr0.1-m0.9"])
    first = next(s for s in surfaces if s.slug == "p-x0-lr0.1-m0.5")
    assert first.hidden == [2, 3] and first.relative_to == "none" and first.divisor == 1.0
    assert first.best_cell.epoch == 1 and first.best_cell.hidden == 3
    deep = next(s for s in surfaces if s.extra_layers == [5])
    assert deep.hidden == [2] and "extra hidden layers [5]" in deep.label
    (b,) = best_nets(views, info)
    assert b.winners_by == "best" and b.chosen == b.best and b.best.net_id == "c"
    assert len(b.points) == 5


def test_describe_stages_falls_back_to_the_yaml() -> None:
    ok = describe_stages(DESCRIPTOR)
    assert ok.problem is None and ok.name == "conflicting_random"
    assert ok.stages["task"].fenns == ("range_fenn", "colour_fenn") and ok.stages["task"].additional_inputs == 0
    assert ok.stages["monolith"].n_test == 10
    broken = describe_stages(DESCRIPTOR.replace("hidden: [4]}", "hidden: [4], bogus: 1}"))
    assert broken.problem is not None and "bogus" in broken.problem
    assert broken.name == "conflicting_random" and broken.stages["task"].kind == "tasknet"
    assert broken.stages["monolith"].n_test == 10 and broken.stages["task"].additional_inputs is None
    assert describe_stages("[1, 2").stages == {}
    bf16 = DESCRIPTOR.replace("hidden: [4]}", "hidden: [4], train: {precision: bf16, engine: dual}}")
    for info in (describe_stages(bf16), describe_stages(bf16.replace("hidden: [4],", "hidden: [4], bogus: 1,"))):
        assert (info.stages["task"].precision, info.stages["task"].engine) == ("bf16", "dual")
        assert (info.stages["monolith"].precision, info.stages["monolith"].engine) == ("fp32", "auto")


def test_a_stage_without_results_and_nets_nobody_evaluated(tmp_path) -> None:  # type: ignore[no-untyped-def]
    store = FileRunStore(tmp_path)
    nets = [*HAND_NETS[:4], HandNet(TASK, "task", (3, 4, 11), 0, (), ())]
    write_run(store, nets=nets, bundles=[("mono", "w1", 0, 1800, tuple(n.net_id for n in HAND_NETS[:4]))])
    r = build_report(read_run(store, RUN))
    assert [s.stage for s in r.surfaces] == ["monolith"]
    task = next(b for b in r.best if b.stage == "task")
    assert task.best is None and task.consistent is None and task.nets == 1
    assert r.costs == [] and any("task" in n for n in r.notes)


def test_closed_loop_from_an_experiment_and_from_angel_drive() -> None:
    row = {"driver": "mammoth", "scenario": "conflicting_random", "seed": 0, "cycles": 2000, "mean_deviation": 10.3,
           "deviation_variance": 121.9, "mean_min_distance": 8.9, "collisions": 3, "seconds": 1.0,
           "collisions_per_million": 1500.0}
    mono = {**row, "driver": "monolith", "mean_deviation": 10.9, "collisions": 2}
    z = {"scenario": "conflicting_random", "sample1": "monolith", "sample2": "mammoth", "z": 2.5, "p_value": 0.012,
         "significant_1pct": False, "mean1": 10.9}
    loop = closed_loop({"drives": [mono, row], "z": [z], "settings": {}}, "x.json", "conflicting_random")
    assert loop.scenarios == ["conflicting_random"] and [r.driver for r in loop.rows] == ["monolith", "mammoth"]
    assert loop.rows[1].collisions_per_million == pytest.approx(1500.0)
    assert loop.z[0].z == 2.5 and loop.z[0].significant_1pct is False
    (thesis,) = loop.thesis
    assert thesis.section == "7.6.2.9.2" and thesis.z == 35.35 and thesis.checks[0].holds
    single = closed_loop({"results": [row], "z": None})
    assert single.z == [] and single.thesis[0].scenario == "conflicting_random"
    with pytest.raises(ValueError, match="drives"):
        closed_loop({"nothing": 1})
    with pytest.raises(ValueError, match="cycles"):
        closed_loop({"drives": [{k: v for k, v in row.items() if k != "cycles"}]})


def test_find_run(runs_dir, tmp_path) -> None:  # type: ignore[no-untyped-def]
    root, run = find_run(runs_dir, RUN)
    assert run == RUN and root == runs_dir / "runs"
    assert find_run(runs_dir, "hand")[1] == RUN  # a unique prefix
    assert find_run(runs_dir / "runs", RUN)[1] == RUN  # a store root
    assert find_run(tmp_path, str(runs_dir / "runs" / RUN))[1] == RUN  # a run directory
    with pytest.raises(StoreError, match="no run 'nope'; runs there: hand-1"):
        find_run(runs_dir, "nope")
    with pytest.raises(StoreError, match="not a run directory"):
        find_run(runs_dir, str(tmp_path))
    with pytest.raises(StoreError, match="no such runs directory"):
        find_run(tmp_path / "missing", RUN)
    write_run(FileRunStore(runs_dir / "runs"), run_id="hand-2")
    with pytest.raises(StoreError, match="ambiguous"):
        find_run(runs_dir, "hand")


def _view(net_id: str, layers: tuple[int, ...], test: list[float], outcome: str = "finished",
          repeat: int = 0) -> NetView:
    import numpy as np

    e = np.arange(len(test), dtype=np.int32)
    curve = NetCurve(net_id, e, np.array(test) + 1, np.array(test), e.astype(np.int64))
    return NetView(net_id, "p", layers, repeat, repeat, 0.1, 0.5, (), outcome, outcome, len(test) - 1, curve)


def test_cautions_chance_level_still_improving_and_ties() -> None:
    from angel.report.data import CHANCE, cautions

    info = RunInfo(None, {"p": StageInfo("p", "plain", "d", None, "consistent")})
    # 4-2-1 and 4-3-1, two repeats each; every curve still falling at its last epoch
    views = [_view("a1", (4, 2, 1), [9, 8, 7], repeat=1), _view("a2", (4, 2, 1), [9, 8, 6.0], repeat=2),
             _view("b1", (4, 3, 1), [9, 8, 6.5], repeat=1), _view("b2", (4, 3, 1), [9, 8, 7.5], repeat=2)]
    (b,) = best_nets(views, info)
    assert b.runner_up_point is not None and b.consistent_point is not None
    got = cautions([b], views, {v.net_id: 6.0 / CHANCE for v in views})
    kinds = {c.kind: c for c in got}
    assert set(kinds) == {"chance_level", "best_at_last_epoch", "tie", "selected_on_test"}
    assert "optimistic" in kinds["selected_on_test"].message and "validation: 0.2" in kinds["selected_on_test"].message
    assert "a2" in kinds["chance_level"].message and "90% of the constant predictor's" in kinds["chance_level"].message
    assert "still improving" in kinds["best_at_last_epoch"].message and "best epoch 2" in kinds["best_at_last_epoch"].message
    assert "a tie" in kinds["tie"].message
    # a net that learned, peaked early, and a winner well clear of the runner-up: nothing to say
    views = [_view("a1", (4, 2, 1), [9, 1, 2], repeat=1), _view("a2", (4, 2, 1), [9, 1.1, 2], repeat=2),
             _view("b1", (4, 3, 1), [9, 5, 6], repeat=1), _view("b2", (4, 3, 1), [9, 5.2, 6], repeat=2)]
    (b,) = best_nets(views, info)
    assert [c.kind for c in cautions([b], views, {v.net_id: 9.0 for v in views})] == ["selected_on_test"]
    # without a chance level (an older log) no chance caution; a net stopped by patience is not capped
    views = [_view("a1", (4, 2, 1), [9, 8, 7], outcome="stopped")]
    (b,) = best_nets(views, RunInfo(None, {"p": StageInfo("p", "plain", "d", None, "best")}))
    assert [c.kind for c in cautions([b], views, {})] == ["selected_on_test"]


def test_nets_with_a_validation_set_rank_on_it_and_report_their_test_error_there() -> None:
    import numpy as np

    from angel.report.data import cautions

    def view(net_id: str, layers: tuple[int, ...], test: list[float], val: list[float], repeat: int) -> NetView:
        e = np.arange(len(test), dtype=np.int32)
        curve = NetCurve(net_id, e, np.array(test) + 1, np.array(test), e.astype(np.int64), np.array(val))
        return NetView(net_id, "p", layers, repeat, repeat, 0.1, 0.5, (), "finished", "finished", len(test) - 1, curve)

    info = RunInfo(None, {"p": StageInfo("p", "plain", "d", None, "best")})
    # by test error 4-2-1 wins (1.0 at epoch 2); by validation 4-3-1 (2.0 at epoch 1, where its test error is 3.0)
    views = [view("a1", (4, 2, 1), [9, 5, 1.0], [9, 6, 4.0], 0), view("b1", (4, 3, 1), [9, 3.0, 2.5], [9, 2.0, 2.2], 0)]
    (b,) = best_nets(views, info)
    assert b.selected_on == "validation"
    assert b.best is not None and b.best.net_id == "b1"
    assert (b.best.best_epoch, b.best.best_test_error, b.best.best_validation_error) == (1, 3.0, 2.0)
    rows = {r.net: r for r in b.points}
    assert (rows["4-3-1"].mean_best_test_error, rows["4-3-1"].mean_best_validation_error) == (3.0, 2.0)
    assert (rows["4-2-1"].min_best_test_error, rows["4-2-1"].mean_best_validation_error) == (1.0, 4.0)
    assert "selected_on_test" not in {c.kind for c in cautions([b], views, {})}


def test_a_report_carries_its_cautions_from_the_log(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The chance level comes from net_started's constant_sse (the NetMaker computes it when it
    makes the data); the hand-written run logs none, so only the curves speak."""
    store = FileRunStore(tmp_path)
    write_run(store)
    r = build_report(read_run(store, RUN))
    assert all(c.kind != "chance_level" for c in r.cautions)
    assert r.model_dump()["cautions"] == [c.model_dump() for c in r.cautions]  # in report.json
