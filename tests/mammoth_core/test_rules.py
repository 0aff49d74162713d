"""The training rules beyond the thesis's, fused: softmax + cross-entropy, mini-batches, weight decay
and learning-rate schedules. Each is checked in float64 against an independent autograd +
torch.optim implementation (mammoth_core.reference), with several nets of different sizes, rates and
rules in one bundle; each resumes bit for bit; and what the engine cannot do, it says."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from mammoth_core.bundle import Bundle
from mammoth_core.checkpoint import states_from_bytes, states_to_bytes
from mammoth_core.data.dataset import Dataset
from mammoth_core.exceptions import SpecError
from mammoth_core.reference import build_module, train_reference
from mammoth_core.spec import MLPSpec, row_fields
from mammoth_core.state import Directive, NetJob, TrainConfig, batch_order, init_state, lr_factor
from mammoth_core.train import train
from tests.mammoth_core.helpers import teacher_data
from tests.mammoth_core.test_adam import _abs, _rel
from tests.mammoth_core.test_resume import assert_identical


def class_data(n_in: int = 12, classes: int = 4, n_train: int = 90, n_test: int = 60, seed: int = 0,
               dtype: torch.dtype = torch.float32) -> Dataset:
    """A learnable classification task with one-hot targets: the arg-max of a random linear teacher."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n_train + n_test, n_in, generator=g, dtype=torch.float64)
    label = (x @ torch.randn(n_in, classes, generator=g, dtype=torch.float64)).argmax(1)
    t = torch.nn.functional.one_hot(label, classes).to(torch.float64)
    x, t = x.to(dtype), t.to(dtype)
    return Dataset(x[:n_train], t[:n_train], x[n_train:], t[n_train:], name="classes")


def _softmax(*layers: int, fields: tuple[tuple[tuple[int, int], ...], ...] = ()) -> MLPSpec:
    return MLPSpec(layers, ("sigmoid",) * (len(layers) - 2) + ("softmax",), fields)


def _agree(jobs: list[NetJob], data: Dataset, tol: float = 1e-9) -> list:  # type: ignore[type-arg]
    got = train(jobs, data, precision="fp64")
    for job, mine in zip(jobs, got):
        ref = train_reference(job, data, torch.float64)
        assert (mine.status, mine.epoch, mine.best_epoch) == (ref.status, ref.epoch, ref.best_epoch), job.net_id
        assert _rel(mine.train_error, ref.train_error) < tol, job.net_id
        assert _rel(mine.test_error, ref.test_error) < tol, job.net_id
        assert _abs(mine.weights, ref.weights) < tol and _abs(mine.biases, ref.biases) < tol, job.net_id
        assert _abs(mine.best_weights, ref.best_weights) < tol, job.net_id
        assert mine.train_error[-1] < 0.9 * mine.train_error[0], job.net_id  # each learns
    return got


CE = TrainConfig(max_epochs=40, learning_rate=0.05, loss="cross_entropy", eval_every=3)


def test_cross_entropy_on_softmax_outputs_follows_autograd() -> None:
    data = class_data(dtype=torch.float64)
    jobs = [NetJob("a", _softmax(12, 3, 4), 1, CE),
            NetJob("b", _softmax(12, 6, 4), 2, replace(CE, learning_rate=0.1, momentum=0.8)),
            NetJob("c", _softmax(12, 5, 3, 4), 3, CE),
            NetJob("d", _softmax(12, 4, 4, fields=row_fields(((12, (3, 4)),), 4)), 4, CE)]
    got = _agree(jobs, data)
    # the reported error is the summed cross-entropy of the weights of that epoch: check one by hand
    s = got[0]
    net = build_module(s, torch.float64, best=False)
    x = data.train_inputs.double()
    y = net(x)
    assert torch.allclose(y.sum(1), torch.ones(len(x), dtype=torch.float64))  # the module ends in a softmax
    assert math.isclose(-(data.train_targets.double() * y.log()).sum().item(), s.train_error[-1], rel_tol=1e-9)


def test_mini_batches_follow_autograd_with_an_uneven_last_batch() -> None:
    data = teacher_data(n_train=50, n_test=30, dtype=torch.float64)
    cfg = TrainConfig(max_epochs=15, learning_rate=0.05, momentum=0.7, batch=16, shuffle_seed=3, eval_every=2)
    jobs = [NetJob("a", MLPSpec((20, 3, 5)), 1, cfg),
            NetJob("b", MLPSpec((20, 8, 5)), 2, replace(cfg, learning_rate=0.02)),
            NetJob("c", MLPSpec((20, 4, 3, 5)), 3, cfg)]
    got = _agree(jobs, data)
    assert all(s.job.config.updates_per_epoch == 4 for s in got)  # 16 + 16 + 16 + 2
    assert got[0].weight_adjustments == got[0].spec.connections * 15 * 4  # a mini-batch epoch counts its updates


