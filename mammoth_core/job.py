"""The types of a net to train that need no torch: :class:`TrainConfig`, :class:`NetJob` and
:class:`NetStatus` (:mod:`mammoth_core.state` re-exports them beside the tensors' types), so that
reading a checkpoint's summary (:mod:`mammoth_core.summary`) costs no torch import."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Literal

from mammoth_core.exceptions import SpecError
from mammoth_core.spec import MLPSpec

__all__ = ["TrainConfig", "NetJob", "NetStatus", "OfJob", "Precision", "EngineMode", "LrScale", "Optimizer",
           "bundle_key"]

Precision = Literal["fp32", "bf16", "fp64"]
EngineMode = Literal["auto", "primal", "dual"]
LrScale = Literal["sqrt_fan_in", "none"]
Optimizer = Literal["sgd", "adam"]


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
        """Weight adjustments performed so far: connections x epochs trained."""
        return self.spec.connections * self.epoch


def bundle_key(job: NetJob) -> tuple[object, ...]:
    """Nets with equal keys can share one fused bundle."""
    c = job.config
    return (job.spec.inputs, job.spec.outputs, job.spec.depth, job.spec.activations, c.eval_every,
            c.center_inputs, c.optimizer, *((c.beta1, c.beta2, c.eps) if c.optimizer == "adam" else ()))
