"""The thesis's wider genetic search (appendix B 2.1.6): which modalities feed a net ("automatic FeNN
generation") and the resolution it reads its images at are genes of a stage's space; a net's cost
follows its genes; a FeNN read at lower resolution feeds a Task Net from full-resolution raw rows."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from angel.descriptor import DescriptorError, loads
from angel.netmaker import (
    ChoiceResult,
    Chooser,
    GeneticChooser,
    History,
    Maker,
    RandomChooser,
    StagedChooser,
    StageSpace,
    Winner,
    stage_space,
)
from angel.netmaker.data import DataService
from angel.netmaker.state import choice_from_json, choice_to_json
from mammoth_core.data.dataset import Dataset
from mammoth_core.data.modality import Modality, decimate
from mammoth_core.data.npz import load_npz, save_npz
from mammoth_core.exceptions import DataError
from mammoth_core.mammoth import FrozenNet, task_dataset
from mammoth_core.spec import row_fields
from mammoth_core.state import NetState
from mammoth_core.train import train

ROOT = Path(__file__).resolve().parents[2]


# ------------------------------------------------------------------------------------------------
# Resolution: block means
# ------------------------------------------------------------------------------------------------
def test_decimate_averages_blocks_and_partial_edges():
    m = Modality("colour", 3 * 5 * 4, (3, 5, 4))
    x = np.random.default_rng(0).random((2, 60)).astype(np.float32)
    y = decimate(x, m, 2)
    assert m.at(2) == Modality("colour", 3 * 3 * 2, (3, 3, 2))
    img, small = x.reshape(2, 3, 5, 4).astype(np.float64), y.reshape(2, 3, 3, 2)
    for c in range(3):
        for i in range(3):
            for j in range(2):
                block = img[:, c, 2 * i : 2 * i + 2, 2 * j : 2 * j + 2]  # the last row block holds one row
                np.testing.assert_allclose(small[:, c, i, j], block.reshape(2, -1).mean(1), rtol=1e-6)
    np.testing.assert_array_equal(decimate(x, m, 1), x)


def test_a_modality_without_an_image_shape_cannot_be_reduced():
    with pytest.raises(ValueError, match="no image shape"):
        Modality("imu", 6).at(2)
    with pytest.raises(ValueError, match="does not hold its 10 columns"):
        Modality("range", 10, (3, 4))


def _images(n: int, seed: int) -> Dataset:
    g = torch.Generator().manual_seed(seed)
    mods = (Modality("range", 8 * 8, (8, 8)), Modality("imu", 3))
    return Dataset(torch.rand(n, 67, generator=g), torch.rand(n, 2, generator=g), torch.rand(n, 67, generator=g),
                   torch.rand(n, 2, generator=g), name="img", modalities=mods)


def test_an_npz_keeps_image_shapes_and_a_data_set_reduces_its_images(tmp_path: Path):
    ds = _images(5, 0)
    save_npz(ds, tmp_path / "d.npz")
    back = load_npz(tmp_path / "d.npz")
    assert back.modalities == ds.modalities
    with pytest.raises(DataError, match="imu.*no image shape"):
        back.at_resolution(2)
    small = back.select(["range"]).at_resolution(4)
    assert small.modalities == (Modality("range", 4, (2, 2)),)
    want = ds.train_inputs[:, :64].double().reshape(5, 2, 4, 2, 4).mean((2, 4)).reshape(5, 4)
    torch.testing.assert_close(small.train_inputs.double(), want, rtol=1e-6, atol=1e-7)


def test_an_npz_with_a_wrong_image_shape_is_refused(tmp_path: Path):
    ds = _images(5, 0)
    save_npz(ds, tmp_path / "d.npz")
    bad = dict(np.load(tmp_path / "d.npz"))
    meta = json.loads(bytes(bad["meta"]).decode())
    meta["modalities"][0] = ["range", 64, [7, 9]]
    bad["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(tmp_path / "bad.npz", **bad)
    with pytest.raises(DataError, match=r"\(7, 9\) does not hold its 64 columns"):
        load_npz(tmp_path / "bad.npz")


def test_a_frozen_fenn_at_lower_resolution_reads_full_resolution_rows():
    ds = _images(40, 1).select(["range"])
    small = ds.at_resolution(2)
    [state] = train([_job("f", small.n_inputs, 3)], small)
    fenn = FrozenNet.from_state(state, ["range"], "f", resolution=2)
    full = _images(40, 1)  # both modalities, full resolution: what a Task Net's data holds
    got = fenn.hidden(fenn.inputs_of(full.test_inputs, full.modalities))
    want = FrozenNet.from_state(state, ["range"], "f").hidden(small.test_inputs)
    torch.testing.assert_close(got, want)
    assert fenn.content_hash() != FrozenNet.from_state(state, ["range"], "f").content_hash()
    task = task_dataset([fenn], full, additional=["imu"])
    assert task.n_inputs == 3 + 3


def _job(net_id: str, inputs: int, hidden: int):  # noqa: ANN202
    from mammoth_core.spec import MLPSpec
    from mammoth_core.state import NetJob, TrainConfig

    return NetJob(net_id, MLPSpec((inputs, hidden, 2)), 7, TrainConfig(max_epochs=20, learning_rate=0.05))


# ------------------------------------------------------------------------------------------------
# The descriptor
# ------------------------------------------------------------------------------------------------
WIDE = """
seed: 4
data:
  site: {generate: {scenario: conflicting_site2, exemplars: 60}}
