"""The NetMaker's data with a validation split: a stage's ``validation`` carves the same exemplars
for every net of it and for a Task Net on the same data; a data file's own split reaches FeNNs and
Task Nets alike (harvested on its rows too)."""

from __future__ import annotations

from pathlib import Path

import torch

from angel.descriptor import loads
from angel.netmaker import ChoiceResult, History, Maker, StagedChooser
from angel.netmaker.data import DataService
from mammoth_core.data.dataset import Dataset
from mammoth_core.data.modality import Modality
from mammoth_core.data.npz import save_npz
from mammoth_core.state import NetState
from mammoth_core.train import train

TEXT = """
seed: 4
data:
  site: DATA
stages:
  fenn:
    kind: fenn
    data: site
    inputs: [range]
    hidden: [2, 3]
    train: {max_epochs: 20, learning_rate: 0.02}
    VALIDATION
  task:
    kind: tasknet
    data: site
    fenns: [fenn]
    hidden: [2]
    train: {max_epochs: 20, learning_rate: 0.02}
    VALIDATION
"""


def _search(text: str, tmp: Path) -> list[tuple[str, Dataset]]:
    """Every net of the search (FeNNs, then the Task Net on their winner) with the data it is served."""
    loaded = loads(text, file="d.yaml", base_dir=tmp)
    chooser, maker = StagedChooser(loaded), Maker(loaded)
    states: dict[str, NetState] = {}
    service = DataService(tmp / "nm", lambda run, ids: {i: states[i] for i in ids})
    h, served = History(), []
    while not chooser.done(h):
        new = chooser.propose(h, 100)
        h = h.with_chosen(new)
        results = []
        for m in maker.make_all(new):
            ds = service.job_data(m, "r")
            [s] = train([m.job], ds)
            states[m.net_id] = s
            served.append((m.stage, ds))
            results.append(ChoiceResult(m.choice, "finished", {"sse": s.selection_error}, best_epoch=s.best_epoch,
                                        epochs=s.epoch))
        h = h.with_results(results)
    return served


def test_a_stage_carves_the_same_validation_set_for_its_nets_and_its_task_net(tmp_path: Path) -> None:
    text = TEXT.replace("DATA", "{generate: {scenario: conflicting_site2, exemplars: 60}}").replace(
        "VALIDATION", "validation: 0.25")
    served = _search(text, tmp_path)
    assert [stage for stage, _ in served] == ["fenn", "fenn", "task"]
    for _, ds in served:
        assert (ds.n_train, ds.n_validation, ds.n_test) == (45, 15, 60)
    first = served[0][1]
    assert first.validation_targets is not None
    for _, ds in served[1:]:  # the same exemplars: their targets, in order
        assert ds.validation_targets is not None and torch.equal(ds.validation_targets, first.validation_targets)
        assert torch.equal(ds.train_targets, first.train_targets)
    assert served[0][1].content_hash() == served[1][1].content_hash()  # one data set for the stage's nets


def test_a_data_files_own_split_reaches_fenns_and_the_task_net(tmp_path: Path) -> None:
    g = torch.Generator().manual_seed(0)
    t = torch.zeros(64, 11)
    t[torch.arange(64), torch.arange(64) % 11] = 1
    x = torch.rand(64, 1024, generator=g)
    save_npz(Dataset(x[:40], t[:40], x[40:52], t[40:52], name="site", modalities=(Modality("range", 1024),),
                     validation_inputs=x[52:], validation_targets=t[52:]), tmp_path / "site.npz")
    served = _search(TEXT.replace("DATA", "{path: site.npz}").replace("VALIDATION", ""), tmp_path)
    for _, ds in served:
        assert (ds.n_train, ds.n_validation, ds.n_test) == (40, 12, 12)
        assert ds.validation_targets is not None and torch.equal(ds.validation_targets, t[52:])
    task = served[-1][1]
    assert task.validation_inputs is not None and task.validation_inputs.shape == (12, task.n_inputs)
