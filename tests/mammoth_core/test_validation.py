"""A validation split: it picks each net's best epoch (and so its best weights and when patience
stops it) while the test set only measures; it changes no weight; it survives checkpoints, resumes
and the data file."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from mammoth_core.bundle import Bundle
from mammoth_core.checkpoint import states_from_bytes, states_to_bytes
from mammoth_core.data.dataset import Dataset
from mammoth_core.data.npz import inspect_npz, load_npz, save_npz
from mammoth_core.exceptions import DataError
from mammoth_core.state import Directive, init_state
from mammoth_core.train import train
from tests.mammoth_core.helpers import sweep, teacher_data
from tests.mammoth_core.test_resume import assert_identical


def _one_hot(n: int, classes: int, seed: int = 0) -> Dataset:
    g = torch.Generator().manual_seed(seed)
    labels = torch.cat([torch.full((k,), c) for c, k in enumerate([n // 2, n // 3, n - n // 2 - n // 3])])
    x = torch.rand(n + 40, 6, generator=g)
    t = torch.zeros(n + 40, classes)
    t[torch.arange(n), labels] = 1
    t[torch.arange(n, n + 40), torch.arange(40) % classes] = 1
    return Dataset(x[:n], t[:n], x[n:], t[n:], name="classes")


def _plain(d: Dataset) -> Dataset:
    """The same training and test exemplars, without the validation split."""
    return Dataset(d.train_inputs, d.train_targets, d.test_inputs, d.test_targets, name=d.name)


# ------------------------------------------------------------------------------------------------
# the data set
# ------------------------------------------------------------------------------------------------
def test_a_carved_validation_set_is_stratified_disjoint_and_seeded() -> None:
    d = _one_hot(90, 3)  # classes of 45, 30 and 15
    v = d.with_validation(0.2, seed=3)
    assert (v.n_train, v.n_validation, v.n_test) == (72, 18, 40)
    assert v.validation_targets is not None
    assert v.validation_targets.sum(0).tolist() == [9.0, 6.0, 3.0]  # a fifth of each class
    rows = {tuple(r.tolist()) for r in torch.cat([v.train_inputs, v.validation_inputs])}  # type: ignore[list-item]
    assert rows == {tuple(r.tolist()) for r in d.train_inputs} and len(rows) == 90  # moved, none lost or doubled
    assert torch.equal(v.train_inputs, d.with_validation(0.2, seed=3).train_inputs)
    assert not torch.equal(v.train_inputs, d.with_validation(0.2, seed=4).train_inputs)
    kept = [i for i in range(90) if tuple(d.train_inputs[i].tolist()) in {tuple(r.tolist()) for r in v.train_inputs}]
    assert torch.equal(v.train_inputs, d.train_inputs[kept])  # order kept
    assert v.metadata["validation"] == {"fraction": 0.2, "seed": 3, "stratified": True}
    assert v.content_hash() != d.content_hash() != _plain(v).content_hash()
    assert _plain(d).content_hash() == d.content_hash()


def test_regression_targets_are_split_at_random() -> None:
    v = teacher_data().with_validation(0.25, seed=0)
    assert (v.n_train, v.n_validation) == (90, 30) and v.metadata["validation"]["stratified"] is False


@pytest.mark.parametrize(("fraction", "why"), [(0.0, "between 0 and 1"), (1.0, "between 0 and 1"),
                                                (0.001, "both need some")])
def test_a_validation_fraction_that_leaves_nothing_is_refused(fraction: float, why: str) -> None:
    with pytest.raises(DataError, match=why):
        teacher_data().with_validation(fraction)


def test_validation_sets_are_checked_like_test_sets() -> None:
    d = teacher_data()
    with pytest.raises(DataError, match="has a validation set already"):
        d.with_validation(0.2).with_validation(0.2)
    with pytest.raises(DataError, match="come together"):
        Dataset(d.train_inputs, d.train_targets, d.test_inputs, d.test_targets, validation_inputs=d.test_inputs)
    with pytest.raises(DataError, match="validation exemplar.* also appear in the training set"):
        Dataset(d.train_inputs[10:], d.train_targets[10:], d.test_inputs, d.test_targets,
                validation_inputs=d.train_inputs[:11], validation_targets=d.train_targets[:11])
    with pytest.raises(DataError, match="validation exemplar.* also appear in the test set"):
        Dataset(d.train_inputs[10:], d.train_targets[10:], d.test_inputs, d.test_targets,
                validation_inputs=d.test_inputs[:3], validation_targets=d.test_targets[:3])
    with pytest.raises(DataError, match="columns"):
        Dataset(d.train_inputs[10:], d.train_targets[10:], d.test_inputs, d.test_targets,
                validation_inputs=d.train_inputs[:10, :5], validation_targets=d.train_targets[:10])
    bad = d.train_targets[:10].clone()
    bad[2, 1] = math.nan
    with pytest.raises(DataError, match="non-finite"):
        Dataset(d.train_inputs[10:], d.train_targets[10:], d.test_inputs, d.test_targets,
                validation_inputs=d.train_inputs[:10], validation_targets=bad)


def test_a_data_file_carries_its_validation_split(tmp_path: Path) -> None:
    v = _one_hot(90, 3).with_validation(0.2)
    path = save_npz(v, tmp_path / "d.npz")
    info = inspect_npz(path)
    assert (info.n_train, info.n_validation, info.n_test) == (72, 18, 40) and info.splits == ("train", "validation", "test")
    back = load_npz(path)
    assert back.content_hash() == v.content_hash()
    assert back.validation_inputs is not None and torch.equal(back.validation_inputs, v.validation_inputs)  # type: ignore[arg-type]
    plain = save_npz(_plain(v), tmp_path / "p.npz")
    assert inspect_npz(plain).n_validation == 0 and not load_npz(plain).has_validation


def test_a_data_file_with_half_a_validation_split_is_refused(tmp_path: Path) -> None:
    import numpy as np

    v = teacher_data().with_validation(0.2)
    path = save_npz(v, tmp_path / "d.npz")
    arrays = dict(np.load(path))
    del arrays["validation/targets"]
    np.savez(tmp_path / "half.npz", **arrays)  # type: ignore[arg-type]
    with pytest.raises(DataError, match="missing array") as e:
        inspect_npz(tmp_path / "half.npz")
    assert "validation/targets" in str(e.value)
    arrays = dict(np.load(path))
    arrays["validation/targets"] = arrays["validation/targets"][:, :3]
    np.savez(tmp_path / "narrow.npz", **arrays)  # type: ignore[arg-type]
    with pytest.raises(DataError, match="validation targets have 3 columns"):
        inspect_npz(tmp_path / "narrow.npz")


# ------------------------------------------------------------------------------------------------
# training
# ------------------------------------------------------------------------------------------------
def _jobs(**cfg: object):  # type: ignore[no-untyped-def]
    return sweep(20, 5, [2, 4, 7], seeds=2, max_epochs=200, learning_rate=1.0, eval_every=3, **cfg)  # some overfit


@pytest.mark.parametrize("engine", ["primal", "dual"])
def test_a_validation_split_changes_no_weight_and_picks_the_best_epoch(engine: str) -> None:
    v = teacher_data(n_train=60, dtype=torch.float64).with_validation(0.25, seed=1)
    with_split = train(_jobs(), v, engine=engine, precision="fp64")
    without = {s.net_id: s for s in train(_jobs(), _plain(v), engine=engine, precision="fp64")}
    for s in with_split:
        o = without[s.net_id]
        # the same training exemplars give the same weights and curves (to rounding: the held-out
        # columns change the GEMMs' shapes, not what the training columns compute)
        assert torch.allclose(torch.tensor(s.train_error), torch.tensor(o.train_error), rtol=1e-12, atol=0)
        assert torch.allclose(torch.tensor(s.test_error), torch.tensor(o.test_error), rtol=1e-12, atol=0, equal_nan=True)
        for a, b in zip(s.weights, o.weights):
            assert torch.allclose(a, b, rtol=1e-10, atol=1e-13)
        # the validation error picks: its first minimum over the evaluated epochs
        val = torch.tensor(s.validation_error, dtype=torch.float64)
        assert len(s.validation_error) == len(s.train_error) == 201
        assert s.best_epoch == int(torch.where(torch.isnan(val), math.inf, val).argmin())
        assert s.best_validation_error == s.validation_error[s.best_epoch] == float(val.nan_to_num(math.inf).min())
        assert s.best_test_error == s.test_error[s.best_epoch]
        assert s.selection_error == s.best_validation_error
        # without a split the test error picks, so the test error reported is the lowest one
        test = torch.tensor(o.test_error, dtype=torch.float64).nan_to_num(math.inf)
        assert o.best_test_error == float(test.min()) and o.validation_error == [] and o.best_validation_error == math.inf
    assert any(s.best_epoch != without[s.net_id].best_epoch for s in with_split)  # the choice is really another


def test_the_best_weights_are_those_of_the_best_validation_epoch() -> None:
    v = teacher_data(n_train=60, dtype=torch.float64).with_validation(0.25, seed=1)
    jobs = _jobs()
    done = train(jobs, v, precision="fp64")
    assert sum(1 for s in done if s.best_epoch is not None and s.best_epoch < 200) >= 3  # before the end
    for job, s in zip(jobs, done):
        assert s.best_epoch is not None
        again = train([replace(job, config=replace(job.config, max_epochs=s.best_epoch))], v, precision="fp64")[0]
        for a, b in zip(again.model()[0], s.best_model()[0]):
            assert torch.allclose(a, b, rtol=1e-12, atol=1e-14)


def test_patience_counts_epochs_without_a_better_validation_error() -> None:
    v = teacher_data(n_train=60).with_validation(0.25, seed=1)
    stopped = [s for s in train(sweep(20, 5, [2, 4, 7], seeds=2, max_epochs=400, learning_rate=1.0, patience=12), v)
               if s.status.value == "stopped"]
    assert stopped
    for s in stopped:
        assert s.best_epoch is not None and s.epoch == s.best_epoch + 12
        assert min(x for x in s.validation_error[s.best_epoch + 1:] if not math.isnan(x)) >= s.best_validation_error
        assert s.test_error[s.best_epoch] == s.best_test_error  # the test error there, not the lowest one
    reports: list[object] = []
    train(_jobs(), v, on_epoch=lambda r: reports.append(r))
    first = reports[0]
    assert first.validation_error is not None and len(first.best_validation_error) == 6  # type: ignore[attr-defined]
    assert first.best_selection_error == first.best_validation_error  # type: ignore[attr-defined]
    nothing: list[object] = []
    train(_jobs(), _plain(v), on_epoch=lambda r: nothing.append(r))
    assert nothing[0].validation_error is None and nothing[0].best_validation_error == ()  # type: ignore[attr-defined]


@pytest.mark.parametrize("engine", ["primal", "dual"])
def test_a_net_with_a_validation_split_resumes_bit_for_bit(engine: str) -> None:
    v = teacher_data(n_train=60).with_validation(0.25, seed=1)
    uninterrupted = train(_jobs(patience=20), v, engine=engine)
    paused = Bundle([init_state(j) for j in _jobs(patience=20)], v, engine=engine).run(
        on_epoch=lambda r: Directive(pause=True) if r.epoch == 31 else None)
    blob = states_to_bytes(paused)
    resumed = {s.net_id: s for s in train(states_from_bytes(blob), v, engine=engine)}
    for s in uninterrupted:
        r = resumed[s.net_id]
        assert_identical(s, r)
        assert str(s.validation_error) == str(r.validation_error) and s.best_validation_error == r.best_validation_error


def test_bf16_trains_with_a_validation_split() -> None:
    v = teacher_data(n_train=60).with_validation(0.25, seed=1)
    fp32 = {s.net_id: s for s in train(_jobs(), v)}
    for s in train(_jobs(), v, precision="bf16"):
        assert len(s.validation_error) == 201 and s.best_validation_error < s.validation_error[0]
        assert abs(s.best_validation_error - fp32[s.net_id].best_validation_error) < 0.05 * fp32[s.net_id].best_validation_error
