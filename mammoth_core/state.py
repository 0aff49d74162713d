"""The types of training, and the pure functions of them that every engine shares.

* :class:`TrainConfig` — how one net trains; :class:`NetJob` — one net to train (id, architecture,
  seed, config); :class:`NetStatus` — whether it is still running, and if not why it ended.
* :class:`NetState` — everything about one net in training, enough to resume it exactly anywhere;
  :class:`DualState` — its first layer in exemplar coordinates, :class:`Bf16Sum` — bf16 mode's running
  pre-activations (see :mod:`mammoth_core.bundle`).
* :class:`EpochReport` — what one bundle epoch measured; :class:`Directive` — what a caller may ask
  between epochs; ``OnEpoch`` / ``OnCheckpoint`` — the callbacks that carry them.
* :func:`init_state` (a net's initial weights), :func:`layer_lr` (a layer's step size),
  :func:`input_mean` (the input offset), :func:`bundle_key` (which nets may share a bundle).

This module imports neither :mod:`mammoth_core.train` nor :mod:`mammoth_core.bundle`: both import
it, and so does whoever only needs the types (checkpoints, the store, the coordinator).

Conventions these types carry (thesis section 3.3.3, "Completing Training"; the training itself is
described in :mod:`mammoth_core.train`):

* **Learning-rate convention.** The thesis's defaults are a learning rate of 0.002 and momentum
  0.5 on the raw summed gradient. Taken literally that saturates sigmoid hidden units of a
  1924-input net fed with [0, 1] images: every exemplar's gradient adds coherently through 1924
  same-signed inputs. ANGEL keeps the summed (not averaged) error and the thesis's defaults, but
  scales each layer's step by ``1 / sqrt(fan_in)`` of that layer (``lr_scale="sqrt_fan_in"``, as
  LeCun et al. recommend in "Efficient BackProp"): layer ``l`` of a net uses
  ``lr_l = learning_rate / sqrt(fan_in_l)`` (:func:`layer_lr`). With that, 0.002 learns
  thesis-sized nets (1924-7-11, 1024-7-11, 12-10-11 Task Nets) without saturating.
  ``lr_scale="none"`` gives the thesis's raw rule. Because the error is summed, the effective
  step grows with the training-set size, as it did in the thesis.
* **Centred inputs.** Sensor images in [0, 1] share a large common component (the ground, the
  sky): every exemplar's gradient pushes the first layer the same way and batch gradient descent
  sits at the constant answer for thousands of epochs (measured on the simulator's 1924-input
  data). So by default (``center_inputs=True``) a net trains on its inputs minus their
  training-set mean ``mu`` (LeCun et al. again; :func:`input_mean`), i.e. its first layer computes
  ``W (x - mu) + b``. The state keeps those training coordinates and ``input_offset = mu``;
  :meth:`NetState.model` / :meth:`NetState.best_model` fold the offset into the biases
  (``W x + (b - W mu)``), so a trained net runs on raw inputs like any other.
* **Epoch numbering.** Epoch ``e`` means the weights after ``e`` updates; epoch 0 is the initial
  weights. ``train_error[e]`` and ``test_error[e]`` are both measured on those same weights. The
  test set is evaluated at epoch 0, every ``eval_every`` epochs, and at the last epoch.
* **Selection.** A data set with a validation split (:attr:`Dataset.has_validation
  <mammoth_core.data.dataset.Dataset.has_validation>`) is evaluated on it whenever the test set is
  evaluated, and the *validation* error selects: the best epoch, the best weights and patience
  follow it, and ``best_test_error`` is the test error *at that epoch*, an honest estimate of the
  selected weights. Without one the test error selects, as in the thesis: ``best_test_error`` is
  then the lowest test error, an optimistic figure. Training itself uses the training set alone,
  so a validation split changes no weight: the curves of a net on the remaining training
  exemplars are the same whether or not its data carries one.
* **Stopping.** A net stops at ``max_epochs`` (``finished``), when its selection error has not
  improved for ``patience`` epochs (``stopped``), or when its error or gradient stops being finite
  (``diverged``, with the epoch). It keeps the weights of its best selection error, saved at the
  epoch of that error ("the weights saved just after the error reached its lower bound").
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import torch

import mammoth_core._numerics  # noqa: F401  (denormals flushed before torch starts its threads)
from mammoth_core.data.dataset import Dataset
from mammoth_core.fitness import at_best
from mammoth_core.job import (EngineMode, LrScale, NetJob, NetStatus, OfJob, Precision, TrainConfig, adjustments,
                              bundle_key, lr_factor)
from mammoth_core.spec import MLPSpec

__all__ = [
    "TrainConfig",
    "unit_lr",
    "field_mask",
    "NetJob",
    "NetStatus",
    "NetState",
    "Bf16Sum",
    "DualState",
    "EpochReport",
    "Directive",
    "OnEpoch",
    "OnCheckpoint",
    "Precision",
    "EngineMode",
    "LrScale",
    "init_state",
    "layer_lr",
    "input_mean",
    "bundle_key",
    "with_config",
    "batch_order",
    "updates_per_epoch",
    "lr_factor",
]

@dataclass
class DualState:
    """First-layer state in *exemplar coordinates* (see :mod:`mammoth_core.bundle`).

    ``W1 = origin_w + coeff @ X_train`` and ``b1 = origin_b + coeff.sum(1)``; the momentum buffer
    likewise is ``velocity @ X_train``. Only meaningful on the data set with ``data_hash``. Kept in
    checkpoints so a resumed dual-mode net continues bit for bit.
    """

    data_hash: str
    origin_w: torch.Tensor  # (hidden, inputs)
    origin_b: torch.Tensor  # (hidden,)
    coeff: torch.Tensor  # (hidden, n_train)
    velocity: torch.Tensor  # (hidden, n_train)
    best_coeff: torch.Tensor  # (hidden, n_train) at the best epoch


@dataclass
class Bf16Sum:
    """bf16 mode's running fp32 layer-1 pre-activations (see :mod:`mammoth_core.bundle`).

    ``z`` is ``(hidden, n_all)``: ``W1 x + b1`` for the training then the test exemplars, as the
    running sum holds it between two exact recomputations. It differs from the exact value by the
    bf16 rounding of the steps since the last one, so a net resumed from the weights alone would
    take another path; kept in checkpoints so a resumed bf16 net continues bit for bit. Only
    meaningful on the data set with ``data_hash``.
    """

    data_hash: str
    z: torch.Tensor  # (hidden, n_train + n_test)


@dataclass
class NetState(OfJob):
    """Everything about one net in training: enough to resume it exactly, anywhere.

    ``weights[l]`` is ``(out, in)`` for layer ``l``; ``biases[l]`` is ``(out,)``. Velocities are the
    momentum buffers. ``history`` holds one row per epoch trained so far: ``train_error[e]`` and
    ``test_error[e]`` (NaN where the test set was not evaluated that epoch), and
    ``validation_error[e]`` when its data has a validation split (empty otherwise).
    ``best_epoch`` is the epoch of the lowest selection error (validation where there is a split,
    else test), ``best_test_error`` the test error at that epoch, ``best_validation_error`` the
    validation error there (inf: none).
    """

    job: NetJob
    epoch: int
    weights: list[torch.Tensor]
    biases: list[torch.Tensor]
    weight_velocity: list[torch.Tensor]
    bias_velocity: list[torch.Tensor]
    best_epoch: int | None
    best_test_error: float
    best_weights: list[torch.Tensor]
    best_biases: list[torch.Tensor]
    rng_state: torch.Tensor
    status: NetStatus = NetStatus.RUNNING
    diverged_epoch: int | None = None
    train_error: list[float] = field(default_factory=list)
    test_error: list[float] = field(default_factory=list)
    dual: DualState | None = None
    input_offset: torch.Tensor | None = None  # (inputs,): training used x - offset; None = raw inputs
    bf16_sum: Bf16Sum | None = None  # bf16 training paused between exact recomputations
    validation_error: list[float] = field(default_factory=list)  # NaN where not evaluated; empty: no split
    best_validation_error: float = math.inf
    # adam: the second moments (the first are weight_velocity / bias_velocity); empty for sgd
    weight_sq: list[torch.Tensor] = field(default_factory=list)
    bias_sq: list[torch.Tensor] = field(default_factory=list)
    # fitness routines followed as curves (Bundle's ``routines``), by "routine:split" (see
    # mammoth_core.fitness.curve_key): one value per epoch like test_error, NaN where not evaluated
    curves: dict[str, list[float]] = field(default_factory=dict)

    @property
    def selection_error(self) -> float:
        """The error that picked ``best_epoch``: validation where the data had a split, else test."""
        return self.best_validation_error if self.validation_error else self.best_test_error

    def fitness_at_best(self) -> dict[str, float]:
        """Each routine's value at the best epoch, on the split that selected it (see :func:`mammoth_core.fitness.at_best`)."""
        return at_best(self.curves, self.best_epoch, bool(self.validation_error))

    @property
    def weight_adjustments_to_best(self) -> int | None:
        """The thesis's cost to peak: connections x epochs to the best test error."""
        return None if self.best_epoch is None else adjustments(self.job, self.best_epoch)

    def model(self) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Current weights and biases, for raw inputs (any input offset folded into the biases)."""
        return self._raw(self.weights, self.biases)

    def best_model(self) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Weights and biases at the best test error (the current ones if never evaluated), for raw inputs."""
        if self.best_epoch is None:
            return self.model()
        return self._raw(self.best_weights, self.best_biases)

    def _raw(self, w: list[torch.Tensor], b: list[torch.Tensor]) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        if self.input_offset is None:
            return w, b
        # W (x - mu) + b = W x + (b - W mu)
        folded = b[0] - w[0] @ self.input_offset.to(w[0].dtype)
        return list(w), [folded, *b[1:]]


