"""The NetMaker: grid enumerates the thesis's space, genetic beats random, stages wait for winners,
the Maker makes stable ids, seeds, specs, configs, data references and bundles."""

from __future__ import annotations

import hashlib
import itertools
import statistics
from pathlib import Path

import pytest

from angel.descriptor import load, loads
from angel.netmaker import (
    CHOOSERS,
    ChoiceResult,
    GeneticChooser,
    GridChooser,
    History,
    Maker,
    NetChoice,
    RandomChooser,
    StagedChooser,
    StageSpace,
    derive_seed,
    select_winners,
    stage_space,
)
from mammoth_core.accounting import weight_adjustments
from mammoth_core.spec import MLPSpec
from mammoth_core.state import TrainConfig

ROOT = Path(__file__).resolve().parents[2]
FIGURE4 = ROOT / "descriptors" / "thesis" / "figure4_range_fenn.yaml"
SITE2 = ROOT / "descriptors" / "thesis" / "conflicting_site2.yaml"


def drain(chooser, results=lambda c: {"sse": 1.0}, n: int = 1000) -> History:
    """Propose and complete everything, in one go per round."""
    h = History()
    while not chooser.done(h):
        new = chooser.propose(h, n)
        h = h.with_chosen(new)
        h = h.with_results(ChoiceResult(c, "finished", results(c)) for c in h.pending())
    return h


# ------------------------------------------------------------------------------------------------
# Grid
# ------------------------------------------------------------------------------------------------
def test_grid_enumerates_figure_4_exactly():
    loaded = load(FIGURE4)
    chooser = StagedChooser(loaded)
    h = drain(chooser)
    got = [(c.layers, c.repeat, c.learning_rate, c.momentum, c.max_epochs) for c in h.chosen]
    want = [((1024, h_, 11), r, 0.002, 0.5, 800) for r in range(3) for h_ in range(1, 13)]
    assert got == want  # 12 sizes x 3 repeats, repeat-major, sizes ascending
    assert len(set(h.chosen)) == 36


def test_grid_covers_every_axis():
    space = StageSpace("s", "plain", 10, 2, (3, 1), ((), (5,)), (0.1, 0.01), (0.5, 0.9), 2, 10)
    chooser = GridChooser(space, 0)
    h = drain(chooser)
    arch = {(c.layers, c.learning_rate, c.momentum) for c in h.chosen}
    assert len(h.chosen) == 2 * 2 * 2 * 2 * 2 == len(arch) * 2
    assert {c.layers for c in h.chosen} == {(10, 3, 2), (10, 1, 2), (10, 3, 5, 2), (10, 1, 5, 2)}
    assert h.chosen[0].layers == (10, 3, 2)  # the space is as given; sorting is the descriptor's job


def test_choosers_dict_selects_by_kind():
    from typing import get_args

    from angel.descriptor import ChooserKind

    assert set(CHOOSERS) == set(get_args(ChooserKind)) == {"grid", "random", "genetic", "optuna"}


# ------------------------------------------------------------------------------------------------
# Random and genetic
# ------------------------------------------------------------------------------------------------
BIG = StageSpace("s", "plain", 20, 3, tuple(range(1, 201)), ((),), tuple(0.001 * 2**k for k in range(10)), (0.5,),
                 1, 10)
WIDE = StageSpace("s", "plain", 20, 3, tuple(range(1, 65)), ((), (2,), (4,), (8,)),
                  tuple(0.001 * 2**k for k in range(8)), (0.1, 0.5, 0.7, 0.9), 1, 10)  # 8192 points


def noise(c: NetChoice) -> float:
    return (derive_seed("n", c) % 1000) / 1000 * 0.5


def seven(c: NetChoice) -> dict[str, float]:
    """The brief's cheap fitness: |hidden - 7| + noise."""
    return {"sse": abs(c.hidden[0] - 7) + noise(c)}


