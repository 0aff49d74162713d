"""The plain way: one ``nn.Module`` and one ``torch.optim.SGD`` per net, trained one after another.

This is how a user would write the sweep without ANGEL, and it serves two purposes:

* the **baseline** of ``angel bench sweep`` (the fused engine's speed-up is measured against it in
  the same run), and
* an independent **oracle** for the fused engine: autograd computes the gradients, torch's SGD
  applies momentum (``v <- m v + g; w <- w - lr v``, which equals the engine's
  ``V <- m V - lr g; w <- w + V`` for a fixed rate), and the loss is ``SSE / 2`` with the same
  per-layer learning rates and initial weights. Trained in float64 the two agree to ~1e-12.
  The newer rules follow torch as users write them: ``cross_entropy`` is ``-(t * log_softmax(z)).sum()``
  on the logits, mini-batches step once per batch in :func:`~mammoth_core.state.batch_order`'s
  order, ``weight_decay`` is torch.optim's on a parameter group of the weights (biases in one
  without), adam is ``torch.optim.Adam`` and a schedule sets each group's rate every epoch. One
  exception, by design: sgd *with a schedule* is written out by hand (``V <- m V - lr_e g``; ``W <- W +
  V``, the thesis's momentum on the step), since torch's SGD keeps its momentum in gradient units
  and would scale past gradients by today's rate; with a constant rate the two are the same.
"""

from __future__ import annotations

import math

import torch
from torch import nn

import mammoth_core._numerics  # noqa: F401  (denormals flushed before torch starts its threads)
from mammoth_core.data.dataset import Dataset
from mammoth_core.state import (NetJob, NetState, NetStatus, batch_order, field_mask, init_state, input_mean, layer_lr,
                                lr_factor, unit_lr, updates_per_epoch, with_config)

__all__ = ["build_module", "plain_net", "train_reference"]

_MODULES: dict[str, type[nn.Module]] = {"sigmoid": nn.Sigmoid, "tanh": nn.Tanh, "relu": nn.ReLU, "linear": nn.Identity}


def _activation(act: str) -> nn.Module:
    return nn.Softmax(dim=-1) if act == "softmax" else _MODULES[act]()


def build_module(state: NetState, dtype: torch.dtype = torch.float32, *, best: bool = True) -> nn.Sequential:
    """An ``nn.Sequential`` of Linear + activation layers that runs on raw inputs: the state's weights
    at its best test error (``best=False``: its current ones), with the input centring it trained
    with folded into the first layer's biases (:meth:`NetState.best_model`). A fresh state's are its
    initial weights either way."""
    weights, biases = state.best_model() if best else state.model()
    layers: list[nn.Module] = []
    for w, b, act in zip(weights, biases, state.spec.activations):
        lin = nn.Linear(w.shape[1], w.shape[0], dtype=dtype)
        with torch.no_grad():
            lin.weight.copy_(w)
            lin.bias.copy_(b)
        layers += [lin, _activation(act)]
    return nn.Sequential(*layers)


def plain_net(job: NetJob, dtype: torch.dtype = torch.float32, device: str | torch.device = "cpu"
              ) -> tuple[NetState, nn.Sequential, torch.optim.Optimizer]:
    """A net's initial state, that state as an ``nn.Module`` on ``device``, and ``torch.optim.SGD``
    over it with each layer's step (``layer_lr``) and the net's momentum (``torch.optim.Adam`` with
    its betas and eps for an adam net); two parameter groups per layer, its weights (with the net's
    ``weight_decay``) then its bias (none)."""
    state = init_state(job, dtype)
    net = build_module(state, dtype).to(device)
    linears = [m for m in net if isinstance(m, nn.Linear)]
    wd = job.config.weight_decay
    groups = [
        {"params": [p], "lr": layer_lr(job.config, job.spec, l), "weight_decay": wd if p is lin.weight else 0.0}
        for l, lin in enumerate(linears) for p in (lin.weight, lin.bias)
    ]
    mask = field_mask(job.spec, dtype)
    if mask is not None:  # receptive fields: no gradient outside them, and each unit its own step
        scale = (torch.tensor(unit_lr(job.config, job.spec), dtype=torch.float64)
                 / layer_lr(job.config, job.spec, 0)).to(device, dtype)
        w_scale = (mask.to(device) * scale[:, None])
        linears[0].weight.register_hook(lambda g: g * w_scale)  # type: ignore[no-untyped-call]
        linears[0].bias.register_hook(lambda g: g * scale)  # type: ignore[no-untyped-call]
    c = job.config
    if c.optimizer == "adam":
        return state, net, torch.optim.Adam(groups, lr=c.learning_rate, betas=(c.beta1, c.beta2), eps=c.eps)
    return state, net, torch.optim.SGD(groups, lr=c.learning_rate, momentum=c.momentum)