stages:
  fenn:
    kind: fenn
    data: site
    inputs: INPUTS
    resolution: [4, 1, 2]
    hidden: [2, 3]
    repeats: 2
    train: {max_epochs: 30, learning_rate: 0.02}
    chooser: {kind: genetic, population: 4, generations: 3}
  task:
    kind: tasknet
    data: site
    fenns: [fenn]
    hidden: [2]
    train: {max_epochs: 30, learning_rate: 0.02}
"""


def _wide(inputs: str = "{any_of: [range, colour]}") -> str:
    return WIDE.replace("INPUTS", inputs)


def test_inputs_any_of_tries_every_subset_at_every_resolution():
    loaded = loads(_wide())
    space = stage_space(loaded, "fenn")
    assert space.input_sets == (("range",), ("colour",), ("range", "colour"))
    assert space.resolutions == (1, 2, 4)
    # range 16 x 64 -> 8 x 32 -> 4 x 16; colour 3 x 15 x 20 -> 3 x 8 x 10 -> 3 x 4 x 5
    assert space.input_widths == ((1024, 256, 64), (900, 240, 60), (1924, 496, 124))
    assert space.size == 2 * 3 * 3
    c = space.choice((0, 0, 1, 0, 0, 2, 1, 0), 1)
    assert (c.inputs, c.resolution, c.layers) == (("range", "colour"), 2, (496, 3, 11))
    assert c.cost == (496 * 3 + 3 * 11) * 30  # the reduced net's connections x max epochs
    assert Maker(loaded).net_id(c) == "fenn/range+colour/res2/496-3-11/lr0.02/r1"
    one_of = stage_space(loads(_wide("{one_of: [[colour], [colour, range]]}")), "fenn")
    assert one_of.input_sets == (("colour",), ("colour", "range"))


@pytest.mark.parametrize("change, message", [
    ("inputs: {any_of: [range], one_of: [[range]]}", "exactly one of any_of"),
    ("inputs: {any_of: [range, lidar]}", "no modality 'lidar'"),
    ("resolution: [1, 1]", "twice"),
    ("resolution: [0]", r"resolution\[0\]: 0 is less than the minimum, 1"),
])
def test_bad_genes_are_refused_with_a_reason(change: str, message: str):
    key = change.split(":")[0]
    text = "\n".join(f"    {change}" if line.strip().startswith(f"{key}:") and line.startswith("    ") and "fenns" not in line
                     else line for line in _wide().splitlines())
    with pytest.raises(DescriptorError, match=message):
        loads(text)


def test_resolution_needs_images(tmp_path: Path):
    save_npz(_images(6, 2), tmp_path / "d.npz")
    text = f"""
data: {{d: {{path: {tmp_path / 'd.npz'}}}}}
stages:
  s: {{kind: plain, data: d, hidden: [2], resolution: [1, 2]}}
