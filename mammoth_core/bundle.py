"""Fused training of many MLPs that share one data set: a *bundle*.

Sweeping hidden units and seeds means many tiny nets over the same exemplars. One by one, each
net's first-layer GEMM is too thin to use the machine (1924 x 7 weights against 1000 exemplars);
together they are one wide GEMM. A bundle packs N nets so that every epoch is a handful of large
operations, and each net still follows exactly the trajectory it would follow alone:

* **Layer 1 (inputs -> first hidden layer)** — the only layer that touches the raw inputs and
  holds almost all the FLOPs. The nets' weight rows are stacked: ``W1`` is ``(sum of hidden
  units, inputs)``. Rows never mix, so each net's pre-activations, gradients and updates are
  those of the net alone.
* **Layers 2.. (hidden -> ... -> outputs)** — tiny and different in shape per net; they run as
  batched matmuls over a zero-padded ``(N, out, in)`` stack. Padding rows and columns stay exactly
  zero, and nets never share a matmul, so a diverging net cannot pollute another. The second
  layer's biases ride on a row of ones gathered under each net's activations, so its forward pass
  and its weight gradient are one batched matmul each.
* **No allocation in the loop.** Every epoch writes into the same buffers; layer 1's best-so-far
  weights, while every net keeps improving, are kept by swapping tensors rather than copying.
* **Train and test in one pass.** The training, validation (where the data has a split) and test
  inputs are one matrix. The forward pass at epoch ``e`` gives the training error (and the
  gradient) and the held-out errors of the same weights at once; the validation error, where
  there is one, selects the best epoch (see :mod:`mammoth_core.state`, "Selection").

Two algebraically identical ways to run layer 1 (``engine``):

* ``primal`` — the textbook one: ``Z = W1 X^T`` and ``dW1 = D X_train``.
* ``dual`` — *exemplar coordinates*. Batch gradient descent only ever adds multiples of the
  training exemplars to a weight row (``dW1 = D X_train``), so ``W1_e = W1_0 + C_e X_train`` for a
  coefficient matrix ``C`` of shape ``(hidden, n_train)``, and the pre-activations are
  ``Z_e = Z_0 + C_e G`` with the Gram matrix ``G = X_train X_all^T`` computed once. Per epoch
  that costs ``2 * hidden * n_train * n_all`` FLOPs instead of ``2 * hidden * inputs * (n_all +
  n_train)``: for the thesis's 1924-input nets on 1000 + 1000 exemplars, 2.9x fewer. The weights
  themselves are formed only when needed (snapshots, the end). Biases ride along as a constant
  input of 1 (``G + 1``). ``auto`` picks ``dual`` when it needs fewer FLOPs and the Gram matrix
  fits in memory.

Precision: ``fp32`` (default), ``fp64`` (for oracle tests) or opt-in ``bf16``. In bf16 mode the
weights, momenta and every small layer stay fp32; only layer 1's big GEMMs run in bf16 (AMX on
recent Xeons). Rounding a whole product to bf16 each epoch would add 0.4% noise to every
pre-activation, so bf16 mode keeps the layer-1 pre-activations as a running fp32 sum and adds
each epoch's *step* (``V X^T``, or ``V_C G`` in exemplar coordinates) computed in bf16 — the
rounding then scales with the small step, not the whole value — and recomputes them exactly in
fp32 every ``BF16_REFRESH`` epochs so rounding cannot accumulate. A net paused between two
recomputations carries its running sum in its state (:class:`~mammoth_core.state.Bf16Sum`), so a
resumed bf16 net, like an fp32 one, continues bit for bit.

Nets stop independently (max epochs, patience, divergence, a kill request); a stopped net's rows
are dropped from the bundle, so it stops costing compute.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import cast

import torch

import mammoth_core._numerics  # noqa: F401  (denormals flushed before torch starts its threads)
from mammoth_core.data.dataset import Dataset
from mammoth_core.engines import GRAM_MEMORY_LIMIT, choose_engine, epoch_flops
from mammoth_core.exceptions import SpecError
from mammoth_core.fitness import CURVES, ON_TENSORS, curve_every, curve_key
from mammoth_core.state import (
    Bf16Sum,
    Directive,
    DualState,
    EngineMode,
    EpochReport,
    NetState,
    NetStatus,
    OnCheckpoint,
    OnEpoch,
    Precision,
    batch_order,
    bundle_key,
    input_mean,
    layer_lr,
    lr_factor,
    unit_lr,
    updates_per_epoch,
    with_config,
)
from mammoth_core.state import field_mask as mask_of

__all__ = ["Bundle", "choose_engine", "epoch_flops", "GRAM_MEMORY_LIMIT"]

# bf16 mode: epochs between exact fp32 recomputations of layer-1 pre-activations. On the Figure 4
# sweep at 1924 inputs (60 nets), the worst net's best test error moved 0.36% from fp32's at 50,
# 0.11% at 20 and 0.06% at 10, for 0%, 3-8% and 16% more time.
BF16_REFRESH = 20

_ACT_OUT: dict[str, Callable[[torch.Tensor, torch.Tensor], torch.Tensor]] = {  # out = f(z)
    "sigmoid": lambda z, out: torch.sigmoid(z, out=out),
    "tanh": lambda z, out: torch.tanh(z, out=out),
    "relu": lambda z, out: torch.clamp_min(z, 0.0, out=out),
    "linear": lambda z, out: out.copy_(z),
}
# softmax outputs keep their logits through the layer loop: the cross-entropy block of
# Bundle._forward turns them into probabilities and log-probabilities at once

_ACT: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {  # z = f(z) in place
    "sigmoid": torch.sigmoid_,
    "tanh": torch.tanh_,
    "relu": torch.relu_,
    "linear": lambda t: t,
    "softmax": lambda t: t,
}


def _act_grad(delta: torch.Tensor, y: torch.Tensor, act: str, out: torch.Tensor) -> torch.Tensor:
    """delta * f'(z) into ``out`` (which may be ``delta``), from the activation's output y = f(z)."""
    if act == "sigmoid":  # delta * y * (1 - y), one fused kernel
        return cast(torch.Tensor, torch.ops.aten.sigmoid_backward.grad_input(delta, y, grad_input=out))
    if act == "tanh":  # delta * (1 - y^2)
        return cast(torch.Tensor, torch.ops.aten.tanh_backward.grad_input(delta, y, grad_input=out))
    if act == "relu":
        return torch.mul(delta, y > 0, out=out)
    # linear, and softmax under cross-entropy: the error y - t already is dE/dz
    return out if out is delta else out.copy_(delta)


def _recenter(s: NetState, offset: torch.Tensor | None) -> NetState:
    """The state with its first-layer biases moved to inputs centred on ``offset`` (None: raw).

    ``W (x - a) + b = W (x - c) + b + W (c - a)``: a fresh net, or one already trained on these
    coordinates, is returned unchanged (no rounding), anything else is converted.
    """
    old = s.input_offset
    if (old is None and offset is None) or (old is not None and offset is not None and torch.equal(old, offset)):
        return s
    if s.epoch == 0 and s.best_epoch is None and s.dual is None:
        return replace(s, input_offset=None if offset is None else offset.clone())  # fresh: start there
    zero = torch.zeros_like(s.weights[0][0])
    shift = (zero if offset is None else offset.to(zero.dtype)) - (zero if old is None else old.to(zero.dtype))
    w, vw, bw = s.weights[0], s.weight_velocity[0], s.best_weights[0]
    return replace(
        s,
        biases=[s.biases[0] + w @ shift, *s.biases[1:]],
        bias_velocity=[s.bias_velocity[0] + vw @ shift, *s.bias_velocity[1:]],
        best_biases=[s.best_biases[0] + bw @ shift, *s.best_biases[1:]],
        input_offset=None if offset is None else offset.clone(),
        dual=None,  # exemplar coordinates and running pre-activations belong to the old centring
        bf16_sum=None,
    )


@dataclass
class _Net:
    """Per-net bookkeeping inside a bundle (the tensors live packed in the Bundle)."""

    state: NetState
    sizes: tuple[int, ...]  # layer sizes
    epoch: int
    best_epoch: int | None
    best_error: float  # the selection error at best_epoch: validation where the data has a split, else test
    best_test: float  # the test error at best_epoch
    best_validation: float  # the validation error at best_epoch (inf: no split, or none yet)


@dataclass
class _Primal:
    """Layer 1 in weight coordinates: ``[W1 | b1 | 0]`` rows against inputs ``[x | 1 | 0]``."""

    w: torch.Tensor  # (H, k1)
    v: torch.Tensor  # momentum buffer (adam: the first moment), (H, k1)
    best: torch.Tensor  # (H, k1) at each net's best epoch
    s: torch.Tensor | None = None  # adam: the second moment, (H, k1)

    def select(self, rows: torch.Tensor) -> _Primal:
        return _Primal(self.w.index_select(0, rows), self.v.index_select(0, rows), self.best.index_select(0, rows),
                       None if self.s is None else self.s.index_select(0, rows))


@dataclass
class _Dual:
    """Layer 1 in exemplar coordinates: ``W1 = origin_w + coeff @ X_train`` (biases likewise)."""

    origin_w: torch.Tensor  # (H, in)
    origin_b: torch.Tensor  # (H, 1)
    coeff: torch.Tensor  # (H, n_train)
    coeff_v: torch.Tensor  # momentum buffer, (H, n_train)
    best_coeff: torch.Tensor  # (H, n_train)
    z0: torch.Tensor  # (H, n_all): origin_w @ X_all^T + origin_b

    def select(self, rows: torch.Tensor) -> _Dual:
        return _Dual(*(t.index_select(0, rows) for t in (
            self.origin_w, self.origin_b, self.coeff, self.coeff_v, self.best_coeff, self.z0)))


@dataclass
class _Stack:
    """A weight layer after the first: every net's matrix zero-padded into ``(N, out_pad, in_pad)``."""

    w: torch.Tensor
    b: torch.Tensor  # (N, out_pad, 1)
    v: torch.Tensor
    vb: torch.Tensor
    best_w: torch.Tensor
    best_b: torch.Tensor
    s: torch.Tensor | None = None  # adam: second moments of w and b
    sb: torch.Tensor | None = None

    def select(self, idx: torch.Tensor, out_pad: int, in_pad: int) -> _Stack:
        def pick(t: torch.Tensor, cols: int) -> torch.Tensor:
            return t.index_select(0, idx)[:, :out_pad, :cols].contiguous()

        return _Stack(pick(self.w, in_pad), pick(self.b, 1), pick(self.v, in_pad), pick(self.vb, 1),
                      pick(self.best_w, in_pad), pick(self.best_b, 1),
                      None if self.s is None else pick(self.s, in_pad), None if self.sb is None else pick(self.sb, 1))