def test_adam_with_mini_batches_cross_entropy_weight_decay_and_a_cosine_schedule_follow_torch_optim() -> None:
    data = class_data(dtype=torch.float64)
    cfg = replace(CE, optimizer="adam", learning_rate=0.02, momentum=0.5, batch=32, weight_decay=0.01,
                  schedule="cosine")
    jobs = [NetJob("a", _softmax(12, 3, 4), 1, cfg),
            NetJob("b", _softmax(12, 7, 4), 2, replace(cfg, weight_decay=0.0, learning_rate=0.01)),
            NetJob("c", _softmax(12, 4, 3, 4), 3, replace(cfg, max_epochs=30)),  # its own cosine
            NetJob("d", _softmax(12, 5, 4, fields=row_fields(((12, (3, 4)),), 5)), 4, cfg)]
    _agree(jobs, data)


def test_sgd_weight_decay_and_step_and_cosine_schedules_follow_autograd() -> None:
    data = teacher_data(dtype=torch.float64)
    base = TrainConfig(max_epochs=40, learning_rate=0.05, momentum=0.6, eval_every=4)
    jobs = [NetJob("wd", MLPSpec((20, 4, 5)), 1, replace(base, weight_decay=0.05)),  # torch.optim.SGD itself
            NetJob("cos", MLPSpec((20, 5, 5)), 2, replace(base, schedule="cosine", weight_decay=0.01)),
            NetJob("step", MLPSpec((20, 3, 2, 5)), 3, replace(base, schedule="step", step_every=10, step_gamma=0.5)),
            NetJob("plain", MLPSpec((20, 6, 5)), 4, base)]
    got = _agree(jobs, data)
    # decay pulls the weights in: the same net without it ends with larger ones
    free = train([replace(jobs[0], config=base)], data, precision="fp64")[0]
    assert got[0].weights[0].norm() < free.weights[0].norm()


def test_the_schedules_rates() -> None:
    cos = TrainConfig(max_epochs=100, schedule="cosine")
    assert (lr_factor(cos, 0), lr_factor(cos, 50), lr_factor(cos, 100)) == (1.0, pytest.approx(0.5), pytest.approx(0.0))
    step = TrainConfig(schedule="step", step_every=10, step_gamma=0.5)
    assert [lr_factor(step, e) for e in (0, 9, 10, 25)] == [1.0, 1.0, 0.5, 0.25]
    assert lr_factor(TrainConfig(), 500) == 1.0


def test_each_epochs_order_is_its_own_and_repeatable() -> None:
    a, b = batch_order(0, 5, 100), batch_order(0, 6, 100)
    assert sorted(a.tolist()) == list(range(100)) and not torch.equal(a, b)
    assert torch.equal(a, batch_order(0, 5, 100)) and not torch.equal(a, batch_order(1, 5, 100))


def test_a_net_takes_the_same_path_alone_as_in_a_bundle_of_other_rules() -> None:
    data = class_data(dtype=torch.float64)
    cfg = replace(CE, batch=20, schedule="step", step_every=7, weight_decay=0.001)
    jobs = [NetJob("a", _softmax(12, 3, 4), 1, cfg),
            NetJob("b", _softmax(12, 6, 4), 2, replace(cfg, max_epochs=25, weight_decay=0.0)),
            NetJob("c", _softmax(12, 4, 4), 3, replace(cfg, schedule="cosine", step_every=0, learning_rate=0.1))]
    together = train(jobs, data, precision="fp64")
    for job, s in zip(jobs, together):
        alone = train([job], data, precision="fp64")[0]
        assert (s.epoch, s.best_epoch, s.job.config) == (alone.epoch, alone.best_epoch, alone.job.config)
        assert _rel(s.train_error, alone.train_error) < 1e-12 and _abs(s.weights, alone.weights) < 1e-12


def test_mini_batch_adam_cross_entropy_resumes_bit_for_bit() -> None:
    data = class_data()
    cfg = replace(CE, max_epochs=30, optimizer="adam", learning_rate=0.02, momentum=0.5, batch=25,
                  weight_decay=0.01, schedule="cosine")
    jobs = [NetJob("a", _softmax(12, 3, 4), 1, cfg), NetJob("b", _softmax(12, 5, 4), 2, cfg)]
    uninterrupted = train(jobs, data)
    paused = Bundle([init_state(j) for j in jobs], data).run(
        on_epoch=lambda r: Directive(pause=True) if r.epoch == 11 else None)
    assert all(s.epoch == 12 for s in paused)
    restored = states_from_bytes(states_to_bytes(paused))
    assert all(s.job.config == p.job.config for s, p in zip(restored, paused))  # the rules travel with the net
    resumed = {s.net_id: s for s in train(restored, data)}
    for s in uninterrupted:
        assert_identical(s, resumed[s.net_id])