def train_reference(job: NetJob, data: Dataset, dtype: torch.dtype = torch.float32) -> NetState:
    """Train one net the plain way. Returns a NetState with history, best epoch and best weights.

    Follows the same semantics as the fused engine (epoch numbering, evaluation schedule,
    patience, max epochs, the loss and the rules of its config); divergence ends the net as
    ``diverged``. The data's validation split, if any, is not used: the test error selects.
    """
    cfg = job.config
    if cfg.batch is not None:
        job = with_config(job, updates_per_epoch=updates_per_epoch(cfg, data.n_train))
        cfg = job.config
    state, net, opt = plain_net(job, dtype)
    xtr, ttr = data.train_inputs.to(dtype), data.train_targets.to(dtype)
    xte, tte = data.test_inputs.to(dtype), data.test_targets.to(dtype)
    if cfg.center_inputs:  # the same convention as the engine: train on x - mean(x_train)
        state.input_offset = input_mean(data, dtype)
        xtr, xte = xtr - state.input_offset, xte - state.input_offset
    base_lr = [g["lr"] for g in opt.param_groups]
    velocity = [torch.zeros_like(p) for p in net.parameters()]  # sgd with a schedule, written out

    def loss_of(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        if cfg.loss == "cross_entropy":  # on the logits: the module without its final Softmax
            logits: torch.Tensor = net[:-1](x)
            return -(t * torch.log_softmax(logits, dim=-1)).sum()
        y: torch.Tensor = net(x)
        return 0.5 * (y - t).square().sum()

    def error(x: torch.Tensor, t: torch.Tensor) -> float:
        with torch.no_grad():
            v = loss_of(x, t).item()
        return v if cfg.loss == "cross_entropy" else 2 * v

    def step(x: torch.Tensor, t: torch.Tensor, factor: float) -> bool:
        opt.zero_grad()
        loss_of(x, t).backward()  # type: ignore[no-untyped-call]
        params = list(net.parameters())
        if not all(torch.isfinite(p.grad).all() for p in params if p.grad is not None):
            return False
        if cfg.optimizer == "sgd" and cfg.schedule != "constant":
            with torch.no_grad():
                for p, v, g in zip(params, velocity, opt.param_groups):
                    assert p.grad is not None
                    grad = p.grad + g["weight_decay"] * p if g["weight_decay"] else p.grad
                    v.mul_(cfg.momentum).add_(grad, alpha=-g["lr"] * factor)
                    p.add_(v)
            return True
        for g, lr in zip(opt.param_groups, base_lr):
            g["lr"] = lr * factor
        opt.step()
        return True

    best: list[torch.Tensor] | None = None
    epoch = 0
    while True:
        due = epoch % cfg.eval_every == 0 or epoch >= cfg.max_epochs
        train_err = error(xtr, ttr)
        test_err = error(xte, tte) if due else math.nan
        if not math.isfinite(train_err) or (due and not math.isfinite(test_err)):
            state.status, state.diverged_epoch = NetStatus.DIVERGED, epoch
            break
        state.train_error.append(train_err)
        state.test_error.append(test_err)
        if due and test_err < state.best_test_error:
            state.best_test_error, state.best_epoch = test_err, epoch
            best = [p.detach().clone() for p in net.parameters()]
        if epoch >= cfg.max_epochs:
            state.status = NetStatus.FINISHED
            break
        if cfg.patience is not None and due and state.best_epoch is not None and epoch - state.best_epoch >= cfg.patience:
            state.status = NetStatus.STOPPED
            break
        factor = lr_factor(cfg, epoch)
        if cfg.batch is None:
            ok = step(xtr, ttr, factor)
        else:
            order = batch_order(cfg.shuffle_seed, epoch, len(xtr))
            ok = all(step(xtr[idx], ttr[idx], factor) for idx in torch.split(order, cfg.batch))
        if not ok:
            state.status, state.diverged_epoch = NetStatus.DIVERGED, epoch
            break
        epoch += 1
    state.epoch = epoch
    linears = [m for m in net if isinstance(m, nn.Linear)]
    state.weights = [lin.weight.detach().clone() for lin in linears]
    state.biases = [lin.bias.detach().clone() for lin in linears]
    if best is not None:
        state.best_weights, state.best_biases = best[0::2], best[1::2]
    return state
