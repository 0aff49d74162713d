"""Oracle tests of the fused bundle engine.

* bundle == each net trained alone (float64: to ~1e-12; float32: close over hundreds of epochs),
* the fused engine == an independent implementation (autograd + torch.optim.SGD),
* its gradients == finite differences,
* primal == dual,
* nets stop independently and stop costing compute; divergence is a state, not a crash.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from mammoth_core.bundle import Bundle, choose_engine, epoch_flops
from mammoth_core.reference import train_reference
from mammoth_core.spec import MLPSpec
from mammoth_core.state import Directive, NetJob, NetStatus, TrainConfig, init_state
from mammoth_core.train import train

from tests.mammoth_core.helpers import sweep, teacher_data

ENGINES = ["primal", "dual"]


def _max_rel(a: list[float], b: list[float]) -> float:
    assert len(a) == len(b)
    worst = 0.0
    for x, y in zip(a, b):
        if math.isnan(x) or math.isnan(y):
            assert math.isnan(x) and math.isnan(y)
            continue
        worst = max(worst, abs(x - y) / max(abs(y), 1e-12))
    return worst


def _max_abs(ts: list[torch.Tensor], us: list[torch.Tensor]) -> float:
    return max(float((t - u).abs().max()) for t, u in zip(ts, us))


def _mixed_jobs() -> list[NetJob]:
    """Different hidden sizes, seeds, learning rates, momenta, patience; one and two hidden layers."""
    jobs = sweep(20, 5, [1, 3, 4, 7], seeds=2, max_epochs=150, learning_rate=0.05, eval_every=1)
    jobs[1] = replace(jobs[1], config=replace(jobs[1].config, learning_rate=0.02))
    jobs[2] = replace(jobs[2], config=replace(jobs[2].config, momentum=0.9))
    jobs[3] = replace(jobs[3], config=replace(jobs[3].config, patience=15, learning_rate=0.1))
    jobs[4] = replace(jobs[4], config=replace(jobs[4].config, max_epochs=60))
    return jobs


@pytest.mark.parametrize("engine", ENGINES)
def test_bundle_equals_nets_trained_alone_float64(engine: str) -> None:
    data = teacher_data(dtype=torch.float64)
    jobs = _mixed_jobs()
    together = train(jobs, data, precision="fp64", engine=engine)
    for job, t in zip(jobs, together):
        (alone,) = train([job], data, precision="fp64", engine=engine)
        assert t.status == alone.status and t.epoch == alone.epoch and t.best_epoch == alone.best_epoch
        assert _max_rel(t.train_error, alone.train_error) < 1e-12
        assert _max_rel(t.test_error, alone.test_error) < 1e-12
        assert _max_abs(t.weights, alone.weights) < 1e-12
        assert _max_abs(t.best_weights, alone.best_weights) < 1e-12


@pytest.mark.parametrize("engine", ENGINES)
def test_bundle_equals_independent_autograd_sgd(engine: str) -> None:
    """The fused engine against nn.Linear + autograd + torch.optim.SGD(momentum), float64."""
    data = teacher_data(dtype=torch.float64)
    jobs = _mixed_jobs()
    for job, mine in zip(jobs, train(jobs, data, precision="fp64", engine=engine)):
        ref = train_reference(job, data, torch.float64)
        assert (mine.status, mine.epoch, mine.best_epoch) == (ref.status, ref.epoch, ref.best_epoch), job.net_id
        assert _max_rel(mine.train_error, ref.train_error) < 1e-10
        assert _max_rel(mine.test_error, ref.test_error) < 1e-10
        assert _max_abs(mine.weights, ref.weights) < 1e-10
        assert _max_abs(mine.best_weights, ref.best_weights) < 1e-10


def test_deep_nets_of_unequal_width_follow_autograd() -> None:
    """Two hidden layers of different widths per net: padded units must stay inert."""
    data = teacher_data(dtype=torch.float64)
    cfg = TrainConfig(max_epochs=80, learning_rate=0.1)
    jobs = [
        NetJob("a", MLPSpec((20, 4, 3, 5)), 1, cfg),
        NetJob("b", MLPSpec((20, 2, 6, 5)), 2, cfg),
        NetJob("c", MLPSpec((20, 5, 1, 5), ("tanh", "sigmoid", "sigmoid")), 3, cfg),
    ]
    jobs[2] = replace(jobs[2], spec=MLPSpec((20, 5, 1, 5)))
    for engine in ENGINES:
        for job, mine in zip(jobs, train(jobs, data, precision="fp64", engine=engine)):
            ref = train_reference(job, data, torch.float64)
            assert _max_rel(mine.train_error, ref.train_error) < 1e-10
            assert _max_abs(mine.weights, ref.weights) < 1e-10


@pytest.mark.parametrize("acts", [("tanh", "sigmoid"), ("relu", "linear"), ("sigmoid", "linear")])
def test_activations_follow_autograd(acts: tuple[str, str]) -> None:
    data = teacher_data(dtype=torch.float64)
    cfg = TrainConfig(max_epochs=60, learning_rate=0.02)
    jobs = [NetJob(f"h{h}", MLPSpec((20, h, 5), acts), h, cfg) for h in (2, 5)]  # type: ignore[arg-type]
    for job, mine in zip(jobs, train(jobs, data, precision="fp64", engine="dual")):
        ref = train_reference(job, data, torch.float64)
        assert _max_rel(mine.train_error, ref.train_error) < 1e-9


def test_float32_bundle_stays_close_to_alone_over_hundreds_of_epochs() -> None:
    data = teacher_data()
    jobs = sweep(20, 5, [2, 5, 9], seeds=2, max_epochs=400, learning_rate=0.05)
    together = train(jobs, data, engine="primal")
    for job, t in zip(jobs, together):
        (alone,) = train([job], data, engine="primal")
        assert _max_rel(t.test_error, alone.test_error) < 1e-4
        assert abs(t.best_test_error - alone.best_test_error) / alone.best_test_error < 1e-4


def test_primal_and_dual_agree_in_float32() -> None:
    data = teacher_data()
    jobs = sweep(20, 5, [3, 6], seeds=2, max_epochs=300, learning_rate=0.05)
    for p, d in zip(train(jobs, data, engine="primal"), train(jobs, data, engine="dual")):
        assert _max_rel(p.test_error, d.test_error) < 1e-3
        assert _max_abs(p.weights, d.weights) < 1e-3


def test_gradients_match_finite_differences() -> None:
    """The engine's layer gradients against central differences of SSE/2 (float64)."""
    data = teacher_data(n_train=30, n_test=20, dtype=torch.float64)
    job = NetJob("fd", MLPSpec((20, 4, 3, 5)), 7, TrainConfig(max_epochs=1))
    state = init_state(job, torch.float64)
    bundle = Bundle([state], data, precision="fp64", engine="primal")
    acts, _, _, _ = bundle._forward(with_test=False)
    d1, grads, finite = bundle._gradients(acts)
    assert bool(finite.all())
    analytic_w1 = d1 @ bundle.x_train  # dE/dW1 for the one net
    analytic = [analytic_w1] + [grads[l - 1][0][0, : state.spec.layers[l + 1], : state.spec.layers[l]] for l in (1, 2)]

    def loss(weights: list[torch.Tensor]) -> float:
        h = data.train_inputs.double() - bundle.offset  # the engine trains on centred inputs
        for w, b in zip(weights, state.biases):
            h = torch.sigmoid(h @ w.t() + b)
        return 0.5 * float((h - data.train_targets.double()).square().sum())

    eps = 1e-6
    g = torch.Generator().manual_seed(0)
    for l, grad in enumerate(analytic):
        for _ in range(6):
            i = int(torch.randint(grad.shape[0], (1,), generator=g))
            k = int(torch.randint(grad.shape[1], (1,), generator=g))
            plus = [w.clone() for w in state.weights]
            minus = [w.clone() for w in state.weights]
            plus[l][i, k] += eps
            minus[l][i, k] -= eps
            numeric = (loss(plus) - loss(minus)) / (2 * eps)
            assert abs(numeric - float(grad[i, k])) < 1e-6 * max(1.0, abs(numeric))