def separable(c: NetChoice) -> dict[str, float]:
    """Best at 20 hidden units, a second layer of 4, learning rate 0.016, momentum 0.7."""
    import math

    second = 4 if len(c.hidden) == 1 else abs(c.hidden[1] - 4) / 2
    return {"sse": abs(c.hidden[0] - 20) / 4 + second + abs(math.log2(c.learning_rate / 0.016))
            + 5 * abs(c.momentum - 0.7) + noise(c)}


def best_found(chooser, fitness) -> tuple[float, int]:
    h = drain(chooser, fitness, n=7)
    return min(r.fitness["sse"] for r in h.results.values()), len(h.chosen)


def compare(space: StageSpace, fitness) -> tuple[list[float], list[float]]:
    genetic, rand = [], []
    for seed in range(8):
        g, ng = best_found(GeneticChooser(space, seed, population=8, generations=6), fitness)
        r, nr = best_found(RandomChooser(space, seed, samples=48), fitness)
        assert ng == nr == 48  # the same number of evaluations
        genetic.append(g)
        rand.append(r)
    return genetic, rand


def test_genetic_improves_on_random_for_hidden_units():
    space = StageSpace("s", "plain", 20, 3, tuple(range(1, 201)), ((),), (0.01,), (0.5,), 1, 10)
    genetic, rand = compare(space, seven)
    assert all(g <= r for g, r in zip(genetic, rand))
    assert statistics.fmean(genetic) < statistics.fmean(rand)
    assert all(g < 1 for g in genetic)  # found 7 hidden units every time


def test_genetic_improves_on_random_over_layers_and_learning_parameters():
    genetic, rand = compare(WIDE, separable)
    assert statistics.fmean(genetic) < 0.75 * statistics.fmean(rand)
    assert sum(g < r for g, r in zip(genetic, rand)) >= 6


def test_random_samples_distinct_points():
    chooser = RandomChooser(BIG, 3, samples=40)
    h = drain(chooser)
    assert len(h.chosen) == 40 == len({c.point for c in h.chosen})
    assert [c.point for c in RandomChooser(BIG, 3, samples=40).sequence(History())] == [c.point for c in h.chosen]
    assert {c.point for c in RandomChooser(BIG, 4, samples=40).sequence(History())} != {c.point for c in h.chosen}


def test_genetic_breeds_only_complete_generations():
    chooser = GeneticChooser(WIDE, 0, population=4, generations=3)
    h = History()
    first = chooser.propose(h, 100)
    assert len(first) == 4  # generation 0 only
    h = h.with_chosen(first).with_results(ChoiceResult(c, "finished", separable(c)) for c in first[:3])
    assert chooser.propose(h, 100) == []  # one result missing: generation 1 must wait
    h = h.with_results([ChoiceResult(first[3], "finished", separable(first[3]))])
    second = chooser.propose(h, 100)
    assert len(second) == 4 and not {c.point for c in second} & {c.point for c in first}


def test_genetic_generation_does_not_depend_on_result_order():
    def second_generation(order: list[int]) -> list[NetChoice]:
        chooser = GeneticChooser(WIDE, 9, population=5, generations=2)
        h = History()
        first = chooser.propose(h, 100)
        h = h.with_chosen(first)
        for i in order:
            h = h.with_results([ChoiceResult(first[i], "finished", separable(first[i]))])
        return chooser.propose(h, 100)

    base = second_generation(list(range(5)))
    for perm in itertools.islice(itertools.permutations(range(5)), 1, 20, 3):
        assert second_generation(list(perm)) == base