@dataclass(frozen=True)
class EpochReport:
    """What one bundle epoch measured: per net, in ``net_ids`` order.

    ``test_error`` is None on epochs where no net's test set was evaluated (and NaN for a net not
    due that epoch); ``validation_error`` likewise, and always None without a validation split.
    ``ended`` lists the nets that ended at this epoch with their final status; a net ended as
    ``diverged`` reports the non-finite value that ended it. ``best_test_error`` is each net's test
    error at its best epoch so far, ``best_validation_error`` its validation error there (empty
    without a split): the lowest selection error so far is the latter where given, else the former.
    """

    epoch: int
    net_ids: tuple[str, ...]
    train_error: tuple[float, ...]
    test_error: tuple[float, ...] | None
    ended: tuple[tuple[str, NetStatus], ...] = ()
    epochs: tuple[int, ...] = ()  # per net (equal unless nets resumed from different epochs)
    best_test_error: tuple[float, ...] = ()  # per net: test error at its best epoch so far, this one's included (inf: none)
    validation_error: tuple[float, ...] | None = None
    best_validation_error: tuple[float, ...] = ()
    curves: dict[str, tuple[float, ...]] = field(default_factory=dict)  # per "routine:split", per net (NaN: not due)

    @property
    def best_selection_error(self) -> tuple[float, ...]:
        """Per net: its lowest selection error so far (validation where the data has a split)."""
        return self.best_validation_error or self.best_test_error