def test_stopped_nets_leave_the_bundle() -> None:
    data = teacher_data()
    jobs = sweep(20, 5, [2, 3, 4], max_epochs=50, learning_rate=0.05)
    jobs[0] = replace(jobs[0], config=replace(jobs[0].config, max_epochs=10))
    bundle = Bundle([init_state(j) for j in jobs], data, engine="primal")
    widths = []
    for report in bundle.epochs():
        widths.append((report.epoch, len(report.net_ids), bundle.h_total, bundle.running))
    assert (9, 3, 9, 3) in widths
    assert (10, 3, 7, 2) in widths  # epoch 10 evaluates all three; then the 2-unit net's rows go
    assert (11, 2, 7, 2) in widths
    final = {s.net_id: s for s in bundle.states()}
    assert final["h2-s0"].epoch == 10 and final["h2-s0"].status is NetStatus.FINISHED
    assert final["h4-s0"].epoch == 50


def test_patience_stops_a_net_and_keeps_its_best_weights() -> None:
    data = teacher_data(n_train=40, n_test=40)
    (job,) = sweep(20, 5, [12], max_epochs=3000, learning_rate=0.3, patience=25)
    (s,) = train([job], data)
    assert s.status is NetStatus.STOPPED
    assert s.epoch - s.best_epoch == 25
    assert s.best_test_error == min(e for e in s.test_error if not math.isnan(e))
    assert s.test_error[s.best_epoch] == s.best_test_error
    assert s.weight_adjustments_to_best == s.spec.connections * s.best_epoch