def test_mini_batch_nets_resumed_at_different_epochs_train_apart_and_exactly() -> None:
    data = teacher_data()
    cfg = TrainConfig(max_epochs=20, learning_rate=0.05, batch=32)
    jobs = [NetJob("a", MLPSpec((20, 3, 5)), 1, cfg), NetJob("b", MLPSpec((20, 4, 5)), 2, cfg)]
    early = Bundle([init_state(jobs[0])], data).run(on_epoch=lambda r: Directive(pause=True) if r.epoch == 4 else None)
    late = Bundle([init_state(jobs[1])], data).run(on_epoch=lambda r: Directive(pause=True) if r.epoch == 9 else None)
    both = {s.net_id: s for s in train(early + late, data)}
    for job in jobs:
        assert_identical(both[job.net_id], train([job], data)[0])
    with pytest.raises(SpecError, match="same epoch"):
        Bundle(early + late, data)


def test_what_the_rules_cannot_do_is_said() -> None:
    data, classes = teacher_data(), class_data()
    with pytest.raises(SpecError, match="softmax outputs"):
        Bundle([init_state(NetJob("x", MLPSpec((12, 3, 4)), 1, CE))], classes)
    with pytest.raises(SpecError, match="loss cross_entropy"):
        Bundle([init_state(NetJob("x", _softmax(12, 3, 4), 1, TrainConfig()))], classes)
    with pytest.raises(SpecError, match="class probabilities"):
        Bundle([init_state(NetJob("x", _softmax(20, 3, 5), 1, CE))], data)  # regression targets
    with pytest.raises(SpecError, match="fp32"):
        Bundle([init_state(NetJob("x", MLPSpec((20, 3, 5)), 1, TrainConfig(batch=8)))], data, precision="bf16")
    for cfg in (TrainConfig(batch=8), TrainConfig(weight_decay=0.1)):
        with pytest.raises(SpecError, match="primal"):
            Bundle([init_state(NetJob("x", MLPSpec((20, 3, 5)), 1, cfg))], data, engine="dual")
    with pytest.raises(SpecError, match="output activation"):
        MLPSpec((12, 3, 4), ("softmax", "sigmoid"))
    for bad in (dict(batch=0), dict(weight_decay=-1.0), dict(schedule="step"), dict(step_every=5),
                dict(schedule="linear"), dict(loss="hinge"), dict(step_gamma=0.0), dict(updates_per_epoch=3)):
        with pytest.raises(SpecError):
            TrainConfig(**bad)  # type: ignore[arg-type]


def test_sgd_nets_of_the_thesis_are_recorded_as_before() -> None:
    """A net that uses none of the newer rules writes no new key: files and messages read as before."""
    from mammoth_core.job import config_record
    rec = config_record(TrainConfig())
    assert not {"loss", "batch", "weight_decay", "schedule", "optimizer", "beta1", "updates_per_epoch"} & set(rec)
    assert config_record(TrainConfig(batch=8, updates_per_epoch=3))["updates_per_epoch"] == 3
    assert TrainConfig(**config_record(replace(CE, batch=8, schedule="cosine"))) == replace(CE, batch=8, schedule="cosine")