# ------------------------------------------------------------------------------------------------
# Winners
# ------------------------------------------------------------------------------------------------
def _figure4_history(by: str) -> tuple[StageSpace, History]:
    """9 hidden units consistently good; 12 has the single best net but is erratic (Figure 4)."""
    space = StageSpace("f", "fenn", 1024, 11, (9, 12), ((),), (0.002,), (0.5,), 3, 800, winners_by=by)  # type: ignore[arg-type]
    errors = {9: [10.0, 10.5, 11.0], 12: [9.0, 15.0, 16.0]}
    chosen = [space.choice((0, 0, h, 0, 0, 0, 0, 0), r) for h in range(2) for r in range(3)]
    results = [ChoiceResult(c, "finished", {"sse": errors[c.hidden[0]][c.repeat]}) for c in chosen]
    return space, History(chosen, results)


def test_consistent_winner_is_lowest_mean_across_repeats():
    space, h = _figure4_history("consistent")
    (w,) = select_winners(space, h)
    assert w.layers == (1024, 9, 11) and w.net_id == "f/1024-9-11/lr0.002/r0" and w.rank == 0


def test_best_winner_is_lowest_single_error():
    space, h = _figure4_history("best")
    (w,) = select_winners(space, h)
    assert w.net_id == "f/1024-12-11/lr0.002/r0"
    assert [x.hidden for x in select_winners(space, h, count=2)] == [12, 9]


def test_failed_repeat_makes_an_architecture_inconsistent():
    space, h = _figure4_history("consistent")
    nine_r2 = next(c for c in h.chosen if c.hidden == (9,) and c.repeat == 2)
    results = [r for r in h.results.values() if r.choice != nine_r2] + [ChoiceResult(nine_r2, "diverged")]
    (w,) = select_winners(space, History(h.chosen, results))
    assert w.hidden == 12


# ------------------------------------------------------------------------------------------------
# Staged
# ------------------------------------------------------------------------------------------------
def test_no_task_net_before_fenn_winners():
    loaded = load(SITE2)
    chooser = StagedChooser(loaded)
    h = History()
    fenn_stages = {"range_fenn", "colour_fenn"}
    for _ in range(1000):
        new = chooser.propose(h, 5)
        if any(c.stage == "task" for c in new):
            assert all(h.result(c) is not None for c in h.chosen if c.stage in fenn_stages)
            assert len([c for c in h.chosen if c.stage in fenn_stages]) == 72
        h = h.with_chosen(new)
        pending = h.pending()
        h = h.with_results(ChoiceResult(c, "finished", {"sse": abs(c.hidden[0] - 7) + c.repeat}) for c in pending[:3])
        if chooser.done(h):
            break
    task = [c for c in h.chosen if c.stage == "task"]
    assert len(task) == 36
    range_w, colour_w = chooser.winners("range_fenn", h), chooser.winners("colour_fenn", h)
    assert range_w[0].layers == (1024, 7, 11) and colour_w[0].layers == (900, 7, 11)
    for c in task:
        assert c.winners == (range_w[0], colour_w[0])
        assert c.layers[0] == 7 + 7  # winners' hidden units, no additional inputs
    assert chooser.space("task") is not None


def test_task_net_inputs_add_additional_inputs_and_reused_fenns():
    text = """
data:
  t: {generate: {scenario: conflicting_site2, exemplars: 10}}
  c: {generate: {scenario: fenn_vegetation, exemplars: 10}}
stages:
  colour:
    kind: fenn
    data: c
    inputs: [colour]
    hidden: [3, 5]
    winners: {by: best, count: 2}
  task:
    kind: tasknet
    data: t
    fenns:
      - reuse: {run: old, net: x/1024-7-11/r0, inputs: [range]}
      - colour
    additional_inputs: [range]
    hidden: [4]
"""
    loaded = loads(text)
    chooser = StagedChooser(loaded)
    h = drain(chooser, lambda c: {"sse": float(c.hidden[0])})
    task = [c for c in h.chosen if c.stage == "task"]
    assert sorted(c.layers[0] for c in task) == [7 + 3 + 1024, 7 + 5 + 1024]
    maker = Maker(loaded)
    nets = {maker.make(c).net_id: maker.make(c) for c in task}
    assert sorted(nets) == ["task/w0.0/1034-4-11/lr0.002/r0", "task/w0.1/1036-4-11/lr0.002/r0"]
    made = nets["task/w0.0/1034-4-11/lr0.002/r0"]
    assert [(f.source, f.net_id, f.units, f.modalities) for f in made.features] == [
        ("run:old", "x/1024-7-11/r0", 7, ("range",)),
        ("colour", "colour/900-3-11/lr0.002/r0", 3, ("colour",)),
    ]
    assert made.data.modalities == ("range",) and made.spec.inputs == 1034