"""
    with pytest.raises(DescriptorError, match="modality imu of data set 'd' has no image shape"):
        loads(text)
    assert stage_space(loads(text.replace("resolution:", "inputs: [range], resolution:")), "s").input_widths == ((64, 16),)
    task = _wide().replace("    fenns: [fenn]", "    fenns: [fenn]\n    resolution: [2]")
    with pytest.raises(DescriptorError, match="a Task Net reads its FeNNs' hidden units"):
        loads(task)


# ------------------------------------------------------------------------------------------------
# The search: genes bred, nets made, data served, a Task Net fed
# ------------------------------------------------------------------------------------------------
def _searched(chooser: Chooser) -> list[tuple[object, ...]]:
    """The points a chooser trains when the colour image at half resolution is best, whatever the
    hidden units."""
    h = History()
    while not chooser.done(h):
        h = h.with_chosen(chooser.propose(h, 100))
        h = h.with_results(ChoiceResult(c, "finished", {"sse": (0.0 if c.inputs == ("colour",) else 1.0)
                                                        + abs(c.resolution - 2) + 0.01 * c.hidden[0]})
                           for c in h.pending())
    return list(dict.fromkeys(c.point for c in h.chosen))


def test_the_genetic_chooser_breeds_inputs_and_resolution():
    space = stage_space(loads(_wide().replace("hidden: [2, 3]", "hidden: {from: 1, to: 12}")), "fenn")
    assert space.size == 12 * 3 * 3  # 12 of them the best inputs at the best resolution
    best = [sum(p[5] == ("colour",) and p[6] == 2 for p in _searched(chooser))
            for chooser in (GeneticChooser(space, seed, population=6, generations=5) for seed in range(5))]
    blind = [sum(p[5] == ("colour",) and p[6] == 2 for p in _searched(RandomChooser(space, seed, samples=30)))
             for seed in range(5)]
    print("best-gene points among 30: genetic", best, "random", blind)
    assert sum(best) > 1.5 * sum(blind)  # random: 30 x 12/108 = 3.3 expected per search; measured 33 against 17


def test_choices_with_genes_survive_the_record_and_old_records_read_the_same():
    space = stage_space(loads(_wide()), "fenn")
    c = space.choice((0, 0, 0, 0, 0, 1, 2, 0), 0)
    assert choice_from_json(choice_to_json(c)) == c
    w = Winner("fenn", 0, "fenn/colour/res4/60-2-11/lr0.02/r0", (60, 2, 11), ("colour",), 4)
    t = type(c)("task", (2, 2, 11), 0.02, 0.5, (w,), 0, 30)
    assert choice_from_json(choice_to_json(t)) == t
    old = {"stage": "s", "layers": [4, 2, 1], "lr": 0.1, "m": 0.5, "winners": [["f", 0, "f/x", [3, 1, 2]]],
           "repeat": 0, "max_epochs": 5}
    back = choice_from_json(json.dumps(old))
    assert (back.inputs, back.resolution, back.winners[0].inputs, back.winners[0].resolution) == ((), 1, (), 1)
    assert json.loads(choice_to_json(back)) == old  # written as it was


def test_a_task_net_is_fed_by_a_fenn_read_at_lower_resolution(tmp_path: Path):
    loaded = loads(_wide("[range]"))
    chooser, maker = StagedChooser(loaded), Maker(loaded)
    states: dict[str, NetState] = {}
    data = DataService(tmp_path, lambda run, ids: {i: states[i] for i in ids})
    h = History()
    made_all = []
    while not chooser.done(h):
        new = chooser.propose(h, 100)
        h = h.with_chosen(new)
        results = []
        for m in maker.make_all(new):
            ds = data.job_data(m, "r")
            assert ds.n_inputs == m.spec.inputs  # the served data fits the net, at its resolution
            if m.stage == "fenn" and m.choice.resolution > 1:
                raw = data.raw(m.data).select(["range"])
                want = raw.at_resolution(m.choice.resolution).train_inputs
                torch.testing.assert_close(ds.train_inputs, want)
            [s] = train([m.job], ds)
            states[m.net_id] = s
            made_all.append(m)
            # the FeNN read at quarter resolution does best, so the Task Net reads it
            score = s.best_test_error / (1000.0 if m.choice.resolution == 4 and m.choice.hidden == (3,) else 1.0)
            results.append(ChoiceResult(m.choice, "finished", {"sse": score}, best_epoch=s.best_epoch, epochs=s.epoch))
        h = h.with_results(results)
    task = [m for m in made_all if m.stage == "task"]
    assert len(task) == 1 and task[0].features[0].resolution == 4
    assert task[0].features[0].net_id.startswith("fenn/res4/64-3-11/")
    assert task[0].spec.inputs == 3  # the winner's hidden units


def test_a_stage_s_one_resolution_sizes_its_nets():
    """``resolution: [2]`` alone is not a gene, but it still reduces the images: the nets are
    256-H-11, and the Maker makes what the chooser proposes (it once proposed 1024-H-11, which no
    net of the stage fits, and the run waited for nets forever)."""
    text = """
data: {world: {generate: {scenario: fenn_dirt, exemplars: 60}}}
stages:
  fenn: {kind: fenn, data: world, inputs: [range], resolution: [2], hidden: [2, 3], train: {max_epochs: 5}}
"""
    loaded = loads(text)
    choices = StagedChooser(loaded).propose(History(), 10)
    assert [c.layers for c in choices] == [(256, 2, 11), (256, 3, 11)]
    made = [Maker(loaded).make(c) for c in choices]
    assert [m.data.resolution for m in made] == [2, 2] and made[0].spec.inputs == 256
    assert "res2" not in made[0].net_id  # the stage has one resolution: nothing to tell its nets apart by


def test_a_reused_fenn_says_the_resolution_it_was_trained_at():
    text = """
