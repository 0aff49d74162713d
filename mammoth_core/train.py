"""Batch training as the thesis does it, for one net or a whole bundle of nets on the same data.

Semantics (thesis section 3.3.3, "Completing Training"):

* **Batch epochs.** Each epoch presents the whole training set, accumulates the error gradient
  over all exemplars and adjusts every weight once. Plain gradient descent with a fixed learning
  rate and momentum: ``V <- momentum * V - lr_l * dE/dW``, ``W <- W + V``, where ``lr_l`` is layer
  ``l``'s step size (:func:`~mammoth_core.state.layer_lr`).
* **Error.** The error of a set is the *summed squared output error*
  ``SSE = sum_exemplars sum_outputs (y - t)^2``. The gradient step descends ``SSE / 2``.
  With ``loss="cross_entropy"`` (softmax outputs, targets each exemplar's class probabilities) it is
  the summed cross-entropy ``-sum_exemplars sum_outputs t log y`` in nats, descended as it is.
* **Beyond the thesis (opt in; each fused, each checked against autograd and torch.optim in
  float64 by the tests).** ``optimizer="adam"``; ``batch=N``: mini-batches of N training exemplars
  in an order drawn every epoch from ``(shuffle_seed, epoch)`` (:func:`~mammoth_core.state.batch_order`),
  a step per batch, the error still summed over each batch (not averaged), and one epoch counting
  ``updates_per_epoch`` weight adjustments per weight; ``weight_decay``: torch.optim's L2 term on the
  weights, not the biases; ``schedule``: the learning rate of epoch ``e``'s steps times
  :func:`~mammoth_core.state.lr_factor` (``cosine`` to 0 at ``max_epochs``, or ``step``). The
  errors of epoch ``e`` are still those of the weights after ``e`` epochs, on the whole of each set.

The types training works on and returns (:class:`~mammoth_core.state.TrainConfig`,
:class:`~mammoth_core.state.NetJob`, :class:`~mammoth_core.state.NetState`, ...) live in
:mod:`mammoth_core.state`, with the conventions they carry: the learning-rate scaling, centred
inputs, epoch numbering and stopping. Import them from there; this module is for callers of
:func:`train`.

:func:`train` is the entry point: it groups compatible nets into fused bundles
(:mod:`mammoth_core.bundle`) and reports every epoch through ``on_epoch``. ``mammoth_core`` knows
nothing of processes; the worker's Trainer turns these callbacks into messages.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

import mammoth_core._numerics  # noqa: F401  (denormals flushed before torch starts its threads)
from mammoth_core.bundle import Bundle
from mammoth_core.data.dataset import Dataset
from mammoth_core.engines import choose_engine, net_bytes, shared_bytes
from mammoth_core.exceptions import SpecError
from mammoth_core.spec import MLPSpec
from mammoth_core.state import (EngineMode, NetJob, NetState, NetStatus, OnCheckpoint, OnEpoch, Precision, bundle_key,
                                init_state)

__all__ = ["train", "bundle_size"]


def train(
    nets: Sequence[NetJob | NetState],
    data: Dataset,
    *,
    on_epoch: OnEpoch | None = None,
    on_checkpoint: OnCheckpoint | None = None,
    precision: Precision = "fp32",
    engine: EngineMode = "auto",
    device: str | torch.device = "cpu",
    max_bundle: int | None = None,
    routines: Sequence[str] = (),
    memory: int | None = None,
) -> list[NetState]:
    """Train nets (fresh jobs or resumed states) on one data set; return their final states.

    Compatible nets (same inputs, outputs, depth, activations, eval interval, optimizer kind, loss
    and mini-batching; mini-batch nets also at the same epoch) train together in fused bundles; each follows the trajectory it would follow alone. Returned states are in
    the order given. ``routines``: fitness routines (:data:`mammoth_core.fitness.CURVES`) to follow as
    curves on the held-out splits, at the evaluated epochs of each net's ``fitness_every`` (:func:`mammoth_core.fitness.curve_every`; :attr:`NetState.curves`).

    ``max_bundle`` and ``memory`` (bytes the device may give a bundle: :func:`bundle_size`) cap a
    bundle; a group larger than that trains as several bundles, one after another. A bundle
    that pauses (``on_epoch``'s directive) ends the call: the nets not yet trained are returned as
    they came, still running, and a later call goes on with all of them.
    """
    dtype = torch.float64 if precision == "fp64" else torch.float32
    states = [n if isinstance(n, NetState) else init_state(n, dtype) for n in nets]
    for s in states:
        _check_fits(s.spec, data)
    groups: dict[tuple[object, ...], list[NetState]] = {}
    for s in states:
        if not s.status.is_finished():
            # mini-batch nets share each epoch's order of exemplars: a bundle of them is at one epoch
            groups.setdefault((*bundle_key(s.job), s.epoch if s.job.config.batch is not None else None), []).append(s)
    done: dict[str, NetState] = {s.net_id: s for s in states if s.status.is_finished()}
    paused = False
    for group in groups.values():
        size = min(max_bundle or len(group), bundle_size(group, data, precision, engine, memory))
        for i in range(0, len(group), size):
            chunk = group[i : i + size]
            if paused:  # an earlier bundle paused: these wait for the next call, as they are
                done.update((s.net_id, s) for s in chunk)
                continue
            bundle = Bundle(chunk, data, precision=precision, engine=engine, device=device, routines=routines)
            for s in bundle.run(on_epoch=on_epoch, on_checkpoint=on_checkpoint):
                done[s.net_id] = s
                paused |= s.status is NetStatus.RUNNING
    return [done[s.net_id] for s in states]


def bundle_size(group: Sequence[NetState], data: Dataset, precision: Precision = "fp32",
                engine: EngineMode = "auto", memory: int | None = None) -> int:
    """How many of ``group`` (nets that may share a bundle) fit one bundle in ``memory`` bytes, by
    :func:`mammoth_core.engines.net_bytes` (their widest net's) and
    :func:`~mammoth_core.engines.shared_bytes`; at least one (a net that does not fit is tried
    alone), all of them when ``memory`` is None."""
    if memory is None or not group:
        return max(1, len(group))
    itemsize = 8 if precision == "fp64" else 4
    n_train, n_all = data.n_train, data.n_train + data.n_validation + data.n_test
    eng = choose_engine(data.n_inputs, n_train, n_all - n_train, itemsize) if engine == "auto" else engine
    per_net = max(net_bytes(sum(s.spec.layers[1:]), s.spec.parameters, n_all, eng, itemsize) for s in group)
    room = memory - shared_bytes(data.n_inputs, data.n_outputs, n_train, n_all, eng, itemsize)
    return max(1, min(len(group), room // per_net))


def _check_fits(spec: MLPSpec, data: Dataset) -> None:
    if spec.inputs != data.n_inputs or spec.outputs != data.n_outputs:
        raise SpecError(
            f"net {spec} takes {spec.inputs} inputs and gives {spec.outputs} outputs, but data set "
            f"{data.name!r} has {data.n_inputs} input and {data.n_outputs} target columns"
        )