def test_staged_budget_is_split_in_stage_order():
    text = SITE2.read_text().replace("concurrency: 20", "concurrency: 20\nbudget: 300_000_000")
    loaded = loads(text, base_dir=SITE2.parent)
    chooser = StagedChooser(loaded)
    assert chooser.budgets["monolith"] == 300_000_000  # the monolith comes first and could use it all
    assert chooser.budgets["range_fenn"] == chooser.budgets["colour_fenn"] == chooser.budgets["task"] == 0
    h = drain(chooser)
    assert {c.stage for c in h.chosen} == {"monolith"}
    assert sum(c.cost for c in h.chosen) <= 300_000_000


# ------------------------------------------------------------------------------------------------
# Maker
# ------------------------------------------------------------------------------------------------
def test_maker_makes_what_the_thesis_would_train():
    loaded = load(SITE2)
    maker = Maker(loaded)
    space = stage_space(loaded, "range_fenn")
    choice = space.choice((0, 0, space.hidden.index(9), 0, 0, 0, 0, 0), 2)
    net = maker.make(choice)
    assert net.net_id == "range_fenn/1024-9-11/lr0.002/r2"
    assert net.spec == MLPSpec((1024, 9, 11), ("sigmoid", "sigmoid"))
    assert net.job.config == TrainConfig(max_epochs=800, learning_rate=0.002, momentum=0.5, eval_every=1,
                                         checkpoint_every=50, patience=500)
    assert net.data.key == "generate:fenn_dirt:1000:1[range]"
    assert (net.data.source, net.data.scenario, net.data.exemplars, net.data.seed) == ("generate", "fenn_dirt", 1000, 1)
    assert net.kind == "fenn" and net.stage_index == 1 and net.fitness == ("sse", "steering_deviation")
    assert weight_adjustments(net.spec, net.job.config.max_epochs) == choice.cost == 9315 * 800


def test_seed_depends_on_run_stage_architecture_and_repeat_only():
    loaded = load(SITE2)
    space = stage_space(loaded, "range_fenn")
    a = space.choice((0, 0, 3, 0, 0, 0, 0, 0), 1)
    maker = Maker(loaded)
    assert maker.seed_of(a) == Maker(loaded).seed_of(a) == derive_seed(0, "range_fenn", "1024-4-11", 1)
    assert maker.seed_of(a) != maker.seed_of(space.choice((0, 0, 3, 0, 0, 0, 0, 0), 2))
    assert maker.seed_of(a) != Maker(loaded, seed=1).seed_of(a)
    # a different learning rate trains from the same initial weights
    other = NetChoice(a.stage, a.layers, 0.01, a.momentum, a.winners, a.repeat, a.max_epochs)
    assert maker.seed_of(other) == maker.seed_of(a)


def test_net_ids_name_swept_axes():
    text = """
data: {e: {generate: {scenario: edges}}}
stages:
  s: {kind: plain, data: e, hidden: [2], train: {learning_rate: [0.1, 1e-5], momentum: [0.5, 0.9]}}
"""
    loaded = loads(text)
    maker = Maker(loaded)
    ids = [maker.make(c).net_id for c in drain(StagedChooser(loaded)).chosen]
    assert ids == ["s/49-2-1/lr0.1/m0.5/r0", "s/49-2-1/lr0.1/m0.9/r0", "s/49-2-1/lr1e-05/m0.5/r0",
                   "s/49-2-1/lr1e-05/m0.9/r0"]