@dataclass(frozen=True)
class Directive:
    """What a caller may ask between epochs (returned from ``on_epoch``).

    ``stop``: net ids to end now with status ``killed``; ``prune``: with status ``pruned``. ``pause``: end training of every running
    net now, leaving them ``running`` so their states can be checkpointed and resumed elsewhere.
    """

    stop: frozenset[str] = frozenset()
    pause: bool = False
    prune: frozenset[str] = frozenset()


OnEpoch = Callable[[EpochReport], "Directive | None"]
OnCheckpoint = Callable[[list[NetState]], None]
"""Called with the states of the nets due a snapshot (weights w_e, not yet evaluated at e), followed
by the final states of every net of the bundle that has already ended."""


def layer_lr(config: TrainConfig, spec: MLPSpec, layer: int) -> float:
    """The step size of one weight layer under the configured learning-rate convention (of a first
    layer with receptive fields, what a dense unit would take: see :func:`unit_lr`). Adam's is the
    learning rate itself: it scales each weight's step by its own gradient's size."""
    if config.lr_scale == "none" or config.optimizer == "adam":
        return config.learning_rate
    return config.learning_rate / math.sqrt(spec.layers[layer])


def unit_lr(config: TrainConfig, spec: MLPSpec) -> list[float]:
    """Each first-hidden-layer unit's step (its weights' and its bias's): ``lr / sqrt(fan-in)``, the
    fan-in its receptive field's size (:meth:`MLPSpec.fan_ins`); every unit's the layer's when dense."""
    if config.lr_scale == "none" or config.optimizer == "adam":
        return [config.learning_rate] * spec.layers[1]
    return [config.learning_rate / math.sqrt(n) for n in spec.fan_ins()]


