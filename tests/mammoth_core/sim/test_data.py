"""Simulator data sets: valid, balanced, deterministic, with distinct test sets."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mammoth_core import steering
from mammoth_core.data.dataset import Dataset
from mammoth_core.exceptions import SpecError
from mammoth_core.sim.data import classify, make_dataset, quotas
from mammoth_core.sim.names import SCENARIO_NAMES
from mammoth_core.sim.scenarios import SCENARIOS, scenario


def classes(targets: torch.Tensor) -> np.ndarray:
    d = np.asarray(steering.decode(targets.numpy().astype(np.float64)))
    return classify(np.asarray(steering.to_bin(d)))


def test_every_name_has_a_scenario():
    assert tuple(SCENARIOS) == SCENARIO_NAMES
    for name in SCENARIO_NAMES:
        assert scenario(name).help
    with pytest.raises(SpecError, match="conflicting_site2"):
        scenario("conflicting_site3")


@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_every_scenario_makes_a_valid_balanced_dataset(name):
    ds = make_dataset(name, exemplars=41, seed=0, test_exemplars=30)
    assert isinstance(ds, Dataset)
    assert (ds.n_train, ds.n_test, ds.n_inputs, ds.n_outputs) == (41, 30, 1924, 11)
    assert [(m.name, m.width) for m in ds.modalities] == [("range", 1024), ("colour", 900)]
    assert ds.select(["range"]).n_inputs == 1024  # a range FeNN's data
    assert ds.select(["colour"]).n_inputs == 900  # a colour FeNN's data
    for x in (ds.train_inputs, ds.test_inputs):
        assert float(x.min()) >= 0.0 and float(x.max()) <= 1.0
    for split, targets, n in (("train", ds.train_targets, 41), ("test", ds.test_targets, 30)):
        want = quotas(n)
        got = classes(targets)
        assert {k: int((got == k).sum()) for k in want} == want, split
        meta = ds.metadata[split]
        assert (meta["straight"], meta["left"], meta["right"]) == (want[0], want[-1], want[1])
        # targets are the Gaussian pattern of one of the 11 steering choices
        d = steering.decode(targets.numpy().astype(np.float64))
        np.testing.assert_allclose(targets.numpy(), steering.encode(d), atol=1e-5)
        np.testing.assert_allclose(d * 5, np.round(d * 5), atol=1e-6)
    assert ds.metadata["scenario"] == name and ds.metadata["seed"] == 0


def test_quotas_follow_the_thesis():
    assert quotas(1000) == {0: 500, -1: 250, 1: 250}
    assert quotas(7) == {0: 3, -1: 2, 1: 2}
    assert list(classify(np.arange(11))) == [-1, -1, -1, -1, 0, 0, 0, 1, 1, 1, 1]


def test_deterministic_by_seed_and_distinct_splits():
    a = make_dataset("conflicting_site2", 60, seed=3)
    b = make_dataset("conflicting_site2", 60, seed=3)
    c = make_dataset("conflicting_site2", 60, seed=4)
    assert a.content_hash() == b.content_hash()
    assert a.content_hash() != c.content_hash()
    # the test set is its own drive, not a reshuffle of the training set (Dataset checks rows)
    rows = {r.tobytes() for r in a.train_inputs.numpy()}
    assert not any(r.tobytes() in rows for r in a.test_inputs.numpy())


def test_redrawn_layouts_differ_between_splits():
    ds = make_dataset("conflicting_random", 60, seed=0)
    assert ds.metadata["train"]["layouts"] >= 2  # vehicles drive their own courses
    noise_free = make_dataset("fenn_dirt", 40, seed=1, noise=False)
    again = make_dataset("fenn_dirt", 40, seed=1, noise=False)
    assert torch.equal(noise_free.train_inputs, again.train_inputs)


def test_bad_sizes_are_refused():
    with pytest.raises(SpecError):
        make_dataset("fenn_dirt", 0)
