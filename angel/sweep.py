"""A sweep run in this process: the quickstart's default job, and the summary every sweep reports.

``local_sweep`` trains hidden-unit counts x seeds on one data set with the fused engine and
returns a :class:`SweepSummary`: a row per net (best test error, its epoch, what it cost to get
there in weight adjustments), a row per hidden-unit count across seeds (mean and spread, so the
*consistently* good size stands out, as the thesis chose 9 hidden units over 12), and the best net.
The distributed runtime reports the same summary for a farmed search.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import torch

from mammoth_core import steering
from mammoth_core.data.dataset import Dataset
from mammoth_core.mlp import forward
from mammoth_core.spec import MLPSpec
from mammoth_core.train import EpochReport, NetJob, NetState, Precision, TrainConfig, train

__all__ = ["NetRow", "HiddenRow", "SweepSummary", "sweep_jobs", "summarize", "local_sweep", "task_metric"]


@dataclass(frozen=True)
class NetRow:
    net_id: str
    net: str
    hidden: int
    seed: int
    status: str
    epochs: int
    best_epoch: int | None
    best_test_error: float
    best_train_error: float | None
    weight_adjustments_to_best: int | None
    weight_adjustments: int
    metric: float | None  # the task's own measure at the best epoch (see task_metric)


@dataclass(frozen=True)
class HiddenRow:
    hidden: int
    nets: int
    mean_best_test_error: float
    std_best_test_error: float
    min_best_test_error: float
    mean_best_epoch: float
    mean_metric: float | None


@dataclass
class SweepSummary:
    data: str
    data_hash: str
    n_train: int
    n_test: int
    metric_name: str | None
    nets: list[NetRow]
    by_hidden: list[HiddenRow]
    best: NetRow
    consistent_hidden: int  # hidden units with the lowest mean best test error across seeds
    weight_adjustments: int  # performed in total
    seconds: float
    engine: str = "auto"
    precision: str = "fp32"
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def sweep_jobs(data: Dataset, hidden: Sequence[int], seeds: int, config: TrainConfig,
               prefix: str = "net") -> list[NetJob]:
    """One job per (hidden units, seed): ``inputs-H-outputs``, seeds 0..seeds-1."""
    return [
        NetJob(f"{prefix}-{data.n_inputs}-{h}-{data.n_outputs}/s{s}", MLPSpec((data.n_inputs, h, data.n_outputs)),
               seed=1000 * s + h, config=config)
        for h in hidden for s in range(seeds)
    ]


def task_metric(data: Dataset) -> tuple[str, Callable[[torch.Tensor, torch.Tensor], float]] | None:
    """The task's own measure, chosen from the targets' shape.

    One 0/1 target column: classification error (% wrong at threshold 0.5). 11 target columns:
    mean steering deviation (% of the steering range, thesis 7.6.2.3). Otherwise none.
    """
    t = data.test_targets
    if t.shape[1] == 1 and bool(((t == 0) | (t == 1)).all()):
        return "classification_error_pct", lambda y, t: 100.0 * float(((y >= 0.5) != (t >= 0.5)).float().mean())
    if t.shape[1] == steering.BINS:
        def deviation(y: torch.Tensor, t: torch.Tensor) -> float:
            return float(steering.deviation_percent(steering.decode(y), steering.decode(t)).mean())
        return "steering_deviation_pct", deviation
    return None


def _hidden_of(s: NetState) -> int:
    return s.spec.layers[1]


def summarize(states: Sequence[NetState], data: Dataset, seconds: float, **extra: Any) -> SweepSummary:
    metric = task_metric(data)
    rows = []
    for s in states:
        w, b = s.best_model()
        value = None
        if metric is not None:
            value = metric[1](forward(w, b, s.spec.activations, data.test_inputs), data.test_targets)
        best_train = s.train_error[s.best_epoch] if s.best_epoch is not None else None
        rows.append(NetRow(
            net_id=s.net_id, net=str(s.spec), hidden=_hidden_of(s), seed=s.job.seed, status=s.status.value,
            epochs=s.epoch, best_epoch=s.best_epoch, best_test_error=s.best_test_error, best_train_error=best_train,
            weight_adjustments_to_best=s.weight_adjustments_to_best, weight_adjustments=s.weight_adjustments,
            metric=value,
        ))
    by_hidden = []
    for h in sorted({r.hidden for r in rows}):
        group = [r for r in rows if r.hidden == h and math.isfinite(r.best_test_error)]
        if not group:
            continue
        errs = [r.best_test_error for r in group]
        metrics = [r.metric for r in group if r.metric is not None]
        by_hidden.append(HiddenRow(
            hidden=h, nets=len(group), mean_best_test_error=statistics.fmean(errs),
            std_best_test_error=statistics.stdev(errs) if len(errs) > 1 else 0.0, min_best_test_error=min(errs),
            mean_best_epoch=statistics.fmean(r.best_epoch or 0 for r in group),
            mean_metric=statistics.fmean(metrics) if metrics else None,
        ))
    best = min(rows, key=lambda r: r.best_test_error)
    consistent = min(by_hidden, key=lambda r: r.mean_best_test_error).hidden
    return SweepSummary(
        data=data.name, data_hash=data.content_hash(), n_train=data.n_train, n_test=data.n_test,
        metric_name=metric[0] if metric else None, nets=rows, by_hidden=by_hidden, best=best,
        consistent_hidden=consistent, weight_adjustments=sum(r.weight_adjustments for r in rows),
        seconds=seconds, **extra,
    )


def local_sweep(
    data: Dataset,
    hidden: Sequence[int],
    seeds: int,
    config: TrainConfig,
    *,
    precision: Precision = "fp32",
    on_epoch: Callable[[EpochReport], None] | None = None,
) -> SweepSummary:
    """Train every (hidden units, seed) on ``data`` in this process and summarise."""
    jobs = sweep_jobs(data, hidden, seeds, config)
    t0 = time.perf_counter()
    states = train(jobs, data, precision=precision, on_epoch=on_epoch)
    return summarize(states, data, time.perf_counter() - t0, precision=precision)