def field_mask(spec: MLPSpec, dtype: torch.dtype = torch.float32) -> torch.Tensor | None:
    """``(hidden, inputs)``: 1 where a first-layer weight exists, 0 outside a unit's receptive
    field; None for a dense first layer."""
    if not spec.fields:
        return None
    m = torch.zeros(spec.layers[1], spec.layers[0], dtype=dtype)
    for j, f in enumerate(spec.fields):
        for a, b in f:
            m[j, a:b] = 1
    return m


def init_state(job: NetJob, dtype: torch.dtype = torch.float32) -> NetState:
    """Initial weights of a net, a pure function of its seed and architecture.

    Weights and biases are uniform in ``+-init_scale / sqrt(fan_in)``, drawn in float64 from the
    net's own generator and then cast, so an fp32 and an fp64 run start from the same point.
    """
    gen = torch.Generator().manual_seed(job.seed)
    weights, biases = [], []
    for l, (fan_in, fan_out) in enumerate(zip(job.spec.layers, job.spec.layers[1:])):
        bound: float | torch.Tensor = job.config.init_scale / math.sqrt(fan_in)
        mask = field_mask(job.spec, torch.float64) if l == 0 else None
        if mask is not None:  # each unit's own fan-in: its receptive field's
            bound = job.config.init_scale / torch.tensor(job.spec.fan_ins(), dtype=torch.float64).sqrt()
        w = (torch.rand(fan_out, fan_in, generator=gen, dtype=torch.float64) * 2 - 1)
        b = (torch.rand(fan_out, generator=gen, dtype=torch.float64) * 2 - 1) * bound
        w = w * bound if mask is None else w * bound[:, None] * mask  # type: ignore[index]
        weights.append(w.to(dtype))
        biases.append(b.to(dtype))
    return NetState(
        job=job,
        epoch=0,
        weights=weights,
        biases=biases,
        weight_velocity=[torch.zeros_like(w) for w in weights],
        bias_velocity=[torch.zeros_like(b) for b in biases],
        weight_sq=[torch.zeros_like(w) for w in weights] if job.config.optimizer == "adam" else [],
        bias_sq=[torch.zeros_like(b) for b in biases] if job.config.optimizer == "adam" else [],
        best_epoch=None,
        best_test_error=math.inf,
        best_weights=[w.clone() for w in weights],
        best_biases=[b.clone() for b in biases],
        rng_state=gen.get_state(),
    )


def input_mean(data: Dataset, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Mean of the training inputs per column (computed in float64, then cast): the input offset."""
    return data.train_inputs.double().mean(dim=0).to(dtype)


def with_config(job: NetJob, **changes: object) -> NetJob:
    """A copy of a job with some TrainConfig fields changed."""
    return replace(job, config=replace(job.config, **changes))  # type: ignore[arg-type]



def updates_per_epoch(config: TrainConfig, n_train: int) -> int:
    """Weight updates in one epoch over ``n_train`` exemplars: one at full batch, else one per mini-batch."""
    return 1 if config.batch is None else max(1, -(-n_train // config.batch))


def batch_order(shuffle_seed: int, epoch: int, n_train: int) -> torch.Tensor:
    """The order of the training exemplars in epoch ``epoch``'s mini-batches: a permutation drawn from
    ``(shuffle_seed, epoch)`` alone, so it is the same for a net alone, bundled or resumed."""
    # torch's generator keeps 32 bits of a seed: the pair is mixed into one by numpy's SeedSequence
    gen = torch.Generator().manual_seed(int(np.random.SeedSequence([shuffle_seed, epoch]).generate_state(1)[0]))
    return torch.randperm(n_train, generator=gen)