data: {site: {generate: {scenario: conflicting_site2, exemplars: 60}}}
stages:
  task:
    kind: tasknet
    data: site
    fenns: [{reuse: {run: earlier, net: fenn/res2/256-3-11/lr0.02/r0, inputs: [range], resolution: RES}}]
    hidden: [2]
"""
    with pytest.raises(DescriptorError, match="256-3-11 takes 256 inputs|1024 wide, but FeNN"):
        loads(text.replace("RES", "1"))  # at full resolution the range image is 1024 wide
    loaded = loads(text.replace("RES", "2"))
    (choice,) = StagedChooser(loaded).propose(History(), 10)
    (feature,) = Maker(loaded).make(choice).features
    assert (feature.net_id, feature.modalities, feature.resolution) == ("fenn/res2/256-3-11/lr0.02/r0", ("range",), 2)


def test_fenn_mutation_breeds_a_task_net_one_fenn_at_a_time():
    """A Task Net reading two FeNN stages of 4 winners each: its combination is one gene per FeNN,
    so children take each FeNN from one parent and mutations move one FeNN at a time."""
    winners = [[Winner(src, r, f"{src}/{r}", (9, 3 + r, 3)) for r in range(4)] for src in ("a", "b")]
    import itertools

    space = StageSpace(stage="t", kind="tasknet", inputs=0, outputs=3, hidden=(2,), extra=((),),
                       learning_rates=(0.01,), momenta=(0.5,), repeats=1, max_epochs=10,
                       combos=tuple(itertools.product(*winners)))
    chooser = GeneticChooser(space, seed=1, population=4, generations=4, mutation=0.0, crossover=0.0)
    assert chooser._radices == (4, 4)
    assert [chooser._digits(i) for i in (0, 3, 4, 15)] == [[0, 0], [0, 3], [1, 0], [3, 3]]
    assert all(chooser._flat(chooser._digits(i)) == i for i in range(16))
    h = History()
    while not chooser.done(h):
        h = h.with_chosen(chooser.propose(h, 100))
        h = h.with_results(ChoiceResult(c, "finished", {"sse": float(c.repeat)}) for c in h.pending())
    gens = [list(dict.fromkeys(c.winners for c in h.chosen))[k:k + 4] for k in range(0, 16, 4)]
    for parents, children in zip(gens, gens[1:]):
        pool = {w for g in gens[: gens.index(parents) + 1] for w in g}  # every point evaluated so far
        for child in children:  # no crossover: a parent with exactly one FeNN moved
            assert any(sum(x != y for x, y in zip(child, p)) == 1 for p in pool), (child, pool)


def test_connectivity_rows_gives_receptive_fields_and_counts_their_weights(tmp_path: Path):
    text = _wide("[range, colour]").replace("    resolution: [4, 1, 2]", "    resolution: [1, 2]\n    connectivity: [rows, full]")
    loaded = loads(text)
    space = stage_space(loaded, "fenn")
    assert space.connectivities == ("full", "rows") and space.size == 2 * 2 * 2
    c = space.choice((0, 0, 1, 0, 0, 0, 1, 1), 0)  # 3 hidden units on half-resolution images, rows
    assert (c.connectivity, c.resolution, c.layers) == ("rows", 2, (496, 3, 11))
    net = Maker(loaded).make(c)
    assert net.net_id == "fenn/res2/rows/496-3-11/lr0.02/r0"
    want = row_fields(((256, (8, 32)), (240, (3, 8, 10))), 3)
    assert net.spec.fields == want and net.spec.connections == c.connections == c.cost // 30
    assert c.connections == sum(b - a for f in want for a, b in f) + 3 * 11 < 496 * 3 + 3 * 11
    assert choice_from_json(choice_to_json(c)) == c and choice_from_json(choice_to_json(c)).connections == c.connections
    dense = space.choice((0, 0, 1, 0, 0, 0, 1, 0), 0)
    assert dense.connectivity == "full" and Maker(loaded).make(dense).spec.fields == ()
    save_npz(_images(6, 2).select(["imu"]), tmp_path / "imu.npz")
    flat = f"""
data: {{d: {{path: {tmp_path / 'imu.npz'}}}}}
stages:
  s: {{kind: plain, data: d, hidden: [2], connectivity: rows}}
"""
    with pytest.raises(DescriptorError, match="no modality the stage reads in data set 'd' has an image shape"):
        loads(flat)
    with pytest.raises(DescriptorError, match="connectivity rows is for stages that read raw images"):
        loads(_wide().replace("    fenns: [fenn]", "    fenns: [fenn]\n    connectivity: rows"))