@dataclass
class _Work:
    """Buffers one epoch writes into, reused epoch after epoch (no allocation in the hot loop)."""

    a1: torch.Tensor  # (N, pad[1] + 1, nb): gathered layer-1 activations; the last row is all ones
    outs: list[torch.Tensor]  # per stacked layer: (N, pad[l + 1], nb)
    err: torch.Tensor  # (N, outputs, nb)


@dataclass
class _GradWork:
    """Buffers of the backward pass (training columns only)."""

    delta_out: torch.Tensor  # (N, outputs, n_train)
    back: list[torch.Tensor]  # per stacked layer l: (N, pad[l], n_train), the delta passed down
    d1: torch.Tensor  # (H, n_train): layer 1's delta in concatenated rows


@dataclass
class _Layout:
    """Everything derived from the nets' specs and configs, for the nets in their current order."""

    pad: list[int]  # padded width of each layer
    h_total: int  # concatenated layer-1 rows
    offs: list[int]  # net j owns layer-1 rows offs[j]:offs[j+1]
    net_rows: list[torch.Tensor]
    gather: torch.Tensor  # concatenated rows -> padded (N * (pad[1] + 1)); missing slots read a zero
    # row, the extra last slot of each net reads a row of ones (the next layer's bias rides on it)
    scatter: torch.Tensor  # padded slots -> concatenated rows
    neg_lr1: torch.Tensor  # (H, 1): -step size of layer 1, per row
    uniform_neg_lr1: float | None  # the layer-1 step when every net shares it (folded into the GEMM)
    mom1: torch.Tensor  # (H, 1)
    uniform_momentum: float | None  # the momentum when every net shares it (faster path)
    neg_lr: list[torch.Tensor]  # per stacked layer: (N, 1, 1)
    mom: torch.Tensor  # (N, 1, 1)
    decay1: torch.Tensor | None  # (H, 1): each row's weight decay (None: no net decays)
    decay: torch.Tensor | None  # (N, 1, 1)
    masks: list[torch.Tensor | None]  # per stacked layer: zero out padded units of unequal hidden layers
    field_mask: torch.Tensor | None  # (H, k1): 0 outside each layer-1 unit's receptive field (None: all dense)
    max_epochs: list[int]
    patience: list[int | None]
    checkpoint_every: list[int]
    h1_buf: torch.Tensor  # (H + 2, n_all): layer-1 activations, then a row of zeros and a row of ones
    work: dict[int, _Work] = field(default_factory=dict)  # by the number of columns evaluated
    grad_work: dict[int, _GradWork] = field(default_factory=dict)  # by the number of training columns
    scheduled: bool = False  # some net's learning rate follows a schedule


def _sq(s: NetState, attr: str, layer: int) -> torch.Tensor:
    """A state's adam second moment of one layer (zeros where it has none yet: a fresh sgd-shaped state)."""
    got = getattr(s, attr)
    if got:
        return got[layer]  # type: ignore[no-any-return]
    return torch.zeros_like((s.weights if attr == "weight_sq" else s.biases)[layer])