def test_eval_every_and_history_layout() -> None:
    data = teacher_data()
    (job,) = sweep(20, 5, [3], max_epochs=20, learning_rate=0.05, eval_every=6)
    for engine in ENGINES:
        (s,) = train([job], data, engine=engine)
        assert len(s.train_error) == 21 and s.epoch == 20
        evaluated = [e for e, v in enumerate(s.test_error) if not math.isnan(v)]
        assert evaluated == [0, 6, 12, 18, 20]
        ref = train_reference(job, data)
        assert _max_rel(s.test_error, ref.test_error) < 1e-4


def test_divergence_is_a_state_and_spares_the_other_nets() -> None:
    data = teacher_data()
    safe = NetJob("safe", MLPSpec((20, 4, 5), ("relu", "linear")), 1, TrainConfig(max_epochs=40, learning_rate=0.01))
    wild = NetJob("wild", MLPSpec((20, 4, 5), ("relu", "linear")), 2, TrainConfig(max_epochs=40, learning_rate=50.0))
    for engine in ENGINES:
        with_wild = {s.net_id: s for s in train([safe, wild], data, engine=engine)}
        (alone,) = train([safe], data, engine=engine)
        w = with_wild["wild"]
        assert w.status is NetStatus.DIVERGED and w.diverged_epoch is not None and 0 < w.diverged_epoch < 40
        assert all(math.isfinite(v) for v in w.train_error)  # the history stops before the NaN
        assert len(w.train_error) == w.diverged_epoch
        assert all(bool(torch.isfinite(t).all()) for t in w.best_weights)
        assert with_wild["safe"].status is NetStatus.FINISHED
        assert _max_rel(with_wild["safe"].train_error, alone.train_error) < 1e-5


def test_kill_and_pause_directives() -> None:
    data = teacher_data()
    jobs = sweep(20, 5, [2, 3], max_epochs=100, learning_rate=0.05)
    bundle = Bundle([init_state(j) for j in jobs], data, engine="dual")

    def on_epoch(report):  # type: ignore[no-untyped-def]
        if report.epoch == 5:
            return Directive(stop=frozenset({"h2-s0"}))
        if report.epoch == 9:
            return Directive(pause=True)
        return None

    states = {s.net_id: s for s in bundle.run(on_epoch=on_epoch)}
    assert states["h2-s0"].status is NetStatus.KILLED and states["h2-s0"].epoch == 5
    paused = states["h3-s0"]
    assert paused.status is NetStatus.RUNNING and paused.epoch == 10 and len(paused.train_error) == 10


def test_engine_choice_follows_flops() -> None:
    assert choose_engine(1924, 1000, 1000) == "dual"
    assert choose_engine(1024, 1000, 1000) == "dual"
    assert choose_engine(49, 900, 900) == "primal"
    assert choose_engine(12, 1000, 1000) == "primal"
    assert choose_engine(1924, 40_000, 40_000) == "primal"  # Gram matrix would not fit
    assert epoch_flops(78, 1924, 1000, 1000, "primal") == 2 * 78 * 1924 * 3000


def test_bf16_mode_trains_close_to_fp32() -> None:
    data = teacher_data(n_in=200, n_train=300, n_test=300)
    jobs = sweep(200, 5, [4, 8], max_epochs=200, learning_rate=0.05)
    for engine in ENGINES:
        fp32 = train(jobs, data, engine=engine)
        bf16 = train(jobs, data, engine=engine, precision="bf16")
        for a, b in zip(fp32, bf16):
            assert abs(a.best_test_error - b.best_test_error) / a.best_test_error < 0.05


def test_net_that_does_not_fit_the_data_is_refused() -> None:
    data = teacher_data()
    (job,) = sweep(21, 5, [3])
    with pytest.raises(ValueError, match="takes 21 inputs"):
        train([job], data)


def test_build_module_runs_the_best_weights_on_raw_inputs():
    """The module a user takes out scores the net's best test error on the raw test inputs (the
    centring it trained with is folded in), not its final weights in centred coordinates."""
    from mammoth_core.reference import build_module

    data = teacher_data(dtype=torch.float64)
    (s,) = train([NetJob("n", MLPSpec((20, 4, 5)), 3, TrainConfig(max_epochs=200, learning_rate=0.5, patience=20))],
                 data, precision="fp64")
    assert s.best_epoch is not None and s.best_epoch < s.epoch and s.input_offset is not None
    with torch.no_grad():
        sse = float(((build_module(s, torch.float64)(data.test_inputs.double()) - data.test_targets.double()) ** 2).sum())
        final = float(((build_module(s, torch.float64, best=False)(data.test_inputs.double()) - data.test_targets.double()) ** 2).sum())
    assert abs(sse - s.best_test_error) < 1e-9 * s.best_test_error
    assert final > sse
