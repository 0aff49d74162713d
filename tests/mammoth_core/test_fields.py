"""Receptive fields on the first layer ("patterns of connectivity", thesis 3.3 and B 2.1.6): a unit
connects to some input columns only, its fan-in is its field's size (initial weights and step scale
by it), its weights outside the field start and stay 0, it fuses with dense nets in one bundle, and
the engine follows an independent autograd implementation in float64 and resumes bit for bit."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from mammoth_core.checkpoint import states_from_bytes, states_to_bytes
from mammoth_core.exceptions import SpecError
from mammoth_core.reference import train_reference
from mammoth_core.spec import MLPSpec
from mammoth_core.state import NetJob, NetState, TrainConfig, field_mask, init_state, unit_lr
from mammoth_core.train import train

from tests.mammoth_core.helpers import teacher_data

# 20 inputs as a 4 x 5 image: three units on overlapping bands of rows, one on two disjoint blocks
FIELDS = (((0, 10),), ((5, 15),), ((10, 20),), ((0, 3), (17, 20)))


def _jobs(epochs: int = 120) -> list[NetJob]:
    cfg = TrainConfig(max_epochs=epochs, learning_rate=0.05, momentum=0.5)
    return [
        NetJob("fields", MLPSpec((20, 4, 5), fields=FIELDS), 11, cfg),
        NetJob("dense", MLPSpec((20, 3, 5)), 12, cfg),
        NetJob("fields-deep", MLPSpec((20, 4, 3, 5), fields=FIELDS), 13, TrainConfig(max_epochs=epochs, learning_rate=0.1)),
    ]


def test_a_field_counts_its_own_weights_and_fan_in():
    spec = MLPSpec((20, 4, 5), fields=FIELDS)
    assert spec.fan_ins() == (10, 10, 10, 6)
    assert spec.connections == 36 + 4 * 5 and MLPSpec((20, 4, 5)).connections == 100
    s = init_state(_jobs()[0], torch.float64)
    mask = field_mask(spec, torch.float64)
    assert mask is not None and bool((s.weights[0][mask == 0] == 0).all())
    bound = 1 / math.sqrt(6)  # the last unit's fan-in is 6, not 20
    assert float(s.weights[0][3].abs().max()) <= bound and float(s.weights[0][3].abs().max()) > 1 / math.sqrt(20)
    assert unit_lr(_jobs()[0].config, spec) == [0.05 / math.sqrt(n) for n in (10, 10, 10, 6)]
    dense = init_state(_jobs()[1], torch.float64)  # a dense net draws exactly as before fields existed
    g = torch.Generator().manual_seed(12)
    want = (torch.rand(3, 20, generator=g, dtype=torch.float64) * 2 - 1) * (1.0 / math.sqrt(20))
    assert torch.equal(dense.weights[0], want)


@pytest.mark.parametrize("bad, why", [
    ((((0, 10),),) * 3, "needs 4, got 3"),
    ((((0, 10),), ((5, 15),), ((10, 21),), ((0, 3),)), "within the 20 inputs"),
    ((((0, 10),), ((5, 5),), ((10, 20),), ((0, 3),)), "not sorted, disjoint, non-empty"),
    ((((0, 10),), ((8, 12), (5, 7)), ((10, 20),), ((0, 3),)), "not sorted"),
])
def test_a_bad_field_is_refused(bad, why):  # noqa: ANN001
    with pytest.raises(SpecError, match=why):
        MLPSpec((20, 4, 5), fields=bad)


def test_fields_follow_autograd_and_stay_inside_their_fields_in_one_bundle_with_dense_nets():
    data = teacher_data(dtype=torch.float64)
    jobs = _jobs()
    mine = train(jobs, data, precision="fp64", engine="auto")
    for job, s in zip(jobs, mine):
        ref = train_reference(job, data, torch.float64)
        assert (s.status, s.epoch, s.best_epoch) == (ref.status, ref.epoch, ref.best_epoch), job.net_id
        worst = max(abs(a - b) / max(abs(b), 1e-12) for a, b in zip(s.train_error, ref.train_error))
        assert worst < 1e-10, (job.net_id, worst)
        assert max(float((w - r).abs().max()) for w, r in zip(s.weights, ref.weights)) < 1e-10
        mask = field_mask(job.spec, torch.float64)
        if mask is not None:
            for w in (s.weights[0], s.best_weights[0], s.weight_velocity[0]):
                assert bool((w[mask == 0] == 0).all()), job.net_id
    assert mine[0].train_error[-1] < 0.5 * mine[0].train_error[0]  # it learns


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_a_net_with_fields_resumes_bit_for_bit(precision: str):
    data = teacher_data()
    jobs = [NetJob(j.net_id, j.spec, j.seed, replace(j.config, checkpoint_every=20)) for j in _jobs(80)]
    snapshots: dict[int, list[NetState]] = {}

    def keep(states: list[NetState]) -> None:
        running = [s for s in states if not s.status.is_finished()]
        if running:
            snapshots.setdefault(running[0].epoch, []).extend(running)

    whole = {s.net_id: s for s in train(jobs, data, precision=precision, on_checkpoint=keep)}  # type: ignore[arg-type]
    back = states_from_bytes(states_to_bytes(snapshots[40]))
    assert [s.spec for s in back] == [j.spec for j in jobs]  # the fields survive the checkpoint
    resumed = {s.net_id: s for s in train(back, data, precision=precision)}  # type: ignore[arg-type]
    for n, s in whole.items():
        assert s.train_error == resumed[n].train_error, n
        assert all(torch.equal(a, b) for a, b in zip(s.weights, resumed[n].weights)), n