class Bundle:
    """N nets of the same depth, inputs, outputs and activations, trained together on one data set."""

    def __init__(
        self,
        states: list[NetState],
        data: Dataset,
        *,
        precision: Precision = "fp32",
        engine: EngineMode = "auto",
        device: str | torch.device = "cpu",
        routines: Sequence[str] = (),
    ) -> None:
        if not states:
            raise SpecError("a bundle needs at least one net")
        if len({bundle_key(s.job) for s in states}) > 1:
            raise SpecError("nets in one bundle must share inputs, outputs, depth, activations and eval_every")
        if len({s.net_id for s in states}) != len(states):
            raise SpecError("net ids in a bundle must be unique")
        self.data = data
        self.precision = precision
        self.device = torch.device(device)
        self.dtype = torch.float64 if precision == "fp64" else torch.float32
        spec0 = states[0].spec
        self.depth = spec0.depth
        self.acts = spec0.activations
        self.eval_every = states[0].job.config.eval_every
        self.n_inputs = data.n_inputs
        # columns: training, then validation (none without a split), then test exemplars
        self.n_train, self.n_val, self.n_test = data.n_train, data.n_validation, data.n_test
        self.n_all = self.n_train + self.n_val + self.n_test
        self.data_hash = data.content_hash()

        self.center = states[0].job.config.center_inputs
        self.offset: torch.Tensor | None = input_mean(data, self.dtype) if self.center else None
        states = [_recenter(s, self.offset) for s in states]

        engine_ = engine
        if engine == "auto":
            engine_ = choose_engine(data.n_inputs, self.n_train, self.n_val + self.n_test,  # type: ignore[assignment]
                                    self.dtype.itemsize)
        if engine_ == "dual" and not all(self._dual_representable(s) for s in states):
            engine_ = "primal"  # a state resumed from primal training has no exemplar coordinates
        self.adam = states[0].job.config.optimizer == "adam"  # the bundle key keeps a bundle to one optimizer
        if self.adam:
            if precision == "bf16":
                raise SpecError("adam does not train in bf16 (its running pre-activations follow sgd's steps); "
                                "use fp32")
            if engine == "dual":
                raise SpecError("adam's steps leave the span of the training exemplars: the dual engine "
                                "cannot run it (use auto or primal)")
            engine_ = "primal"
        if engine_ == "dual" and any(s.spec.fields for s in states):
            engine_ = "primal"  # a receptive field's weights do not stay in the span of the exemplars
        cfg0 = states[0].job.config
        self.loss = cfg0.loss  # the bundle key keeps a bundle to one loss and one batching
        softmax = [s.spec.activations[-1] == "softmax" for s in states]
        if self.loss == "cross_entropy" and not all(softmax):
            raise SpecError("loss cross_entropy needs softmax outputs (output activation softmax)")
        if self.loss == "sse" and any(softmax):
            raise SpecError("softmax outputs train with loss cross_entropy (sse through a softmax is not supported)")
        if self.loss == "cross_entropy":
            t = torch.cat([t for _, _, t in data.splits()]).double()
            if (t < 0).any() or not torch.allclose(t.sum(1), torch.ones(len(t), dtype=torch.float64), atol=1e-6):
                raise SpecError(f"loss cross_entropy needs targets that are class probabilities (each exemplar's "
                                f"{data.n_outputs} targets >= 0 summing to 1, e.g. one-hot); data set {data.name!r} "
                                "has others")
        self.batch = cfg0.batch
        self.updates = updates_per_epoch(cfg0, self.n_train)
        if self.batch is not None:
            if precision == "bf16":
                raise SpecError("mini-batches train in fp32 (bf16's running pre-activations follow full-batch steps)")
            if len({s.epoch for s in states}) > 1:
                raise SpecError("nets trained in mini-batches share a bundle only at the same epoch (they share "
                                "each epoch's order of exemplars)")
        decay = any(s.job.config.weight_decay for s in states)
        if self.batch is not None or decay:
            if engine == "dual":
                raise SpecError("mini-batches and weight decay train on the primal engine (their steps are not "
                                "those exemplar coordinates follow); use auto or primal")
            engine_ = "primal"
        states = [s if s.job.config.updates_per_epoch == self.updates
                  else replace(s, job=with_config(s.job, updates_per_epoch=self.updates)) for s in states]
        self.engine: str = engine_

        dev, dt = self.device, self.dtype
        x_all = torch.cat([x for _, x, _ in data.splits()]).to(dev, dt)  # (n_all, in)
        if self.offset is not None:  # train on x - mean(x_train); NetStates record the offset
            x_all -= self.offset.to(dev)
        self.x_train = x_all[: self.n_train].contiguous()  # (n_train, in)
        self.targets = torch.cat([t for _, _, t in data.splits()]).t().contiguous().to(dev, dt)  # (out, n_all)
        bf16 = precision == "bf16"
        if self.engine == "dual":
            self.x_all_t = x_all.t().contiguous()  # (in, n_all), to form Z0 at packing time
            # (n_train, n_all): Gram matrix plus the bias's constant input of 1
            self.gram = (self.x_train @ x_all.t()).add_(1.0)
            self.gram_bf16 = self.gram.to(torch.bfloat16) if bf16 else None
        else:
            # the bias is one more weight on a constant input of 1; the width is padded to a
            # multiple of 16 (zero inputs) so the GEMMs see aligned rows
            self.k1 = -(-(self.n_inputs + 1) // 16) * 16
            xa = torch.zeros(self.n_all, self.k1, dtype=dt, device=dev)
            xa[:, : self.n_inputs] = x_all
            xa[:, self.n_inputs] = 1.0
            self.xa_train = xa[: self.n_train].contiguous()  # (n_train, k1)
            self.xa_t = xa.t().contiguous()  # (k1, n_all)
            self.xa_t_bf16 = self.xa_t.to(torch.bfloat16) if bf16 else None
            self.xa_train_bf16 = self.xa_train.to(torch.bfloat16) if bf16 else None
        if self.batch is not None:
            self.targets_train = self.targets[:, : self.n_train].contiguous()
            self.shuffle_seed = cfg0.shuffle_seed
        self._batch_inputs: dict[int, torch.Tensor] = {}  # (nb, k1) buffers of a mini-batch's inputs
        # fitness routines followed as curves on the held-out splits (sse's is the error itself
        # where the loss is sse); others (installed by other packages) are for the caller to run
        self.routines = tuple(r for r in dict.fromkeys(routines)
                              if r in CURVES and not (r == "sse" and self.loss == "sse"))
        splits = [("validation", slice(self.n_train, self.n_train + self.n_val))] if self.n_val else []
        self._splits = [*splits, ("test", slice(self.n_train + self.n_val, self.n_all))]
        self._curve_keys = [curve_key(r, split) for split, _ in self._splits for r in self.routines]
        self._curve_targets = {split: self.targets[:, cols].t().contiguous() for split, cols in self._splits}
        self._curve_targets_np = {split: t.double().cpu().numpy() for split, t in self._curve_targets.items()}
        self._curve_every = {s.net_id: curve_every(s.job.config.fitness_every, self.eval_every, s.job.config.max_epochs)
                             for s in states}
        self._finished: list[NetState] = []
        self._best_is_live = False  # layer 1's best weights are the live ones (until the next step)
        self.zc: torch.Tensor | None = None  # bf16 mode: running fp32 layer-1 pre-activations
        self.nets: list[_Net] = []
        self.lay = self._layout(states)
        self.l1 = self._load_layer1(states)
        self.stacks = [self._load_stack(states, l) for l in range(1, self.depth)]

    # -------------------------------------------------------------------------------------
    # packing: NetStates <-> packed tensors
    # -------------------------------------------------------------------------------------
    def _dual_representable(self, s: NetState) -> bool:
        if s.dual is not None:
            return s.dual.data_hash == self.data_hash
        return s.epoch == 0 and s.best_epoch is None  # fresh: exemplar coordinates start at 0

    def _layout(self, states: list[NetState], nets: list[_Net] | None = None) -> _Layout:
        """Per-net indices, learning rates, momenta and buffers for ``states`` in this order (their
        epochs and best errors those of ``nets``, where given)."""
        dev, dt = self.device, self.dtype
        if nets is None:
            nets = [_Net(s, s.spec.layers, s.epoch, s.best_epoch,
                         s.best_validation_error if self.n_val else s.best_test_error, s.best_test_error,
                         s.best_validation_error) for s in states]
        self.nets = [replace(n, state=s) for n, s in zip(nets, states)]
        n, depth = len(states), self.depth
        sizes = [s.spec.layers for s in states]
        pad = [max(sz[l] for sz in sizes) for l in range(depth + 1)]
        h1 = [sz[1] for sz in sizes]
        h_total = sum(h1)
        offs = [0]
        for h in h1:
            offs.append(offs[-1] + h)
        gather = torch.full((n, pad[1] + 1), h_total, dtype=torch.long)
        for j, h in enumerate(h1):
            gather[j, :h] = torch.arange(offs[j], offs[j] + h)
        gather[:, pad[1]] = h_total + 1
        scatter = torch.cat([torch.arange(j * pad[1], j * pad[1] + h) for j, h in enumerate(h1)])
        cfgs = [s.job.config for s in states]
        mom = [c.momentum for c in cfgs]
        lr1 = [-layer_lr(c, s.spec, 0) for c, s in zip(cfgs, states)]
        fielded = any(s.spec.fields for s in states)
        field_mask_ = None
        if fielded:  # each unit its own step (its fan-in), and its weights outside its field held at 0
            field_mask_ = torch.ones(h_total, self.k1, dtype=dt)
            for j, s in enumerate(states):
                m = mask_of(s.spec, dt)
                if m is not None:
                    field_mask_[offs[j]:offs[j + 1], : m.shape[1]] = m
            field_mask_ = field_mask_.to(dev)
        masks: list[torch.Tensor | None] = []
        for l in range(2, depth + 1):  # output of stacked layer l-1 is layer l of the sizes
            if l < depth and len({sz[l] for sz in sizes}) > 1:
                m = torch.zeros(n, pad[l], 1, dtype=dt)
                for j, sz in enumerate(sizes):
                    m[j, : sz[l]] = 1
                masks.append(m.to(dev))
            else:
                masks.append(None)
        # step sizes carry the sign of descent: V <- m V + neg_lr * grad
        return _Layout(
            pad=pad, h_total=h_total, offs=offs,
            net_rows=[torch.arange(offs[j], offs[j + 1], device=dev) for j in range(n)],
            gather=gather.flatten().to(dev), scatter=scatter.to(dev),
            neg_lr1=(torch.cat([torch.tensor([-x for x in unit_lr(c, s.spec)], dtype=dt).view(-1, 1)
                                for c, s in zip(cfgs, states)]) if fielded
                     else torch.cat([torch.full((h, 1), lr, dtype=dt) for h, lr in zip(h1, lr1)])).to(dev),
            uniform_neg_lr1=lr1[0] if len(set(lr1)) == 1 and not fielded else None,
            mom1=torch.cat([torch.full((h, 1), m, dtype=dt) for h, m in zip(h1, mom)]).to(dev),
            uniform_momentum=mom[0] if len(set(mom)) == 1 else None,
            neg_lr=[torch.tensor([-layer_lr(c, s.spec, l) for c, s in zip(cfgs, states)], dtype=dt)
                    .view(n, 1, 1).to(dev) for l in range(1, depth)],
            mom=torch.tensor(mom, dtype=dt).view(n, 1, 1).to(dev),
            decay1=torch.cat([torch.full((h, 1), c.weight_decay, dtype=dt) for h, c in zip(h1, cfgs)]).to(dev)
            if any(c.weight_decay for c in cfgs) else None,
            decay=torch.tensor([c.weight_decay for c in cfgs], dtype=dt).view(n, 1, 1).to(dev)
            if any(c.weight_decay for c in cfgs) else None,
            masks=masks,
            field_mask=field_mask_,
            max_epochs=[c.max_epochs for c in cfgs],
            patience=[c.patience for c in cfgs],
            checkpoint_every=[c.checkpoint_every for c in cfgs],
            scheduled=any(c.schedule != "constant" for c in cfgs),
            h1_buf=torch.cat([torch.zeros(h_total + 1, self.n_all, dtype=dt),
                              torch.ones(1, self.n_all, dtype=dt)]).to(dev),
        )

    def _rows(self, ts: list[torch.Tensor]) -> torch.Tensor:
        return torch.cat(ts).to(self.device, self.dtype).contiguous()

    def _load_layer1(self, states: list[NetState]) -> _Primal | _Dual:
        dev, dt = self.device, self.dtype
        if self.engine == "dual":
            d = [self._dual_of(s) for s in states]
            return _Dual(
                origin_w=self._rows([x.origin_w for x in d]),
                origin_b=self._rows([x.origin_b.view(-1, 1) for x in d]),
                coeff=self._rows([x.coeff for x in d]),
                coeff_v=self._rows([x.velocity for x in d]),
                best_coeff=self._rows([x.best_coeff for x in d]),
                # Z0 = W1_0 X^T + b1_0, computed net by net so its bits never depend on the bundle
                z0=torch.cat([torch.addmm(x.origin_b.view(-1, 1).to(dev, dt), x.origin_w.to(dev, dt), self.x_all_t)
                              for x in d]),
            )

        def augmented(w: list[torch.Tensor], b: list[torch.Tensor]) -> torch.Tensor:
            out = torch.zeros(self.lay.h_total, self.k1, dtype=dt, device=dev)  # (H, k1): [W | b | 0]
            out[:, : self.n_inputs] = self._rows(w)
            out[:, self.n_inputs] = self._rows(b)
            return out

        return _Primal(
            w=augmented([s.weights[0] for s in states], [s.biases[0] for s in states]),
            v=augmented([s.weight_velocity[0] for s in states], [s.bias_velocity[0] for s in states]),
            best=augmented([s.best_weights[0] for s in states], [s.best_biases[0] for s in states]),
            s=augmented([_sq(s, "weight_sq", 0) for s in states], [_sq(s, "bias_sq", 0) for s in states])
            if self.adam else None,
        )

    def _load_stack(self, states: list[NetState], l: int) -> _Stack:
        n, pad = len(states), self.lay.pad

        def stack(attr: str, bias: bool) -> torch.Tensor:
            out = torch.zeros((n, pad[l + 1], 1 if bias else pad[l]), dtype=self.dtype)
            for j, s in enumerate(states):
                t = _sq(s, attr, l) if attr.endswith("_sq") else getattr(s, attr)[l]
                if bias:
                    out[j, : t.shape[0], 0] = t
                else:
                    out[j, : t.shape[0], : t.shape[1]] = t
            return out.to(self.device)

        return _Stack(stack("weights", False), stack("biases", True), stack("weight_velocity", False),
                      stack("bias_velocity", True), stack("best_weights", False), stack("best_biases", True),
                      stack("weight_sq", False) if self.adam else None, stack("bias_sq", True) if self.adam else None)

    def _compact(self, keep: list[int]) -> None:
        """Drop every net not in ``keep`` (indices in current order). The rest are exact copies."""
        self._settle_best()
        if len(keep) == len(self.nets):
            return
        if not keep:
            self.nets = []
            return
        rows = torch.cat([self.lay.net_rows[j] for j in keep])
        idx = torch.tensor(keep, dtype=torch.long, device=self.device)
        old = self.nets
        self.lay = self._layout([old[j].state for j in keep], [old[j] for j in keep])
        self.l1 = self.l1.select(rows)
        self.stacks = [st.select(idx, self.lay.pad[l + 1], self.lay.pad[l]) for l, st in enumerate(self.stacks, 1)]
        if self.zc is not None:
            self.zc = self.zc.index_select(0, rows)

    def _dual_of(self, s: NetState) -> DualState:
        if s.dual is not None:
            return s.dual
        z = torch.zeros(s.spec.layers[1], self.n_train, dtype=self.dtype)
        return DualState(self.data_hash, s.weights[0].clone(), s.biases[0].clone(), z, z.clone(), z.clone())

    def _extract(self, j: int) -> NetState:
        """The NetState of packed net j, its layer-1 weights formed from the packed tensors."""
        net = self.nets[j]
        s, sz = net.state, net.sizes
        r = slice(self.lay.offs[j], self.lay.offs[j + 1])

        def cpu(t: torch.Tensor) -> torch.Tensor:
            return t.detach().to("cpu").clone()

        dual: DualState | None = None
        if isinstance(self.l1, _Dual):
            d = self.l1
            c, cv, bc, ow, ob = d.coeff[r], d.coeff_v[r], self._l1_best()[r], d.origin_w[r], d.origin_b[r, 0]
            layer1 = (torch.addmm(ow, c, self.x_train), ob + c.sum(1), cv @ self.x_train, cv.sum(1),
                      torch.addmm(ow, bc, self.x_train), ob + bc.sum(1))
            dual = DualState(self.data_hash, cpu(ow), cpu(ob), cpu(c), cpu(cv), cpu(bc))
        else:
            p, n_in, best = self.l1, self.n_inputs, self._l1_best()
            layer1 = (p.w[r, :n_in], p.w[r, n_in], p.v[r, :n_in], p.v[r, n_in], best[r, :n_in], best[r, n_in])
        lists: list[list[torch.Tensor]] = [[cpu(t)] for t in layer1]
        for l, st in enumerate(self.stacks, start=1):
            o, i = sz[l + 1], sz[l]
            for out, t in zip(lists, (st.w[j, :o, :i], st.b[j, :o, 0], st.v[j, :o, :i], st.vb[j, :o, 0],
                                      st.best_w[j, :o, :i], st.best_b[j, :o, 0])):
                out.append(cpu(t))
        weights, biases, wv, bv, bw, bb = lists
        wsq: list[torch.Tensor] = []
        bsq: list[torch.Tensor] = []
        if self.adam:
            assert isinstance(self.l1, _Primal) and self.l1.s is not None
            n_in = self.n_inputs
            wsq, bsq = [cpu(self.l1.s[r, :n_in])], [cpu(self.l1.s[r, n_in])]
            for l, st in enumerate(self.stacks, start=1):
                assert st.s is not None and st.sb is not None
                o, i = sz[l + 1], sz[l]
                wsq.append(cpu(st.s[j, :o, :i]))
                bsq.append(cpu(st.sb[j, :o, 0]))
        running_sum = None  # at a recomputation epoch the weights alone say it all
        if self.zc is not None and s.status is NetStatus.RUNNING and net.epoch % BF16_REFRESH != 0:
            running_sum = Bf16Sum(self.data_hash, cpu(self.zc[r]))
        return NetState(
            job=s.job, epoch=net.epoch, weights=weights, biases=biases, weight_velocity=wv, bias_velocity=bv,
            best_epoch=net.best_epoch, best_test_error=net.best_test, best_weights=bw, best_biases=bb,
            rng_state=s.rng_state, status=s.status, diverged_epoch=s.diverged_epoch,
            train_error=list(s.train_error), test_error=list(s.test_error), dual=dual,
            validation_error=list(s.validation_error), best_validation_error=net.best_validation,
            curves={k: list(v) for k, v in s.curves.items()},
            weight_sq=wsq, bias_sq=bsq,
            input_offset=None if self.offset is None else self.offset.detach().to("cpu").clone(),
            bf16_sum=running_sum,
        )

    def states(self) -> list[NetState]:
        """Current states of every net this bundle has trained (finished ones included)."""
        return self._finished + [self._extract(j) for j in range(len(self.nets))]

    @property
    def running(self) -> int:
        return len(self.nets)

    @property
    def h_total(self) -> int:
        """Layer-1 rows in the bundle now: what one epoch's big GEMMs are sized by."""
        return self.lay.h_total if self.nets else 0

    # -------------------------------------------------------------------------------------
    # one epoch
    # -------------------------------------------------------------------------------------
    def _forward(self, with_test: bool) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor | None,
                                                 torch.Tensor | None]:
        """Activations of every layer for the training (and held-out) exemplars, then the error;
        per-net SSEs on the training, validation (None without a split) and test exemplars."""
        lay = self.lay
        if self.precision == "bf16":
            nb = self.n_all  # the running pre-activations cover every column
            if self.zc is None or self.nets[0].epoch % BF16_REFRESH == 0:
                resuming = self.zc is None and self.nets[0].epoch % BF16_REFRESH != 0
                self.zc = self._exact_z1(nb)
                if resuming:
                    self._restore_sums()
            _ACT_OUT[self.acts[0]](self.zc, lay.h1_buf[: lay.h_total, :nb])
        else:
            nb = self.n_all if with_test else self.n_train
            z1 = self._exact_z1(nb, out=lay.h1_buf[: lay.h_total, :nb])
            _ACT[self.acts[0]](z1)
        acts, loss = self._upper(nb, self.targets[:, :nb], with_loss=True)
        nt, nv = self.n_train, self.n_train + self.n_val
        sse_train = loss(slice(0, nt))
        sse_val = loss(slice(nt, nv)) if with_test and self.n_val else None
        sse_test = loss(slice(nv, nb)) if with_test else None
        return acts, sse_train, sse_val, sse_test

    def _forward_batch(self, idx: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor]:
        """The activations of one mini-batch (training exemplars ``idx``), and its inputs ``(nb, k1)``."""
        nb, lay = len(idx), self.lay
        assert isinstance(self.l1, _Primal)
        xb = self._batch_inputs.get(nb)
        if xb is None:
            xb = self._batch_inputs[nb] = self._empty(nb, self.k1)
        torch.index_select(self.xa_train, 0, idx, out=xb)
        _ACT[self.acts[0]](torch.mm(self.l1.w, xb.t(), out=lay.h1_buf[: lay.h_total, :nb]))
        acts, _ = self._upper(nb, self.targets_train.index_select(1, idx), with_loss=False)
        return acts, xb

    def _upper(self, nb: int, targets: torch.Tensor, with_loss: bool
               ) -> tuple[list[torch.Tensor], Callable[[slice], torch.Tensor]]:
        """Layers 2.. on the layer-1 activations in ``h1_buf[:, :nb]``: every layer's activations, the
        error ``y - t`` last, and (``with_loss``) a function giving each net's loss over some columns."""
        lay = self.lay
        n, ws = len(self.nets), self._work(nb)
        a = ws.a1  # (N, H1max + 1, nb), its last row all ones
        torch.index_select(lay.h1_buf[:, :nb], 0, lay.gather, out=a.view(-1, nb))
        acts = [a]
        for l, (st, act, mask, out) in enumerate(zip(self.stacks, self.acts[1:], lay.masks, ws.outs)):
            if l == 0:  # the bias is one more weight, on the gathered row of ones
                torch.bmm(torch.cat([st.w, st.b], 2), a, out=out)  # (N, width of next layer, nb)
            else:
                torch.baddbmm(st.b, st.w, a, out=out)
            _ACT[act](out)
            if mask is not None:
                out.mul_(mask)
            acts.append(out)
            a = out
        loss: Callable[[slice], torch.Tensor]
        if self.loss == "cross_entropy":  # a holds the logits: log-probabilities, probabilities, then y - t
            logp = torch.log_softmax(a, 1, out=ws.err)
            per_col = torch.einsum("jon,on->jn", logp, targets).neg_() if with_loss else None  # (N, nb)
            torch.exp(logp, out=a)
            err = torch.sub(a, targets, out=ws.err)

            def loss(cols: slice) -> torch.Tensor:
                assert per_col is not None
                return per_col[:, cols].sum(1)
        else:
            err = torch.sub(a, targets, out=ws.err)  # (N, out, nb)
            # each net's squared error over some columns: a dot product per output row
            rows = err.view(-1, 1, nb)

            def loss(cols: slice) -> torch.Tensor:
                r = rows[:, :, cols]
                return torch.bmm(r, r.transpose(1, 2)).view(n, -1).sum(1)
        acts.append(err)
        return acts, loss

    def _work(self, nb: int) -> _Work:
        """This layout's forward buffers for ``nb`` columns, made on first use."""
        ws = self.lay.work.get(nb)
        if ws is None:
            n, pad, empty = len(self.nets), self.lay.pad, self._empty
            ws = _Work(a1=empty(n, pad[1] + 1, nb), outs=[empty(n, pad[l + 1], nb) for l in range(1, self.depth)],
                       err=empty(n, pad[-1], nb))
            self.lay.work[nb] = ws
        return ws

    def _grad_work(self, nt: int) -> _GradWork:
        """This layout's backward buffers for ``nt`` training columns, made on first use."""
        gw = self.lay.grad_work.get(nt)
        if gw is None:
            n, pad, empty = len(self.nets), self.lay.pad, self._empty
            gw = _GradWork(delta_out=empty(n, pad[-1], nt), back=[empty(n, pad[l], nt) for l in range(1, self.depth)],
                           d1=empty(self.lay.h_total, nt))
            self.lay.grad_work[nt] = gw
        return gw

    def _empty(self, *shape: int) -> torch.Tensor:
        return torch.empty(shape, dtype=self.dtype, device=self.device)

    def _restore_sums(self) -> None:
        """bf16 resume: each net paused between recomputations continues from its running sum."""
        assert self.zc is not None
        for j, net in enumerate(self.nets):
            b = net.state.bf16_sum
            rows = self.lay.net_rows[j]
            if b is not None and b.data_hash == self.data_hash and b.z.shape == (len(rows), self.n_all):
                self.zc[rows] = b.z.to(self.device, self.zc.dtype)

    def _exact_z1(self, nb: int, out: torch.Tensor | None = None) -> torch.Tensor:
        """Layer-1 pre-activations of the first ``nb`` exemplars, in the training dtype."""
        if isinstance(self.l1, _Dual):
            return torch.addmm(self.l1.z0[:, :nb], self.l1.coeff, self.gram[:, :nb], out=out)
        return torch.mm(self.l1.w, self.xa_t[:, :nb], out=out)

    def _gradients(self, acts: list[torch.Tensor], nt: int | None = None
                   ) -> tuple[torch.Tensor, list[tuple[torch.Tensor, torch.Tensor]], torch.Tensor]:
        """Gradients of the loss (SSE/2, or the cross-entropy) on the first ``nt`` columns of ``acts``
        (training exemplars: the whole set, the default, or one mini-batch).

        Returns the layer-1 delta ``dE/dZ1`` as concatenated rows ``(H, nt)``, ``(dW, db)`` of
        each stacked layer, and a per-net flag that every gradient is finite.
        """
        nt = self.n_train if nt is None else nt
        gw, pad = self._grad_work(nt), self.lay.pad
        outs, err = acts[:-1], acts[-1][:, :, :nt]
        delta = _act_grad(err, outs[-1][:, :, :nt], self.acts[-1], gw.delta_out)  # (N, out, nt)
        grads: list[tuple[torch.Tensor, torch.Tensor]] = []
        check = delta.sum((1, 2))
        for l in range(self.depth - 1, 0, -1):
            below = outs[l - 1][:, :, :nt]  # (N, width of layer l, nt); for l = 1 with the row of ones
            g = torch.bmm(delta, below.transpose(1, 2))
            if l == 1:  # the bias gradient is the column of the row of ones
                grads.insert(0, (g[:, :, : pad[1]], g[:, :, pad[1] :]))
                below = below[:, : pad[1]]
                check = check + g.sum((1, 2))
            else:
                gb = delta.sum(2, keepdim=True)
                grads.insert(0, (g, gb))
                check = check + g.sum((1, 2)) + gb.sum((1, 2))
            back = torch.bmm(self.stacks[l - 1].w.transpose(1, 2), delta, out=gw.back[l - 1])
            delta = _act_grad(back, below, self.acts[l - 1], back)
        # a NaN or Inf anywhere in a net's gradient shows in its sums (padded entries are exactly 0)
        check = check + delta.sum((1, 2))
        d1 = torch.index_select(delta.view(-1, nt), 0, self.lay.scatter, out=gw.d1)  # concatenated rows
        return d1, grads, torch.isfinite(check)

    def _factors(self) -> tuple[float | torch.Tensor, float | torch.Tensor]:
        """This epoch's schedule multiplier of every step, for layer-1 rows ``(H, 1)`` and for nets
        ``(N, 1, 1)``: one plain number when the nets share it (1.0 without a schedule)."""
        if not self.lay.scheduled:
            return 1.0, 1.0
        fs = [lr_factor(net.state.job.config, net.epoch) for net in self.nets]
        if len(set(fs)) == 1:
            return fs[0], fs[0]
        f = torch.tensor(fs, dtype=torch.float64)
        rows = torch.repeat_interleave(f, torch.tensor([net.sizes[1] for net in self.nets])).view(-1, 1)
        return rows.to(self.device, self.dtype), f.view(-1, 1, 1).to(self.device, self.dtype)

    def _apply(self, d1: torch.Tensor, grads: list[tuple[torch.Tensor, torch.Tensor]], x: torch.Tensor,
               update: int = 0, factors: tuple[float | torch.Tensor, float | torch.Tensor] | None = None) -> None:
        """One momentum step (or adam step) on every packed net, from the gradients of the training
        exemplars ``x`` ``(nt, k1)`` (primal; the exemplar-coordinate engine needs none); ``update``
        counts this epoch's mini-batches, ``factors`` are this epoch's :meth:`_factors` (made here
        when not given)."""
        f1, fn = factors if factors is not None else self._factors()
        if self.adam:
            self._apply_adam(d1, grads, x, update, f1, fn)
            return
        lay = self.lay
        lr: float | None = lay.uniform_neg_lr1  # folded into the step below when every net shares it
        if lr is not None and isinstance(f1, float):
            lr *= f1
        else:
            d1.mul_(lay.neg_lr1)  # now -lr * dE/dZ1, row by row
            lr = 1.0
            if isinstance(f1, float):
                lr = f1
            else:
                d1.mul_(f1)
        m = lay.uniform_momentum
        if isinstance(self.l1, _Dual):
            # in exemplar coordinates the step of W1 is (step of C) @ X_train
            d = self.l1
            (d.coeff_v.mul_(m) if m is not None else d.coeff_v.mul_(lay.mom1)).add_(d1, alpha=lr)
            d.coeff, d.best_coeff = self._step(d.coeff, d.coeff_v, d.best_coeff)
            if self.zc is not None and self.gram_bf16 is not None:  # bf16: move the running sum by this step
                self.zc.add_(d.coeff_v.to(torch.bfloat16) @ self.gram_bf16)
        else:
            p = self.l1  # the bias column rides along: its gradient is d1 @ 1
            if self.xa_train_bf16 is None:
                if m is not None:
                    p.v.addmm_(d1, x, beta=m, alpha=lr)
                else:
                    p.v.mul_(lay.mom1).addmm_(d1, x, alpha=lr)
            else:
                step = d1.to(torch.bfloat16) @ self.xa_train_bf16
                (p.v.mul_(m) if m is not None else p.v.mul_(lay.mom1)).add_(step, alpha=lr)
            if lay.decay1 is not None:  # V -= lr * decay * W, on the weights (not the bias column)
                n_in = self.n_inputs
                p.v[:, :n_in].addcmul_(p.w[:, :n_in], lay.neg_lr1 * lay.decay1 * f1)
            if lay.field_mask is not None:  # no step outside a receptive field: those weights stay 0
                p.v.mul_(lay.field_mask)
            p.w, p.best = self._step(p.w, p.v, p.best)
            if self.zc is not None and self.xa_t_bf16 is not None:
                self.zc.add_(p.v.to(torch.bfloat16) @ self.xa_t_bf16)
        for st, (gw, gb), neg_lr in zip(self.stacks, grads, lay.neg_lr):
            rate = neg_lr if isinstance(fn, float) and fn == 1.0 else neg_lr * fn
            st.v.mul_(lay.mom).addcmul_(gw, rate)
            if lay.decay is not None:
                st.v.addcmul_(st.w, rate * lay.decay)
            st.w.add_(st.v)
            st.vb.mul_(lay.mom).addcmul_(gb, rate)
            st.b.add_(st.vb)

    def _apply_adam(self, d1: torch.Tensor, grads: list[tuple[torch.Tensor, torch.Tensor]], x: torch.Tensor,
                    update: int, f1: float | torch.Tensor, fn: float | torch.Tensor) -> None:
        """One step of torch.optim.Adam (no amsgrad; its L2 ``weight_decay``, on weights only) on every
        packed net, as it writes it: ``g += decay w``, ``m = b1 m + (1 - b1) g``, ``v = b2 v + (1 - b2)
        g^2``, ``w -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)``, with ``t`` each net's
        own step count (``epoch * updates_per_epoch + update + 1``) and ``lr`` scaled by the schedule
        (``f1``, ``fn``)."""
        lay, cfg = self.lay, self.nets[0].state.job.config
        b1, b2, eps = cfg.beta1, cfg.beta2, cfg.eps
        dev, dt = self.device, self.dtype
        steps = [net.epoch * self.updates + update + 1 for net in self.nets]
        rows_bc1: torch.Tensor | float
        rows_rbc2: torch.Tensor | float
        net_bc1: torch.Tensor | float
        net_rbc2: torch.Tensor | float
        if len(set(steps)) == 1:  # the usual case: every net at the same step, plain numbers
            rows_bc1 = net_bc1 = 1.0 - b1 ** steps[0]
            rows_rbc2 = net_rbc2 = math.sqrt(1.0 - b2 ** steps[0])
        else:  # nets resumed from different epochs: each its own bias corrections
            bc1 = torch.tensor([1.0 - b1 ** t for t in steps], dtype=torch.float64)
            rbc2 = torch.tensor([math.sqrt(1.0 - b2 ** t) for t in steps], dtype=torch.float64)
            h1 = torch.tensor([net.sizes[1] for net in self.nets])
            rows_bc1 = torch.repeat_interleave(bc1, h1).view(-1, 1).to(dev, dt)
            rows_rbc2 = torch.repeat_interleave(rbc2, h1).view(-1, 1).to(dev, dt)
            net_bc1, net_rbc2 = bc1.view(-1, 1, 1).to(dev, dt), rbc2.view(-1, 1, 1).to(dev, dt)
        p = self.l1
        assert isinstance(p, _Primal) and p.s is not None
        ws = self._adam_work(p.w)
        g = torch.mm(d1, x, out=ws[0])  # dE/dW1 with the bias column, (H, k1)
        if lay.decay1 is not None:  # L2 on the weights, not the bias column
            g[:, : self.n_inputs].addcmul_(p.w[:, : self.n_inputs], lay.decay1)
        if lay.field_mask is not None:  # no gradient outside a receptive field: those weights stay 0
            g.mul_(lay.field_mask)
        p.v.mul_(b1).add_(g, alpha=1.0 - b1)
        p.s.mul_(b2).addcmul_(g, g, value=1.0 - b2)
        denom = torch.sqrt(p.s, out=ws[1]).div_(rows_rbc2).add_(eps)
        step = torch.div(p.v, denom, out=ws[0]).mul_(lay.neg_lr1).div_(rows_bc1)  # neg_lr1 is -lr per row
        if not (isinstance(f1, float) and f1 == 1.0):
            step.mul_(f1)
        p.w, p.best = self._step(p.w, step, p.best)
        for st, (gw, gb), neg_lr in zip(self.stacks, grads, lay.neg_lr):
            assert st.s is not None and st.sb is not None
            rate = neg_lr if isinstance(fn, float) and fn == 1.0 else neg_lr * fn
            if lay.decay is not None:
                gw = gw + lay.decay * st.w
            for w, m, v, gr in ((st.w, st.v, st.s, gw), (st.b, st.vb, st.sb, gb)):
                m.mul_(b1).add_(gr, alpha=1.0 - b1)
                v.mul_(b2).addcmul_(gr, gr, value=1.0 - b2)
                w.add_((m / v.sqrt().div_(net_rbc2).add_(eps)).mul_(rate).div_(net_bc1))

    def _curves(self, acts: list[torch.Tensor], points: list[bool]) -> dict[str, list[float]]:
        """Each followed routine on each held-out split, per net (NaN for a net with no curve point
        now, or outputs that are not finite), from this epoch's outputs ``acts[-2]`` (probabilities
        for softmax outputs). sse and classification_error run on the tensors where they are; the
        others on float64 numpy copies of the nets that have a point."""
        y = acts[-2]  # (N, outputs, n_all)
        rows = torch.tensor([j for j, p in enumerate(points) if p], device=self.device)
        out: dict[str, list[float]] = {}
        for split, cols in self._splits:
            ys = y.index_select(0, rows)[:, :, cols].transpose(1, 2)  # (nets with a point, exemplars, outputs)
            finite = torch.isfinite(ys).all(2).all(1).tolist()
            copy = None
            for r in self.routines:
                if r in ON_TENSORS:
                    values = CURVES[r](ys, self._curve_targets[split]).tolist()
                else:
                    if copy is None:
                        copy = ys.double().cpu().numpy()
                    ok = [i for i, f in enumerate(finite) if f]
                    got = CURVES[r](copy[ok], self._curve_targets_np[split]).tolist() if ok else []
                    values = [math.nan] * len(finite)
                    for i, v in zip(ok, got):
                        values[i] = v
                full = [math.nan] * len(points)
                for j, v, f in zip(rows.tolist(), values, finite):
                    full[j] = float(v) if f else math.nan
                out[curve_key(r, split)] = full
        return out

    def _batch_steps(self) -> None:
        """One epoch of mini-batches: the training exemplars in this epoch's order, a step per batch.

        A net whose step goes non-finite is found diverged at the next epoch's evaluation (its
        training error is then not finite)."""
        assert self.batch is not None
        order = batch_order(self.shuffle_seed, self.nets[0].epoch, self.n_train).to(self.device)
        factors = self._factors()  # the epoch's, for every batch of it
        for i in range(self.updates):
            idx = order[i * self.batch:(i + 1) * self.batch]
            acts, xb = self._forward_batch(idx)
            d1, grads, _ = self._gradients(acts, len(idx))
            self._apply(d1, grads, xb, i, factors)

    def _adam_work(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Two layer-1-sized buffers for adam's step, made once per layout."""
        ws = self.__dict__.get("_adam_ws")
        if ws is None or ws[0].shape != like.shape:
            ws = (torch.empty_like(like), torch.empty_like(like))
            self.__dict__["_adam_ws"] = ws
        return ws

    def _step(self, live: torch.Tensor, v: torch.Tensor, best: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(live + v, best) for layer 1. When every net has just improved, the best weights *are*
        the live ones: the step is written into the old best's memory and the two swap, which
        saves copying layer 1 (the bundle's largest tensor) on every improving epoch."""
        if not self._best_is_live:
            return live.add_(v), best
        self._best_is_live = False
        return torch.add(live, v, out=best), live

    def _l1_pair(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Layer 1's (live, best-so-far) weights (coefficients in exemplar coordinates)."""
        return (self.l1.coeff, self.l1.best_coeff) if isinstance(self.l1, _Dual) else (self.l1.w, self.l1.best)

    def _l1_best(self) -> torch.Tensor:
        """Layer 1's best-so-far weights, wherever they are now."""
        live, best = self._l1_pair()
        return live if self._best_is_live else best

    def _settle_best(self) -> None:
        """Make layer 1's best-so-far tensor its own copy again (before repacking)."""
        if self._best_is_live:
            self._best_is_live = False
            live, best = self._l1_pair()
            best.copy_(live)

    def _best_pairs(self) -> list[tuple[torch.Tensor, torch.Tensor, bool]]:
        """(live tensor, best-so-far copy, indexed by layer-1 rows?) for everything the best weights need."""
        pairs = [(*self._l1_pair(), True)]
        for st in self.stacks:
            pairs += [(st.w, st.best_w, False), (st.b, st.best_b, False)]
        return pairs

    def _save_best(self, improved: list[int]) -> None:
        if not improved:
            return
        if len(improved) == len(self.nets):  # common early in training: layer 1 by a swap, the rest copied
            self._best_is_live = True
            for live, best, _ in self._best_pairs()[1:]:
                best.copy_(live)
            return
        self._settle_best()
        rows = torch.cat([self.lay.net_rows[j] for j in improved])
        idx = torch.tensor(improved, dtype=torch.long, device=self.device)
        for live, best, by_rows in self._best_pairs():
            sel = rows if by_rows else idx
            best.index_copy_(0, sel, live.index_select(0, sel))

    def _due(self, net: _Net, j: int) -> bool:
        e = net.epoch
        return e % self.eval_every == 0 or e >= self.lay.max_epochs[j]

    def _end(self, j: int, status: NetStatus, ended: list[tuple[str, NetStatus]], gone: set[int]) -> None:
        net = self.nets[j]
        net.state.status = status
        if status is NetStatus.DIVERGED:
            net.state.diverged_epoch = net.epoch
        self._finished.append(self._extract(j))
        ended.append((net.state.net_id, status))
        gone.add(j)

    def run(self, on_epoch: OnEpoch | None = None, on_checkpoint: OnCheckpoint | None = None) -> list[NetState]:
        """Train until every net has ended (or a ``pause`` directive); return all states."""
        for _ in self.epochs(on_epoch, on_checkpoint):
            pass
        return self.states()

    def epochs(self, on_epoch: OnEpoch | None = None, on_checkpoint: OnCheckpoint | None = None) -> Iterator[EpochReport]:
        """Run epoch after epoch, yielding each epoch's report."""
        while self.nets:
            report, directive = self._epoch(on_epoch, on_checkpoint)
            yield report
            if directive is not None and directive.pause:
                return

    def _epoch(self, on_epoch: OnEpoch | None, on_checkpoint: OnCheckpoint | None) -> tuple[EpochReport, Directive | None]:
        """Evaluate every net at its current weights, end those that are done, step the rest.

        Invariant between epochs: a running net at ``epoch`` e has history for epochs 0..e-1 and
        weights w_e not yet evaluated, which is what checkpoints capture.
        """
        due = [self._due(net, j) for j, net in enumerate(self.nets)]
        epochs = tuple(net.epoch for net in self.nets)
        acts, sse_train, sse_val, sse_test = self._forward(with_test=any(due))
        tr = sse_train.tolist()
        te = sse_test.tolist() if sse_test is not None else [math.nan] * len(tr)
        te = [v if d else math.nan for v, d in zip(te, due)]
        va = sse_val.tolist() if sse_val is not None else [math.nan] * len(tr)
        va = [v if d else math.nan for v, d in zip(va, due)]
        split = self.n_val > 0
        sel = va if split else te  # what picks the best epoch
        points = [d and (net.epoch % self._curve_every[net.state.net_id] == 0 or net.epoch >= self.lay.max_epochs[j])
                  for j, (d, net) in enumerate(zip(due, self.nets))] if self.routines else []
        curves = self._curves(acts, points) if any(points) else {}
        ended: list[tuple[str, NetStatus]] = []
        gone: set[int] = set()
        improved: list[int] = []
        for j, net in enumerate(self.nets):
            if not math.isfinite(tr[j]) or (due[j] and not (math.isfinite(te[j]) and math.isfinite(sel[j]))):
                self._end(j, NetStatus.DIVERGED, ended, gone)
                continue
            history = net.state.curves
            for key in dict.fromkeys([*self._curve_keys, *history]):  # a new routine's curve starts NaN
                history.setdefault(key, [math.nan] * len(net.state.train_error)).append(
                    curves[key][j] if key in curves else math.nan)
            net.state.train_error.append(tr[j])
            net.state.test_error.append(te[j])
            if split:
                net.state.validation_error.append(va[j])
            if due[j] and sel[j] < net.best_error:
                net.best_error, net.best_epoch, net.best_test = sel[j], net.epoch, te[j]
                if split:
                    net.best_validation = va[j]
                improved.append(j)
        self._save_best(improved)
        for j, net in enumerate(self.nets):
            if j in gone:
                continue
            pat = self.lay.patience[j]
            if net.epoch >= self.lay.max_epochs[j]:
                self._end(j, NetStatus.FINISHED, ended, gone)
            elif pat is not None and due[j] and net.best_epoch is not None and net.epoch - net.best_epoch >= pat:
                self._end(j, NetStatus.STOPPED, ended, gone)
        grads = None
        if len(gone) < len(self.nets) and self.batch is None:
            grads = self._gradients(acts, self.n_train)
            for j, ok in enumerate(grads[2].tolist()):
                if not ok and j not in gone:
                    self._end(j, NetStatus.DIVERGED, ended, gone)
        report = EpochReport(
            epoch=max(epochs),
            net_ids=tuple(n.state.net_id for n in self.nets),
            train_error=tuple(tr),
            test_error=tuple(te) if any(due) else None,
            ended=tuple(ended),
            epochs=epochs,
            best_test_error=tuple(net.best_test for net in self.nets),
            validation_error=tuple(va) if split and any(due) else None,
            best_validation_error=tuple(net.best_validation for net in self.nets) if split else (),
            curves={k: tuple(v) for k, v in curves.items()},
        )
        directive = on_epoch(report) if on_epoch is not None else None
        if directive is not None and (directive.stop or directive.prune):
            for j, net in enumerate(self.nets):
                if j not in gone and net.state.net_id in directive.stop:
                    self._end(j, NetStatus.KILLED, [], gone)
                elif j not in gone and net.state.net_id in directive.prune:
                    self._end(j, NetStatus.PRUNED, [], gone)
        if len(gone) < len(self.nets) and (grads is not None or self.batch is not None):
            if grads is not None:
                self._apply(grads[0], grads[1], self.xa_train if self.engine == "primal" else self.x_train)
            else:
                self._batch_steps()
            for j, net in enumerate(self.nets):
                if j not in gone:
                    net.epoch += 1
        self._compact([j for j in range(len(self.nets)) if j not in gone])
        if on_checkpoint is not None:
            # (not at max_epochs: the net ends at its next evaluation, and its result holds that state)
            snap = [j for j, net in enumerate(self.nets) if self.lay.checkpoint_every[j]
                    and net.epoch % self.lay.checkpoint_every[j] == 0 and net.epoch < self.lay.max_epochs[j]]
            if snap:  # the due nets, and the final states of those that ended, so nothing is lost
                on_checkpoint([self._extract(j) for j in snap] + list(self._finished))
        return report, directive
