"""The work the event log shows and the throughput the cost tables assume.

:class:`MeasuredWork` is metered by :class:`_WorkMeter` in the same pass over the log that
:func:`~angel.report.data.read_run` makes (or by :func:`measure_throughput` from any events);
:func:`resolve_throughput` picks the weight adjustments an hour to assume: given, the thesis's, or
measured.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

from angel.events import (
    ChosenNet,
    Event,
    Fitness,
    NetCheckpointed,
    NetDiverged,
    NetFailed,
    NetFinished,
    NetMoved,
    NetsChosen,
    NetStarted,
    NetStopped,
)
from angel.report._common import ReportModel
from angel.report.thesis import THESIS_THROUGHPUT

__all__ = ["MeasuredWork", "Throughput", "measure_throughput", "resolve_throughput"]


class MeasuredWork(ReportModel):
    """Training the log saw: weight adjustments performed (restarts included) and worker time.

    A worker is busy from a bundle's ``net_started`` to the last event about those nets (fitness,
    checkpoint, finish, stop, failure) before they start again; overlapping bundles on one worker
    count once. ``per_worker_hour`` = weight adjustments / summed busy hours of all workers.
    """

    weight_adjustments: int
    workers: int
    attempts: int
    busy_hours: float
    wall_hours: float
    per_worker_hour: float | None
    farm_per_hour: float | None  # weight adjustments / hours from the first start to the last report


class Throughput(ReportModel):
    """The weight adjustments an hour the cost tables' hours assume, and where the figure came from."""

    weight_adjustments_per_hour: float | None
    source: Literal["option", "thesis", "measured", "none"]
    detail: str


@dataclass
class _Attempt:
    worker: str
    start: int
    end: int


class _WorkMeter:
    def __init__(self, conns: Mapping[str, int]) -> None:
        self.conns = dict(conns)  # net id -> connections; nets_chosen events add theirs
        self.current: dict[str, _Attempt] = {}
        self.base: dict[str, int] = {}
        self.attempts: list[_Attempt] = []
        self.performed = 0

    def feed(self, e: Event) -> None:
        t = e.time_ns
        if isinstance(e, NetsChosen):
            for c in e.nets:
                self.conns.setdefault(c.net_id, c.spec.connections)
        elif isinstance(e, NetStarted):
            a = _Attempt(e.worker_id, t, t)
            self.attempts.append(a)
            for n, ep in zip(e.net_ids, e.from_epoch):
                self.current[n] = a
                self.base[n] = self.conns.get(n, 0) * ep
        elif isinstance(e, Fitness):
            for n, wa in zip(e.net_ids, e.weight_adjustments):
                cur = self.current.get(n)
                if cur is None:
                    continue  # work with no recorded start cannot be timed
                a = cur
                self.performed += max(0, wa - self.base.get(n, 0))
                self.base[n] = max(self.base.get(n, 0), wa)
                a.end = max(a.end, t)
        elif isinstance(e, (NetCheckpointed, NetMoved, NetStopped, NetDiverged, NetFailed)):
            self._touch(e.net_ids, t, done=isinstance(e, (NetFailed, NetDiverged)))
        elif isinstance(e, NetFinished):
            self._touch([r.net_id for r in e.results], t, done=True)

    def _touch(self, nets: Iterable[str], t: int, done: bool) -> None:
        for n in nets:
            a = self.current.get(n)
            if a is not None:
                a.end = max(a.end, t)
                if done:
                    del self.current[n]

    def result(self) -> MeasuredWork:
        by_worker: dict[str, list[tuple[int, int]]] = {}
        for a in self.attempts:
            by_worker.setdefault(a.worker, []).append((a.start, a.end))
        busy = 0
        for spans in by_worker.values():
            spans.sort()
            lo, hi = spans[0]
            for s, e in spans[1:]:
                if s > hi:
                    busy += hi - lo
                    lo, hi = s, e
                else:
                    hi = max(hi, e)
            busy += hi - lo
        wall = (max(a.end for a in self.attempts) - min(a.start for a in self.attempts)) if self.attempts else 0
        busy_h, wall_h = busy / 3.6e12, wall / 3.6e12
        return MeasuredWork(
            weight_adjustments=self.performed, workers=len(by_worker), attempts=len(self.attempts),
            busy_hours=busy_h, wall_hours=wall_h,
            per_worker_hour=self.performed / busy_h if busy_h > 0 and self.performed else None,
            farm_per_hour=self.performed / wall_h if wall_h > 0 and self.performed else None,
        )


def measure_throughput(events: Iterable[Event], nets: Sequence[ChosenNet]) -> MeasuredWork:
    """Weight adjustments performed and worker time, from a run's events (see :class:`MeasuredWork`)."""
    meter = _WorkMeter({c.net_id: c.spec.connections for c in nets})
    for e in events:
        meter.feed(e)
    return meter.result()


def resolve_throughput(work: MeasuredWork, option: float | None = None, thesis: bool = False) -> Throughput:
    """The throughput to assume: ``option`` if given, the thesis's 10 million an hour with
    ``thesis``, else this run's measured weight adjustments per worker-hour (None if unmeasured)."""
    if option is not None:
        if not option > 0:
            raise ValueError(f"throughput must be positive, got {option!r}")
        return Throughput(weight_adjustments_per_hour=option, source="option", detail=f"given: {option:,.0f} an hour")
    if thesis:
        return Throughput(weight_adjustments_per_hour=THESIS_THROUGHPUT, source="thesis",
                          detail="the thesis's 10 million an hour: two SPARC workstations at 5 million (7.7)")
    if work.per_worker_hour:
        farm = f"; the farm as a whole {work.farm_per_hour:,.0f} an hour" if work.farm_per_hour else ""
        return Throughput(
            weight_adjustments_per_hour=work.per_worker_hour, source="measured",
            detail=(f"measured: {work.weight_adjustments:,} weight adjustments in {work.busy_hours * 3600:,.1f} s "
                    f"of training summed over {work.workers} worker{'s' if work.workers != 1 else ''} "
                    f"= {work.per_worker_hour:,.0f} per worker-hour{farm}"))
    return Throughput(weight_adjustments_per_hour=None, source="none",
                      detail="no timed training in the event log: pass --throughput N or --thesis-throughput")
