"""Adam, fused: the engine follows torch.optim.Adam (float64, several nets of different sizes and
depths in one bundle, receptive fields), resumes bit for bit, and says what it cannot do."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from mammoth_core.bundle import Bundle
from mammoth_core.checkpoint import states_from_bytes, states_to_bytes
from mammoth_core.exceptions import SpecError
from mammoth_core.reference import train_reference
from mammoth_core.spec import MLPSpec, row_fields
from mammoth_core.state import Directive, NetJob, TrainConfig, init_state
from mammoth_core.train import train
from tests.mammoth_core.helpers import teacher_data
from tests.mammoth_core.test_resume import assert_identical

ADAM = TrainConfig(max_epochs=60, learning_rate=0.01, optimizer="adam", eval_every=3, patience=25)


def _rel(a: list[float], b: list[float]) -> float:
    x, y = torch.tensor(a, dtype=torch.float64), torch.tensor(b, dtype=torch.float64)
    both = ~(torch.isnan(x) & torch.isnan(y))
    return float(((x - y).abs() / y.abs().clamp_min(1e-300))[both].max())


def _abs(a: list[torch.Tensor], b: list[torch.Tensor]) -> float:
    return max(float((x.double() - y.double()).abs().max()) for x, y in zip(a, b))


def _jobs() -> list[NetJob]:
    return [NetJob("a", MLPSpec((20, 3, 5)), 1, ADAM),
            NetJob("b", MLPSpec((20, 7, 5)), 2, replace(ADAM, learning_rate=0.03, beta1=0.8)),
            NetJob("c", MLPSpec((20, 4, 2, 5)), 3, ADAM),
            NetJob("d", MLPSpec((20, 6, 5), fields=row_fields(((20, (4, 5)),), 6)), 4, replace(ADAM, beta2=0.99))]


def test_the_fused_engine_follows_torch_optim_adam() -> None:
    data = teacher_data(dtype=torch.float64)
    jobs = _jobs()
    got = train(jobs, data, precision="fp64")
    for job, mine in zip(jobs, got):
        ref = train_reference(job, data, torch.float64)
        assert (mine.status, mine.epoch, mine.best_epoch) == (ref.status, ref.epoch, ref.best_epoch), job.net_id
        assert _rel(mine.train_error, ref.train_error) < 1e-10, job.net_id
        assert _rel(mine.test_error, ref.test_error) < 1e-10, job.net_id
        assert _abs(mine.weights, ref.weights) < 1e-10 and _abs(mine.biases, ref.biases) < 1e-10, job.net_id
        assert _abs(mine.best_weights, ref.best_weights) < 1e-10, job.net_id
        assert mine.train_error[-1] < 0.5 * mine.train_error[0]  # it learns
    # Adam's step does not depend on the gradient's scale, so every layer takes learning_rate itself
    assert got[0].weight_sq and len(got[0].bias_sq) == 2


def test_an_adam_net_resumes_bit_for_bit() -> None:
    data = teacher_data()
    jobs = [_jobs()[0], NetJob("e", MLPSpec((20, 5, 5)), 5, ADAM)]  # one bundle: the same adam settings
    uninterrupted = train(jobs, data)
    paused = Bundle([init_state(j) for j in jobs], data).run(
        on_epoch=lambda r: Directive(pause=True) if r.epoch == 20 else None)
    assert all(s.epoch == 21 for s in paused)
    resumed = {s.net_id: s for s in train(states_from_bytes(states_to_bytes(paused)), data)}
    for s in uninterrupted:
        r = resumed[s.net_id]
        assert_identical(s, r)
        assert all(torch.equal(x, y) for x, y in zip(s.weight_sq + s.bias_sq, r.weight_sq + r.bias_sq))


def test_adam_and_sgd_nets_train_in_bundles_of_their_own() -> None:
    data = teacher_data()
    sgd = NetJob("s", MLPSpec((20, 3, 5)), 1, TrainConfig(max_epochs=30, learning_rate=0.05))
    adam = NetJob("a", MLPSpec((20, 3, 5)), 1, replace(ADAM, max_epochs=30))
    mixed = {s.net_id: s for s in train([sgd, adam], data)}
    assert_identical(mixed["s"], train([sgd], data)[0])
    assert_identical(mixed["a"], train([adam], data)[0])
    assert mixed["s"].weight_sq == [] and mixed["a"].weight_sq


def test_what_adam_cannot_do_is_said() -> None:
    data = teacher_data()
    state = init_state(_jobs()[0])
    with pytest.raises(SpecError, match="dual engine"):
        Bundle([state], data, engine="dual")
    with pytest.raises(SpecError, match="bf16"):
        Bundle([state], data, precision="bf16")
    assert Bundle([state], data, engine="auto").engine == "primal"
    with pytest.raises(SpecError, match="optimizer"):
        TrainConfig(optimizer="rmsprop")  # type: ignore[arg-type]
    with pytest.raises(SpecError, match="beta1"):
        TrainConfig(optimizer="adam", beta1=1.0)
