"""A sweep run in this process: the quickstart's default job, and the summary every sweep reports.

``local_sweep`` trains hidden-unit counts x seeds on one data set with the fused engine and
returns a :class:`SweepSummary`: a row per net (best test error, its epoch, what it cost to get
there in weight adjustments), a row per hidden-unit count across seeds (mean and spread, so the
*consistently* good size stands out, as the thesis chose 9 hidden units over 12), the best net and
the consistent size's best net. Both are ranked by :mod:`angel.ranking`, the rule the NetMaker's
winners and the report follow.
"""

from __future__ import annotations

import re
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import torch

from angel.ranking import Point, Repeat, rank, score, status_value
from mammoth_core import steering
from mammoth_core.data.dataset import Dataset
from mammoth_core.mlp import forward
from mammoth_core.spec import MLPSpec
from mammoth_core.state import EpochReport, NetJob, NetState, Precision, TrainConfig
from mammoth_core.train import train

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
    learning_rate: float
    momentum: float
    repeat: int  # the net id's trailing /rN or /sN, else its place among its point's nets


@dataclass(frozen=True)
class HiddenRow:
    """One point (layers, learning rate, momentum) across its repeats: in a sweep of one hidden
    layer at one learning rate, one hidden-unit count. Only points with a finite test error."""

    hidden: int
    net: str
    learning_rate: float
    momentum: float
    nets: int
    failed: int  # repeats that failed, diverged, were killed or never evaluated: infinitely bad
    mean_best_test_error: float | None  # None when a repeat failed (an infinite mean)
    std_best_test_error: float | None  # sample std (0 for one repeat); None when a repeat failed
    min_best_test_error: float
    mean_best_epoch: float  # of the repeats with a finite test error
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
    best: NetRow  # the best single net (angel.ranking, winners by best)
    consistent: NetRow  # the consistent point's best net (angel.ranking, winners by consistent)
    consistent_hidden: int  # the consistent point's hidden units: lowest mean best test error across seeds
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


_REPEAT = re.compile(r"/[rs](\d+)$")


def _repeats(states: Sequence[NetState]) -> list[int]:
    """Each net's repeat number: its id's trailing ``/rN`` (angel.experiment) or ``/sN`` (sweep_jobs),
    else its place among the nets of its point in the order given."""
    seen: dict[tuple[object, ...], int] = {}
    out = []
    for s in states:
        key = _point_of(s)
        m = _REPEAT.search(s.net_id)
        out.append(int(m.group(1)) if m else seen.get(key, 0))
        seen[key] = seen.get(key, 0) + 1
    return out


def _point_of(s: NetState) -> tuple[object, ...]:
    """What the repeats of one point share, in canonical order (angel.ranking): layers, learning rate, momentum."""
    return (s.spec.layers, s.job.config.learning_rate, s.job.config.momentum)


def _hidden_row(p: Point[NetRow]) -> HiddenRow:
    rows = [r.net for r in p.repeats]
    ok = [r.net for r in p.finite]
    errs = [r.best_test_error for r in ok]
    failed = p.failed
    metrics = [r.metric for r in ok if r.metric is not None]
    first = rows[0]
    return HiddenRow(
        hidden=first.hidden, net=first.net, learning_rate=first.learning_rate, momentum=first.momentum,
        # ranked on the selection error (p.mean, p.best: validation where the data has a set); shown by
        # the test errors at the epochs it picked (the same numbers without a validation set)
        nets=len(rows), failed=failed, mean_best_test_error=None if failed else statistics.fmean(errs),
        std_best_test_error=None if failed else statistics.stdev(errs) if len(errs) > 1 else 0.0,
        min_best_test_error=min(errs), mean_best_epoch=statistics.fmean(r.best_epoch or 0 for r in ok),
        mean_metric=statistics.fmean(metrics) if metrics else None,
    )


def summarize(states: Sequence[NetState], data: Dataset, seconds: float, **extra: Any) -> SweepSummary:
    """Rows per net and per point, and the winners as :mod:`angel.ranking` ranks them on the best
    test error (SSE): a failed, diverged or killed net counts as infinitely bad, a net still
    running with its best so far. Raises ValueError when no net has a finite test error."""
    metric = task_metric(data)
    rows = []
    for s, repeat in zip(states, _repeats(states)):
        w, b = s.best_model()
        value = None
        if metric is not None:
            value = metric[1](forward(w, b, s.spec.activations, data.test_inputs), data.test_targets)
        best_train = s.train_error[s.best_epoch] if s.best_epoch is not None else None
        rows.append(NetRow(
            net_id=s.net_id, net=str(s.spec), hidden=_hidden_of(s), seed=s.job.seed, status=s.status.value,
            epochs=s.epoch, best_epoch=s.best_epoch, best_test_error=s.best_test_error, best_train_error=best_train,
            weight_adjustments_to_best=s.weight_adjustments_to_best, weight_adjustments=s.weight_adjustments,
            metric=value, learning_rate=s.job.config.learning_rate, momentum=s.job.config.momentum, repeat=repeat,
        ))
    groups: dict[tuple[object, ...], list[tuple[NetRow, NetState]]] = {}
    for r, s in zip(rows, states):
        groups.setdefault(_point_of(s), []).append((r, s))
    points = []
    for key, members in groups.items():
        counted = [Repeat(r.repeat, v, r) for r, s in members  # on the validation error where the data has a set
                   if (v := status_value(s.selection_error, r.status)) is not None]
        points.append(score(key, members[0][1].spec.connections, counted))
    by_best, by_mean = rank(points, "best"), rank(points, "consistent")
    if not by_best:
        raise ValueError(f"no net of the sweep on {data.name} has a finite test error")
    consistent = by_mean[0].top.net
    return SweepSummary(
        data=data.name, data_hash=data.content_hash(), n_train=data.n_train, n_test=data.n_test,
        metric_name=metric[0] if metric else None, nets=rows,
        by_hidden=[_hidden_row(p) for p in sorted(by_best, key=lambda p: p.order)], best=by_best[0].top.net,
        consistent=consistent, consistent_hidden=consistent.hidden,
        weight_adjustments=sum(r.weight_adjustments for r in rows), seconds=seconds, **extra,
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