def test_fitness_routines_are_curves_of_the_held_out_sets() -> None:
    """The engine follows each routine on the validation and test sets at every evaluated epoch,
    from the very outputs of that epoch's weights: the last value is the routine on the final
    weights, the best epoch's on the best ones; the curves checkpoint and resume bit for bit."""
    from mammoth_core import fitness
    from mammoth_core.mlp import forward

    data = class_data(n_train=120).with_validation(0.25)
    cfg = replace(CE, max_epochs=20, eval_every=4, batch=30)
    jobs = [NetJob("a", _softmax(12, 3, 4), 1, cfg), NetJob("b", _softmax(12, 6, 4), 2, cfg)]
    routines = ("classification_error", "sse", "no_such_routine")
    got = train(jobs, data, routines=routines)
    for s in got:
        assert set(s.curves) == {f"{r}:{split}" for r in ("classification_error", "sse") for split in fitness.SPLITS}
        for key, values in s.curves.items():
            assert len(values) == len(s.train_error) == 21
            assert [math.isfinite(v) for v in values] == [e % 4 == 0 for e in range(21)], key
        for (w, b), e in ((s.model(), 20), (s.best_model(), s.best_epoch)):
            assert e is not None
            for split, x, t in (("validation", data.validation_inputs, data.validation_targets),
                                ("test", data.test_inputs, data.test_targets)):
                assert x is not None and t is not None
                y = forward(w, b, s.spec.activations, x).double().numpy()
                for r in ("classification_error", "sse"):
                    want = float(fitness.CURVES[r](y, t.double().numpy()))
                    assert math.isclose(s.curves[f"{r}:{split}"][e], want, rel_tol=1e-5, abs_tol=1e-9), (r, split, e)
        at = s.fitness_at_best()
        assert at == {r: s.curves[f"{r}:validation"][s.best_epoch] for r in ("classification_error", "sse")}
    # the curves travel in checkpoints and a resumed net continues them exactly
    paused = Bundle([init_state(j) for j in jobs], data, routines=routines).run(
        on_epoch=lambda r: Directive(pause=True) if r.epoch == 9 else None)
    resumed = {s.net_id: s for s in train(states_from_bytes(states_to_bytes(paused)), data, routines=routines)}
    for s in got:
        r = resumed[s.net_id]
        assert_identical(s, r)
        assert set(r.curves) == set(s.curves)
        for key in s.curves:
            assert torch.equal(torch.tensor(r.curves[key]).nan_to_num(-1.0), torch.tensor(s.curves[key]).nan_to_num(-1.0))


def test_a_stage_whose_loss_is_sse_keeps_no_second_copy_of_it() -> None:
    data = teacher_data()
    s = train([NetJob("a", MLPSpec((20, 3, 5)), 1, TrainConfig(max_epochs=5))], data,
              routines=("sse", "classification_error"))[0]
    assert set(s.curves) == {"classification_error:test"}  # no validation set: the test set only


def test_curve_points_are_about_twenty_by_default_and_at_evaluated_epochs() -> None:
    from mammoth_core.fitness import curve_every

    assert curve_every(0, 1, 800) == 40 and curve_every(0, 1, 30) == 2 and curve_every(0, 3, 100) == 6
    assert curve_every(7, 5, 100) == 10  # a set value, rounded up to an evaluated epoch
    data = class_data()
    cfg = replace(CE, max_epochs=100, eval_every=1)
    s = train([NetJob("a", _softmax(12, 3, 4), 1, cfg)], data, routines=["classification_error"])[0]
    points = [e for e, v in enumerate(s.curves["classification_error:test"]) if math.isfinite(v)]
    assert points == list(range(0, 101, 5))
    fine = train([NetJob("a", _softmax(12, 3, 4), 1, replace(cfg, fitness_every=1))], data,
                 routines=["classification_error"])[0]
    assert all(math.isfinite(v) for v in fine.curves["classification_error:test"])


def test_a_diverged_net_does_not_stop_its_bundles_steering_curves() -> None:
    """steering_deviation refuses outputs that are not finite: a net of the bundle whose outputs
    blew up is ended diverged, and the other nets keep their curves."""
    from mammoth_core.data.synthetic import steering_blobs

    data = steering_blobs(60, 40, inputs=1024, seed=0)
    acts = ("relu", "linear")
    cfg = TrainConfig(max_epochs=6, learning_rate=0.01, fitness_every=1)
    wild = replace(cfg, learning_rate=1e12, lr_scale="none")
    jobs = [NetJob("ok", MLPSpec((1024, 4, 11), acts), 1, cfg), NetJob("wild", MLPSpec((1024, 4, 11), acts), 2, wild)]
    got = {s.net_id: s for s in train(jobs, data, routines=["steering_deviation"])}
    assert got["wild"].status.value == "diverged"
    assert got["ok"].status.value == "finished"
    assert all(math.isfinite(v) for v in got["ok"].curves["steering_deviation:test"])


def test_cross_entropy_and_schedules_run_on_the_dual_engine_and_in_bf16_too() -> None:
    """Only the output layer and the step sizes change: exemplar coordinates follow the same path
    (float64, to rounding) and bf16's running sums stay close to fp32."""
    jobs = [NetJob("a", _softmax(200, 3, 4), 1, replace(CE, schedule="cosine")), NetJob("b", _softmax(200, 5, 4), 2, CE)]
    d64 = class_data(n_in=200, n_train=60, n_test=40, dtype=torch.float64)
    for p, q in zip(train(jobs, d64, precision="fp64", engine="primal"), train(jobs, d64, precision="fp64", engine="dual")):
        assert _rel(p.train_error, q.train_error) < 1e-12 and _abs(p.weights, q.weights) < 1e-12
    d32 = class_data(n_in=200, n_train=60, n_test=40)
    for b, f in zip(train(jobs, d32, precision="bf16"), train(jobs, d32)):
        assert _rel(b.test_error, f.test_error) < 1e-3
