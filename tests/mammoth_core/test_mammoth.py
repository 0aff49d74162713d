"""MAMMOTH composition: frozen FeNNs, the harvest and its cache, inference from raw inputs."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from mammoth_core.data.dataset import Dataset, Modality
from mammoth_core.exceptions import DataError, SpecError
from mammoth_core.mammoth import ActivationCache, FrozenNet, MammothNet, forward_passes_avoided, task_dataset
from mammoth_core.spec import MLPSpec
from mammoth_core.state import NetJob, TrainConfig
from mammoth_core.train import train


def _two_modality_task(seed: int = 0) -> Dataset:
    """Targets need both modalities: t = sigmoid(a·x_a - b·x_b) — neither half alone suffices."""
    g = torch.Generator().manual_seed(seed)
    xa, xb = torch.rand(400, 12, generator=g), torch.rand(400, 8, generator=g)
    wa, wb = torch.randn(12, 3, generator=g), torch.randn(8, 3, generator=g)
    t = torch.sigmoid(2 * (xa @ wa - xb @ wb))
    x = torch.cat([xa, xb], dim=1)
    return Dataset(x[:200], t[:200], x[200:], t[200:], name="two",
                   modalities=(Modality("a", 12), Modality("b", 8)))


def _fenns(data: Dataset) -> list[FrozenNet]:
    cfg = TrainConfig(max_epochs=150, learning_rate=0.1)
    out = []
    for mod, h, width in (("a", 4, 12), ("b", 3, 8)):
        sub = data.select([mod])
        # the FeNN's own target: the *opposite* of the task (its output is irrelevant to MAMMOTH)
        opposite = Dataset(sub.train_inputs, 1 - sub.train_targets, sub.test_inputs, 1 - sub.test_targets,
                           modalities=sub.modalities)
        (s,) = train([NetJob(f"fenn_{mod}", MLPSpec((width, h, 3)), seed=h, config=cfg)], opposite)
        out.append(FrozenNet.from_state(s, [mod]))
    return out


def test_task_net_learns_on_harvested_activations_and_fenns_stay_frozen(tmp_path: Path) -> None:
    data = _two_modality_task()
    fenns = _fenns(data)
    before = [f.content_hash() for f in fenns]
    snapshot = [[w.clone() for w in f.weights] for f in fenns]
    cache = ActivationCache(tmp_path)
    tds = task_dataset(fenns, data, cache=cache)
    assert tds.n_inputs == 7 and [m.name for m in tds.modalities] == ["fenn_a", "fenn_b"]
    cfg = TrainConfig(max_epochs=300, learning_rate=0.1)
    (task,) = train([NetJob("task", MLPSpec((7, 6, 3)), seed=1, config=cfg)], tds)
    assert task.best_test_error < 0.5 * task.test_error[0]
    assert [f.content_hash() for f in fenns] == before
    for f, ws in zip(fenns, snapshot):
        assert all(torch.equal(a, b) for a, b in zip(f.weights, ws))
    # inference from raw inputs equals the Task Net on the harvest
    net = MammothNet(tuple(fenns), FrozenNet.from_state(task, ["fenn_a", "fenn_b"]))
    raw = net.forward(data.test_inputs, data.modalities)
    w, b = task.best_model()
    via_harvest = FrozenNet("t", task.spec, tuple(w), tuple(b), ("fenn_a", "fenn_b")).outputs(tds.test_inputs)
    assert torch.allclose(raw, via_harvest, atol=1e-6)
    assert net.connections == 12 * 4 + 4 * 3 + 8 * 3 + 3 * 3 + 7 * 6 + 6 * 3


def test_frozen_copy_is_independent_of_the_trained_state() -> None:
    data = _two_modality_task()
    cfg = TrainConfig(max_epochs=5)
    (s,) = train([NetJob("f", MLPSpec((12, 3, 3)), seed=0, config=cfg)], data.select(["a"]))
    f = FrozenNet.from_state(s, ["a"])
    h = f.content_hash()
    s.best_weights[0].add_(1.0)  # the trainer's tensors change later: the FeNN must not
    assert f.content_hash() == h and not f.weights[0].requires_grad


def test_cached_harvest_equals_recomputed_and_is_counted(tmp_path: Path) -> None:
    data = _two_modality_task()
    fenns = _fenns(data)
    cache = ActivationCache(tmp_path)
    first = task_dataset(fenns, data, cache=cache)
    assert cache.stats.harvests == 2 and cache.stats.forward_passes == 2 * 400
    again = task_dataset(fenns, data, cache=cache)
    assert cache.stats.harvests == 2 and cache.stats.hits == 2
    fresh_cache = ActivationCache(tmp_path)  # a new process: reads the disk entries
    from_disk = task_dataset(fenns, data, cache=fresh_cache)
    assert fresh_cache.stats.harvests == 0 and fresh_cache.stats.hits == 2
    recomputed = torch.cat([f.hidden(f.inputs_of(data.train_inputs, data.modalities)) for f in fenns], dim=1)
    for d in (first, again, from_disk):
        assert torch.equal(d.train_inputs, recomputed)
    # a damaged cache file is recomputed, not trusted
    for p in tmp_path.glob("harvest-*"):
        p.write_bytes(b"garbage")
    damaged = ActivationCache(tmp_path)
    assert torch.equal(task_dataset(fenns, data, cache=damaged).train_inputs, recomputed)
    assert damaged.stats.harvests == 2


def test_forward_passes_avoided_counts_every_epoch_a_task_net_trained() -> None:
    data = _two_modality_task()
    fenns = _fenns(data)
    tds = task_dataset(fenns, data)
    cfg = TrainConfig(max_epochs=20, eval_every=5)
    states = train([NetJob(f"t{h}", MLPSpec((7, h, 3)), seed=h, config=cfg) for h in (2, 4)], tds)
    # 21 training evaluations (epochs 0..20) and 5 test evaluations (0, 5, 10, 15, 20), two FeNNs
    assert forward_passes_avoided(states, fenns, data) == 2 * (21 * 200 + 5 * 200) * 2


def test_additional_raw_inputs_and_mismatches() -> None:
    data = _two_modality_task()
    fenns = _fenns(data)[:1]
    tds = task_dataset(fenns, data, additional=["b"])
    assert tds.n_inputs == 4 + 8 and tds.modalities[-1].name == "b"
    task = FrozenNet("task", MLPSpec((12, 2, 3)), tuple(torch.zeros(o, i) for i, o in ((12, 2), (2, 3))),
                     tuple(torch.zeros(o) for o in (2, 3)), ("fenn_a", "b"))
    net = MammothNet(tuple(fenns), task, additional=("b",))
    assert net.forward(data.test_inputs, data.modalities).shape == (200, 3)
    with pytest.raises(SpecError, match="has 12 inputs but the FeNNs give 4 = 4 hidden units"):
        MammothNet(tuple(fenns), task)
    with pytest.raises(DataError, match="reads modality 'lidar'"):
        FrozenNet("x", fenns[0].spec, fenns[0].weights, fenns[0].biases, ("lidar",)).inputs_of(
            data.test_inputs, data.modalities)
    with pytest.raises(SpecError, match="no hidden layer"):
        _ = FrozenNet("flat", MLPSpec((12, 3)), (torch.zeros(3, 12),), (torch.zeros(3),), ("a",)).hidden_units
