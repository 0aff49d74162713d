"""The conflicting-obstacle experiment on tiny settings: the structure and arithmetic of its result
(weight adjustments, sequential cost, harvest, z-values, files that replay), not how well it drives."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from angel.experiment import (
    BUNDLE_FORMAT,
    ExperimentResult,
    conflicting_experiment,
    drive_table,
    epochs_near_best,
    load_driver,
    load_mammoth,
    save_mammoth,
)
from mammoth_core.checkpoint import load_states, save_states, states_to_bytes
from mammoth_core.exceptions import CheckpointError, SpecError
from mammoth_core.mammoth import FrozenNet, MammothNet
from mammoth_core.sim.data import MODALITIES
from mammoth_core.sim.driving import drive
from mammoth_core.spec import MLPSpec
from mammoth_core.state import NetJob, NetState, init_state

N, EPOCHS, CYCLES, EVAL = 150, 60, 200, 10
SIZES = (2, 3)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[ExperimentResult, list[str], Path]:
    out = tmp_path_factory.mktemp("winners")
    lines: list[str] = []
    result = conflicting_experiment(N, seed=0, hidden=SIZES, fenn_hidden=SIZES, task_hidden=SIZES, repeats=2,
                                    max_epochs=EPOCHS, task_max_epochs=EPOCHS, eval_every=EVAL, cycles=CYCLES, out_dir=out,
                                    progress=lines.append)
    return result, lines, out


def test_every_family_sweeps_its_sizes_times_repeats(tiny):
    r = tiny[0]
    widths = {"monolith": 1924, "range_fenn": 1024, "colour_fenn": 900}
    for fam in (r.monolith, *r.fenns, r.task):
        assert sorted(n.hidden for n in fam.summary.nets) == [2, 2, 3, 3]
        assert all(n.epochs == EPOCHS for n in fam.summary.nets)
        inputs = widths.get(fam.role, sum(MLPSpec.parse(f.chosen.net).hidden[0] for f in r.fenns))
        assert {MLPSpec.parse(n.net).layers[::2] for n in fam.summary.nets} == {(inputs, 11)}
    assert [f.modalities for f in r.fenns] == [("range",), ("colour",)]
    assert r.task.modalities == ("range_fenn", "colour_fenn")
    assert r.data["site2"]["n_train"] == r.data["dirt"]["n_test"] == N
    assert r.data["dirt"]["inputs"] == 1024 and r.data["vegetation"]["inputs"] == 900


def test_winners_are_picked_by_best_test_error(tiny):
    r = tiny[0]
    for fam in (r.monolith, *r.fenns, r.task):
        lowest = min(fam.summary.nets, key=lambda n: n.best_test_error)
        assert fam.best == lowest and fam.chosen == lowest  # fenn_choice="best" by default
        same = [n for n in fam.summary.nets if n.hidden == fam.summary.consistent_hidden]
        assert fam.consistent == min(same, key=lambda n: n.best_test_error)
        means = {h.hidden: h.mean_best_test_error for h in fam.summary.by_hidden}
        assert fam.consistent.hidden == min(means, key=means.__getitem__)
    for name in ("monolith", "range_fenn", "colour_fenn", "task"):
        fam = {"monolith": r.monolith, "task": r.task, **{f.role: f for f in r.fenns}}[name]
        assert r.states[name].net_id == fam.chosen.net_id
        assert r.states[name].best_epoch == fam.chosen.best_epoch


def test_weight_adjustments_are_connections_times_best_epoch(tiny):
    r = tiny[0]
    c = r.cost
    chosen = [*(f.chosen for f in r.fenns), r.task.chosen, r.monolith.chosen]
    assert [row.net for row in c.nets] == [n.net for n in chosen]
    for row, net in zip(c.nets, chosen):
        assert net.best_epoch is not None and (net.best_epoch % EVAL == 0 or net.best_epoch == EPOCHS)
        assert row.epochs == net.best_epoch
        assert row.connections == MLPSpec.parse(net.net).connections
        assert row.weight_adjustments == row.connections * row.epochs == net.weight_adjustments_to_best
    fenn_wa = [row.weight_adjustments for row in c.fenns]
    assert c.mammoth_sequential == max(fenn_wa) + c.task_net.weight_adjustments
    assert c.mammoth_total == sum(fenn_wa) + c.task_net.weight_adjustments
    assert c.monolith == c.monolith_net.weight_adjustments
    assert c.ratio == pytest.approx(c.mammoth_sequential / c.monolith)
    # whole sweeps: every net x every epoch trained
    s = r.search
    assert s["monolith"] == sum(MLPSpec.parse(n.net).connections * EPOCHS for n in r.monolith.summary.nets)
    assert s["mammoth_sequential"] == max(f.summary.weight_adjustments for f in r.fenns) + s["task"]


def test_near_best_cost_counts_to_the_first_epoch_within_one_percent(tiny):
    r = tiny[0]
    states = [r.states["range_fenn"], r.states["colour_fenn"], r.states["task"], r.states["monolith"]]
    for row, state in zip(r.cost_near_best.nets, states):
        e = epochs_near_best(state)
        assert row.net == str(state.spec) and row.epochs == e
        assert row.weight_adjustments == state.spec.connections * e
        assert e <= state.best_epoch and state.test_error[e] <= 1.01 * state.best_test_error
        assert all(not err <= 1.01 * state.best_test_error for err in state.test_error[:e])


def test_epochs_near_best_on_a_made_up_history():
    s = init_state(NetJob("n", MLPSpec((2, 2, 1)), seed=0))
    s.test_error = [10.0, math.nan, 5.2, math.nan, 5.04, 5.0, 5.01]
    s.best_test_error, s.best_epoch = 5.0, 5
    assert epochs_near_best(s) == 4  # 5.04 <= 5.05; 5.2 is not
    assert epochs_near_best(s, tolerance=0.05) == 2
    assert epochs_near_best(s, tolerance=0.0) == 5


def test_the_harvest_ran_once_per_fenn(tiny):
    h = tiny[0].harvest
    assert (h.fenns, h.harvests, h.hits) == (2, 2, 0)
    assert h.forward_passes == 2 * (N + N)  # each FeNN saw every training and test exemplar once
    # without it: 4 Task Nets x 2 FeNNs x (61 training passes + 7 test evaluations) x 150 exemplars
    assert h.forward_passes_avoided == 4 * 2 * (EPOCHS + 1 + EPOCHS // EVAL + 1) * N
    assert h.forward_passes_saved == h.forward_passes_avoided - h.forward_passes


def test_drives_and_z_values_are_consistent(tiny):
    r = tiny[0]
    rows = {d.driver: d for d in r.drives}
    assert set(rows) == {"monolith", "mammoth", "straight", "ioda"}
    assert {d.cycles for d in r.drives} == {16 * math.ceil(CYCLES / 16)}
    assert rows["ioda"].mean_deviation == 0.0
    for d in r.drives:
        assert d.collisions_per_million == pytest.approx(1e6 * d.collisions / d.cycles)
    assert [(z.sample1, z.sample2) for z in r.z] == [("monolith", "mammoth"), ("monolith", "straight"),
                                                      ("mammoth", "straight")]
    for z in r.z:
        a, b = rows[z.sample1], rows[z.sample2]
        se = math.sqrt(a.deviation_variance / a.cycles + b.deviation_variance / b.cycles)
        assert z.z == pytest.approx((a.mean_deviation - b.mean_deviation) / se)
    trace = r.traces[("conflicting_site2", "mammoth")]
    assert trace.mean_deviation == rows["mammoth"].mean_deviation


def test_saved_winners_replay_the_same_drive(tiny):
    r, _, out = tiny
    assert r.files == {"monolith": str(out / "monolith.safetensors"), "mammoth": str(out / "mammoth.safetensors")}
    for kind in ("monolith", "mammoth"):
        driver = load_driver(r.files[kind])
        assert driver.kind == kind
        replay = drive(driver.policy, "conflicting_site2", CYCLES, 0)
        assert replay.mean_deviation == r.drive_row(kind).mean_deviation
        assert replay.collisions == r.drive_row(kind).collisions
    # a bundle is also a plain checkpoint: the FeNN states, then the Task Net's
    states = load_states(r.files["mammoth"])
    assert [s.net_id for s in states] == [r.fenns[0].chosen.net_id, r.fenns[1].chosen.net_id, r.task.chosen.net_id]
    assert load_driver(r.files["mammoth"]).connections == sum(s.spec.connections for s in states)


def test_result_serialises_and_progress_names_each_phase(tiny):
    r, lines, _ = tiny
    d = json.loads(json.dumps(r.to_dict()))
    assert set(d) >= {"settings", "data", "monolith", "fenns", "task", "harvest", "drives", "z", "cost",
                      "search", "seconds", "files"}
    assert d["cost"]["ratio"] == r.cost.ratio and d["settings"]["max_epochs"] == EPOCHS
    assert d["seconds"]["total"] >= sum(v for k, v in d["seconds"].items() if k != "total") * 0.99
    text = "\n".join(lines)
    for phase in ("data:", "monolith:", "range_fenn:", "colour_fenn:", "harvest:", "task net:", "drive:", "saved:"):
        assert phase in text
    table = drive_table(r.drives)
    assert [c.header for c in table.columns][1:] == [d.driver for d in r.drives]


def test_disk_cache_serves_a_second_run_and_consistent_fenns(tmp_path):
    kw = dict(hidden=(2,), fenn_hidden=(2, 3), task_hidden=(2,), repeats=2, max_epochs=20, task_max_epochs=20,
              cycles=16, fenn_choice="consistent", cache_dir=tmp_path)
    first = conflicting_experiment(40, seed=1, **kw)
    second = conflicting_experiment(40, seed=1, **kw)
    assert (first.harvest.harvests, second.harvest.harvests, second.harvest.hits) == (2, 0, 2)
    assert second.harvest.forward_passes == 0
    assert second.task.chosen == first.task.chosen  # same harvest, same Task Nets
    for f in first.fenns:
        assert f.choice == "consistent" and f.chosen == f.consistent


@pytest.mark.parametrize("kw, text", [
    ({"repeats": 0}, "repeats"),
    ({"max_epochs": 0}, "max_epochs"),
    ({"task_max_epochs": 0}, "task_max_epochs"),
    ({"hidden": ()}, "hidden"),
    ({"task_hidden": (0,)}, "task_hidden"),
    ({"fenn_choice": "worst"}, "fenn_choice"),
    ({"cycles": 0}, "cycles"),
])  # fmt: skip
def test_impossible_settings_raise_before_any_work(kw, text):
    with pytest.raises(SpecError, match=text):
        conflicting_experiment(10, **kw)


# --- the bundle format ---------------------------------------------------------------------------
def _state(layers: tuple[int, ...], name: str, seed: int) -> NetState:
    return init_state(NetJob(name, MLPSpec(layers), seed=seed))


def _pieces() -> tuple[list[tuple[str, NetState, tuple[str, ...]]], NetState]:
    fenns: list[tuple[str, NetState, tuple[str, ...]]] = [
        ("range_fenn", _state((1024, 3, 11), "r", 1), ("range",)),
        ("colour_fenn", _state((900, 2, 11), "c", 2), ("colour",))]
    return fenns, _state((5, 4, 11), "t", 3)


def test_bundle_round_trip_runs_from_raw_inputs(tmp_path):
    fenns, task = _pieces()
    path = save_mammoth(tmp_path / "m.safetensors", fenns, task)
    b = load_mammoth(path)
    assert b.layout == MODALITIES and [f.name for f in b.net.fenns] == ["range_fenn", "colour_fenn"]
    direct = MammothNet(tuple(FrozenNet.from_state(s, m, n) for n, s, m in fenns),
                        FrozenNet.from_state(task, ["range_fenn", "colour_fenn"], "task"))
    x = torch.rand(5, 1924)
    assert torch.equal(b.net.forward(x, MODALITIES), direct.forward(x, MODALITIES))
    header = json.loads(path.read_bytes()[8 : 8 + int.from_bytes(path.read_bytes()[:8], "little")])
    assert json.loads(header["__metadata__"]["mammoth"])["format"] == BUNDLE_FORMAT


def test_bundle_refuses_pieces_that_do_not_compose(tmp_path):
    fenns, _ = _pieces()
    with pytest.raises(SpecError, match="inputs"):
        save_mammoth(tmp_path / "m.safetensors", fenns, _state((7, 4, 11), "t", 3))
    with pytest.raises(SpecError, match="unique"):
        save_mammoth(tmp_path / "m.safetensors", [fenns[0], fenns[0]], _state((6, 4, 11), "t", 3))


def test_plain_and_damaged_files_are_checkpoint_errors(tmp_path):
    fenns, task = _pieces()
    plain = save_states(tmp_path / "plain.safetensors", [task])
    with pytest.raises(CheckpointError, match="plain checkpoint"):
        load_mammoth(plain)
    blob = states_to_bytes([s for _, s, _ in fenns] + [task])
    n = int.from_bytes(blob[:8], "little")
    meta = json.loads(blob[8 : 8 + n])["__metadata__"]
    for bad, text in (("{not json", "damaged"), (json.dumps({"format": "other/1"}), "format"),
                      (json.dumps({"format": BUNDLE_FORMAT, "fenns": [{"net_id": "nope", "name": "x",
                                   "modalities": ["range"]}], "task": "t", "layout": [["range", 1024]]}), "nope")):
        path = tmp_path / "bad.safetensors"
        path.write_bytes(st_save(st_load(blob), metadata={**meta, "mammoth": bad}))
        with pytest.raises(CheckpointError, match=text):
            load_driver(path)
    with pytest.raises(CheckpointError, match="cannot read"):
        load_driver(tmp_path / "missing.safetensors")
    with pytest.raises(CheckpointError, match="angel drive needs one monolith"):
        load_driver(save_states(tmp_path / "fenn.safetensors", [fenns[0][1]]))
