"""The plain way: one ``nn.Module`` and one ``torch.optim.SGD`` per net, trained one after another.

This is how a user would write the sweep without ANGEL, and it serves two purposes:

* the **baseline** of ``angel bench sweep`` (the fused engine's speed-up is measured against it in
  the same run), and
* an independent **oracle** for the fused engine: autograd computes the gradients, torch's SGD
  applies momentum (``v <- m v + g; w <- w - lr v``, which equals the engine's
  ``V <- m V - lr g; w <- w + V`` for a fixed rate), and the loss is ``SSE / 2`` with the same
  per-layer learning rates and initial weights. Trained in float64 the two agree to ~1e-12.
"""

from __future__ import annotations

import math

import torch
from torch import nn

import mammoth_core._numerics  # noqa: F401  (denormals flushed before torch starts its threads)
from mammoth_core.data.dataset import Dataset
from mammoth_core.state import NetJob, NetState, NetStatus, field_mask, init_state, input_mean, layer_lr, unit_lr

__all__ = ["build_module", "plain_net", "train_reference"]

_MODULES = {"sigmoid": nn.Sigmoid, "tanh": nn.Tanh, "relu": nn.ReLU, "linear": nn.Identity}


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
        layers += [lin, _MODULES[act]()]
    return nn.Sequential(*layers)


def plain_net(job: NetJob, dtype: torch.dtype = torch.float32, device: str | torch.device = "cpu"
              ) -> tuple[NetState, nn.Sequential, torch.optim.Optimizer]:
    """A net's initial state, that state as an ``nn.Module`` on ``device``, and ``torch.optim.SGD``
    over it with each layer's step (``layer_lr``) and the net's momentum (``torch.optim.Adam`` with
    its betas and eps for an adam net)."""
    state = init_state(job, dtype)
    net = build_module(state, dtype).to(device)
    linears = [m for m in net if isinstance(m, nn.Linear)]
    groups = [
        {"params": list(lin.parameters()), "lr": layer_lr(job.config, job.spec, l)} for l, lin in enumerate(linears)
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
    patience, max epochs); divergence ends the net as ``diverged``.
    """
    state, net, opt = plain_net(job, dtype)
    cfg = job.config
    xtr, ttr = data.train_inputs.to(dtype), data.train_targets.to(dtype)
    xte, tte = data.test_inputs.to(dtype), data.test_targets.to(dtype)
    if cfg.center_inputs:  # the same convention as the engine: train on x - mean(x_train)
        state.input_offset = input_mean(data, dtype)
        xtr, xte = xtr - state.input_offset, xte - state.input_offset
    best: list[torch.Tensor] | None = None
    epoch = 0
    while True:
        due = epoch % cfg.eval_every == 0 or epoch >= cfg.max_epochs
        opt.zero_grad()
        loss = 0.5 * (net(xtr) - ttr).square().sum()
        train_sse = 2 * loss.item()
        test_sse = math.nan
        if due:
            with torch.no_grad():
                test_sse = (net(xte) - tte).square().sum().item()
        if not math.isfinite(train_sse) or (due and not math.isfinite(test_sse)):
            state.status, state.diverged_epoch = NetStatus.DIVERGED, epoch
            break
        state.train_error.append(train_sse)
        state.test_error.append(test_sse)
        if due and test_sse < state.best_test_error:
            state.best_test_error, state.best_epoch = test_sse, epoch
            best = [p.detach().clone() for p in net.parameters()]
        if epoch >= cfg.max_epochs:
            state.status = NetStatus.FINISHED
            break
        if cfg.patience is not None and due and state.best_epoch is not None and epoch - state.best_epoch >= cfg.patience:
            state.status = NetStatus.STOPPED
            break
        loss.backward()
        if not all(torch.isfinite(p.grad).all() for p in net.parameters() if p.grad is not None):
            state.status, state.diverged_epoch = NetStatus.DIVERGED, epoch
            break
        opt.step()
        epoch += 1
    state.epoch = epoch
    linears = [m for m in net if isinstance(m, nn.Linear)]
    state.weights = [lin.weight.detach().clone() for lin in linears]
    state.biases = [lin.bias.detach().clone() for lin in linears]
    if best is not None:
        state.best_weights, state.best_biases = best[0::2], best[1::2]
    return state