def test_npz_data_is_referred_to_by_content_hash(tmp_path: Path):
    npz = ROOT / "descriptors" / "examples" / "tiny_sensors.npz"
    loaded = load(ROOT / "descriptors" / "examples" / "own_npz.yaml")
    maker = Maker(loaded)
    net = maker.make(drain(StagedChooser(loaded), lambda c: {"sse": 1.0, "classification_error": 5.0}).chosen[0])
    assert net.data.source == "npz"
    assert net.data.sha256 == hashlib.sha256(npz.read_bytes()).hexdigest()
    assert net.data.path == str(npz.resolve())


def test_bundles_group_same_data_and_key_up_to_max_size():
    loaded = load(SITE2)
    maker = Maker(loaded, max_bundle=10)
    h = drain(StagedChooser(loaded), lambda c: {"sse": float(c.hidden[0] + c.repeat)})
    nets = maker.make_all(h.chosen)
    bundles = maker.bundles(nets)
    assert sum(len(b.nets) for b in bundles) == len(nets) == 144
    assert all(len(b.nets) <= 10 for b in bundles)
    for b in bundles:
        assert len({(n.data.key, n.features) for n in b.nets}) == 1
        assert len({(n.spec.inputs, n.spec.outputs, n.spec.depth) for n in b.nets}) == 1
    assert {b.data.name for b in bundles} == {"site2", "dirt", "vegetation"}
    monolith_bundles = [b for b in bundles if b.nets[0].stage == "monolith"]
    assert [len(b.nets) for b in monolith_bundles] == [9, 9, 9, 9]  # 36 nets dealt into 4 bundles
    costs = [sum(n.spec.connections for n in b.nets) for b in monolith_bundles]
    assert max(costs) / min(costs) < 1.1, costs  # balanced, so bundles on different machines end together
    assert len({b.bundle_id for b in bundles}) == len(bundles)
    assert maker.bundles(nets) == bundles  # stable


def test_bundles_never_mix_precisions_or_engines():
    text = """
name: mixed
data:
  e: {generate: {scenario: edges, exemplars: 50, seed: 1}}
stages:
  a: {kind: plain, data: e, hidden: [2, 3], train: {precision: bf16}}
  b: {kind: plain, data: e, hidden: [2, 3]}
  c: {kind: plain, data: e, hidden: [2, 3], train: {engine: dual}}
"""
    loaded = loads(text)
    maker = Maker(loaded)
    nets = maker.make_all(drain(StagedChooser(loaded), lambda c: {"sse": 1.0}).chosen)
    assert {(n.stage, n.precision, n.engine) for n in nets} == {("a", "bf16", "auto"), ("b", "fp32", "auto"),
                                                                 ("c", "fp32", "dual")}
    bundles = maker.bundles(nets)
    assert sorted(tuple(sorted({n.stage for n in b.nets})) for b in bundles) == [("a",), ("b",), ("c",)]
    same = loads(text.replace("train: {precision: bf16}", "train: {}").replace("train: {engine: dual}", "train: {}"))
    maker = Maker(same)
    assert len(maker.bundles(maker.make_all(drain(StagedChooser(same), lambda c: {"sse": 1.0}).chosen))) == 1


def test_maker_refuses_a_foreign_choice():
    from angel.exceptions import UsageError

    loaded = load(SITE2)
    maker = Maker(loaded)
    with pytest.raises(UsageError, match="no stage"):
        maker.make(NetChoice("nope", (1, 2, 3), 0.1, 0.5, (), 0, 10))
    with pytest.raises(UsageError, match="does not fit"):
        maker.make(NetChoice("range_fenn", (900, 2, 11), 0.1, 0.5, (), 0, 10))
