"""The types of a net to train that need no torch: :class:`TrainConfig`, :class:`NetJob` and
:class:`NetStatus` (:mod:`mammoth_core.state` re-exports them beside the tensors' types), so that
reading a checkpoint's summary (:mod:`mammoth_core.summary`) costs no torch import."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from enum import StrEnum
from typing import Literal

from mammoth_core.exceptions import SpecError
from mammoth_core.spec import MLPSpec

__all__ = ["TrainConfig", "NetJob", "NetStatus", "OfJob", "Precision", "EngineMode", "LrScale", "Optimizer", "Loss",
           "Schedule", "bundle_key", "lr_factor", "adjustments", "OPTIONAL_FIELDS", "config_record"]

Precision = Literal["fp32", "bf16", "fp64"]
EngineMode = Literal["auto", "primal", "dual"]
LrScale = Literal["sqrt_fan_in", "none"]
Optimizer = Literal["sgd", "adam"]
Loss = Literal["sse", "cross_entropy"]
Schedule = Literal["constant", "cosine", "step"]


@dataclass(frozen=True)
class TrainConfig:
    """How one net is trained. Defaults follow the thesis (learning rate 0.002, momentum 0.5)."""

    max_epochs: int = 1000
    learning_rate: float = 0.002
    momentum: float = 0.5
    lr_scale: LrScale = "sqrt_fan_in"
    eval_every: int = 1
    checkpoint_every: int = 0  # epochs between weight snapshots; 0 = none
    patience: int | None = None  # epochs without test improvement before stopping; None = never
    init_scale: float = 1.0  # initial weights uniform in +-init_scale / sqrt(fan_in)
    center_inputs: bool = True  # train on inputs minus their training-set mean (see module docstring)
    # sgd: the thesis's rule (momentum on the step). adam: torch.optim.Adam's (beta1, beta2, eps; no
    # momentum, and every layer steps by learning_rate itself: lr_scale does not apply)
    optimizer: Optimizer = "sgd"
    beta1: float = 0.9
    beta2: float = 0.999
    eps: float = 1e-8
    # the loss descended and reported as the train/validation/test error, summed over exemplars:
    # sse (the thesis's) or cross_entropy (softmax outputs; targets each exemplar's class probabilities)
    loss: Loss = "sse"
    # None: full batch (one update per epoch, the thesis's). N: mini-batches of N training exemplars,
    # in an order shuffled every epoch from (shuffle_seed, epoch) alone, so a net takes the same
    # path alone or bundled; nets of one bundle share it (it is in the bundle key)
    batch: int | None = None
    shuffle_seed: int = 0
    updates_per_epoch: int = 1  # ceil(n_train / batch): set by the engine from the data (1: full batch)
    weight_decay: float = 0.0  # L2 on weights (not biases), added to their gradient, as torch.optim's
    # the learning rate at epoch e: constant; cosine, lr (1 + cos(pi e / max_epochs)) / 2; step,
    # lr * step_gamma ** (e // step_every)
    schedule: Schedule = "constant"
    step_every: int = 0
    step_gamma: float = 0.1
    # epochs between the points of its fitness routines' curves (mammoth_core.fitness.curve_every):
    # 0, about 20 points over max_epochs; always at evaluated epochs, and at the last
    fitness_every: int = 0

    def __post_init__(self) -> None:
        if self.max_epochs < 0:
            raise SpecError(f"max_epochs must be >= 0, got {self.max_epochs}")
        for name in ("learning_rate", "momentum", "init_scale"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0:
                raise SpecError(f"{name} must be a finite number >= 0, got {v}")
        if self.momentum >= 1:
            raise SpecError(f"momentum must be < 1 (it would never settle), got {self.momentum}")
        if self.eval_every < 1:
            raise SpecError(f"eval_every must be >= 1, got {self.eval_every}")
        if self.checkpoint_every < 0:
            raise SpecError(f"checkpoint_every must be >= 0, got {self.checkpoint_every}")
        if self.patience is not None and self.patience < 1:
            raise SpecError(f"patience must be >= 1 or None, got {self.patience}")
        if self.lr_scale not in ("sqrt_fan_in", "none"):
            raise SpecError(f"lr_scale must be 'sqrt_fan_in' or 'none', got {self.lr_scale!r}")
        if self.optimizer not in ("sgd", "adam"):
            raise SpecError(f"optimizer must be 'sgd' or 'adam', got {self.optimizer!r}")
        for name in ("beta1", "beta2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v < 1):
                raise SpecError(f"{name} must be in [0, 1), got {v}")
        if not (math.isfinite(self.eps) and self.eps > 0):
            raise SpecError(f"eps must be a finite number > 0, got {self.eps}")
        if self.loss not in ("sse", "cross_entropy"):
            raise SpecError(f"loss must be 'sse' or 'cross_entropy', got {self.loss!r}")
        if self.batch is not None and self.batch < 1:
            raise SpecError(f"batch must be >= 1 exemplars or None (full batch), got {self.batch}")
        if self.shuffle_seed < 0:
            raise SpecError(f"shuffle_seed must be >= 0, got {self.shuffle_seed}")
        if self.updates_per_epoch < 1 or (self.batch is None and self.updates_per_epoch != 1):
            raise SpecError(f"updates_per_epoch must be >= 1 (1 with full batches), got {self.updates_per_epoch}")
        if not (math.isfinite(self.weight_decay) and self.weight_decay >= 0):
            raise SpecError(f"weight_decay must be a finite number >= 0, got {self.weight_decay}")
        if self.schedule not in ("constant", "cosine", "step"):
            raise SpecError(f"schedule must be 'constant', 'cosine' or 'step', got {self.schedule!r}")
        if (self.schedule == "step") != (self.step_every > 0):
            raise SpecError("schedule 'step' needs step_every >= 1 epochs (and step_every is for it alone), "
                            f"got schedule {self.schedule!r} with step_every {self.step_every}")
        if self.fitness_every < 0:
            raise SpecError(f"fitness_every must be >= 0 (0: about 20 points a curve), got {self.fitness_every}")
        if not (math.isfinite(self.step_gamma) and 0 < self.step_gamma <= 1):
            raise SpecError(f"step_gamma must be in (0, 1], got {self.step_gamma}")


@dataclass(frozen=True)
class NetJob:
    """One net to train: an id, its architecture, the seed of its initial weights, its config."""

    net_id: str
    spec: MLPSpec
    seed: int
    config: TrainConfig = field(default_factory=TrainConfig)


class NetStatus(StrEnum):
    RUNNING = "running"
    FINISHED = "finished"  # reached max_epochs
    STOPPED = "stopped"  # test error stopped improving for `patience` epochs
    DIVERGED = "diverged"  # error or gradient became NaN/Inf
    KILLED = "killed"  # stopped on request (Directive.stop)
    PRUNED = "pruned"  # ended early by a pruner, its fitness poor (Directive.prune)

    def is_finished(self) -> bool:
        return self is not NetStatus.RUNNING


class OfJob:
    """What a net's record says through its job and epoch (a :class:`~mammoth_core.state.NetState`,
    a :class:`~mammoth_core.summary.NetSummary`): its id, its architecture, its cost so far."""

    job: NetJob
    epoch: int

    @property
    def net_id(self) -> str:
        return self.job.net_id

    @property
    def spec(self) -> MLPSpec:
        return self.job.spec

    @property
    def weight_adjustments(self) -> int:
        """Weight adjustments performed so far: connections x updates (one per epoch at full batch)."""
        return adjustments(self.job, self.epoch)


def adjustments(job: NetJob, epochs: int) -> int:
    """The thesis's cost of ``epochs`` epochs of ``job``: each weight adjusted once per update, and a
    mini-batch epoch counts its updates (connections x epochs x updates per epoch)."""
    return job.spec.connections * epochs * job.config.updates_per_epoch


def lr_factor(config: TrainConfig, epoch: int) -> float:
    """The schedule's multiplier of the learning rate for the updates of epoch ``epoch`` (0-based)."""
    if config.schedule == "cosine":
        return 0.5 * (1.0 + math.cos(math.pi * epoch / config.max_epochs)) if config.max_epochs else 1.0
    if config.schedule == "step":
        return config.step_gamma ** (epoch // config.step_every)
    return 1.0


# TrainConfig fields a record names only where they differ from their defaults, so a net that uses
# none of them is written (checkpoints, the wire) exactly as before they existed
OPTIONAL_FIELDS: dict[str, object] = {
    "optimizer": "sgd", "loss": "sse", "batch": None, "shuffle_seed": 0, "updates_per_epoch": 1,
    "weight_decay": 0.0, "schedule": "constant", "step_every": 0, "step_gamma": 0.1, "fitness_every": 0}
_ADAM_ONLY = ("beta1", "beta2", "eps")


def config_record(config: TrainConfig) -> dict[str, float | int | str | bool | None]:
    """A config as the flat values a record (checkpoint header, Assign message) carries: every field,
    less adam's where it trains with sgd and any of :data:`OPTIONAL_FIELDS` at its default."""
    out: dict[str, float | int | str | bool | None] = {}
    for f in fields(config):
        v = getattr(config, f.name)
        if f.name in _ADAM_ONLY and config.optimizer != "adam":
            continue
        if f.name in OPTIONAL_FIELDS and v == OPTIONAL_FIELDS[f.name]:
            continue
        out[f.name] = v
    return out


def bundle_key(job: NetJob) -> tuple[object, ...]:
    """Nets with equal keys can share one fused bundle."""
    c = job.config
    return (job.spec.inputs, job.spec.outputs, job.spec.depth, job.spec.activations, c.eval_every,
            c.center_inputs, c.optimizer, *((c.beta1, c.beta2, c.eps) if c.optimizer == "adam" else ()),
            *((c.loss,) if c.loss != "sse" else ()), *((c.batch, c.shuffle_seed) if c.batch is not None else ()))
