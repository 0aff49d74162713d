"""The search state as a fold over events: ``RunState.apply(event)``, no I/O, no clock.

The store applies each event as it is logged (the live state) and a restarted coordinator folds
the replayed log (the recovered state); the two are equal because ``apply`` depends on nothing but
the state and the event. ``apply`` never raises on a valid event: a transition the table below does
not allow (a finished net started again, a net nobody chose) leaves the phase as it is and is
recorded in ``anomalies``, so one odd event cannot make a run unrecoverable, and a finished net is
never silently re-run.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from enum import StrEnum

from angel.events import (
    ChosenNet,
    Event,
    Fitness,
    NetCheckpointed,
    NetDiverged,
    NetFailed,
    NetFinished,
    NetJudged,
    NetMoved,
    NetQueued,
    NetRestarted,
    NetsChosen,
    NetSpec,
    NetStarted,
    NetStopped,
    RunCreated,
    RunFinished,
    RunResumed,
)
from angel.outcomes import OK
from angel.ranking import new_best, repeat_value, selection_error

__all__ = ["CheckpointRef", "NetPhase", "NetRecord", "RunState", "RunStatus"]


class RunStatus(StrEnum):
    NEW = "new"  # no event yet
    ACTIVE = "active"  # created or resumed, not finished
    FINISHED = "finished"
    FAILED = "failed"  # ended without finishing: its reason is RunState.reason

    def is_over(self) -> bool:
        """The run ended (finished or failed): a recovering coordinator does not resume it."""
        return self in (RunStatus.FINISHED, RunStatus.FAILED)


class NetPhase(StrEnum):
    CHOSEN = "chosen"
    QUEUED = "queued"
    RUNNING = "running"
    STOPPED = "stopped"  # a stop rule ended it (patience, max epochs, kill, a pruner)
    DIVERGED = "diverged"
    FINISHED = "finished"  # final result recorded
    FAILED = "failed"  # a recorded outcome; only an explicit restart re-queues it

    def is_finished(self) -> bool:
        """Training is over for good: a recovering coordinator must not run it again."""
        return self in _DONE

    def is_live(self) -> bool:
        """Still to be trained: chosen, queued or running."""
        return self in _LIVE


_LIVE = frozenset({NetPhase.CHOSEN, NetPhase.QUEUED, NetPhase.RUNNING})
_DONE = frozenset({NetPhase.STOPPED, NetPhase.DIVERGED, NetPhase.FINISHED})
_ANY = frozenset(NetPhase)

# kind -> (phases it may come from, phase it leads to). Events not listed never change a phase
# (fitness, checkpointed, moved: they update a net's figures, wherever it is).
_TRANSITIONS: dict[str, tuple[frozenset[NetPhase], NetPhase]] = {
    "net_queued": (frozenset({NetPhase.CHOSEN, NetPhase.QUEUED}), NetPhase.QUEUED),
    "net_started": (_LIVE, NetPhase.RUNNING),  # running -> running: restarted after a move
    "net_stopped": (_LIVE, NetPhase.STOPPED),
    "net_diverged": (_LIVE, NetPhase.DIVERGED),
    "net_failed": (_LIVE, NetPhase.FAILED),
    "net_finished": (_ANY - {NetPhase.FINISHED}, NetPhase.FINISHED),
    "net_restarted": (_ANY, NetPhase.QUEUED),  # explicit: may re-open even a finished net
}


@dataclass(frozen=True)
class CheckpointRef:
    """A checkpoint file holding a net, at an epoch, for a purpose (snapshot, best, pause)."""

    file: str
    epoch: int
    purpose: str


@dataclass
class NetRecord:
    """One net as the log describes it."""

    net_id: str
    phase: NetPhase = NetPhase.CHOSEN
    spec: NetSpec | None = None
    seed: int | None = None
    stage: int = 0
    epoch: int = 0  # last reported epoch
    train_error: float | None = None  # at that epoch
    test_error: float | None = None  # last evaluated
    best_epoch: int | None = None
    best_test_error: float | None = None
    best_validation_error: float | None = None  # from its result, where its data had a validation set
    weight_adjustments: int = 0
    machine: str | None = None  # last worker it ran on
    bundle_id: str | None = None
    checkpoints: list[CheckpointRef] = field(default_factory=list)
    outcome: str | None = None  # from net_finished
    stop_reason: str | None = None
    stop_detail: str = ""  # net_stopped's detail (a pruner's: the epoch it judged the net at, and why)
    failure: str | None = None  # reason text of the last failure
    diverged_epoch: int | None = None
    restarts: int = 0
    resume_from: str | None = None  # checkpoint named by the last restart

    def resume_point(self) -> CheckpointRef | None:
        """The latest snapshot (or pause) checkpoint to restart this net from, if any."""
        refs = [c for c in self.checkpoints if c.purpose != "best"]
        return max(refs, key=lambda c: c.epoch) if refs else None


@dataclass
class RunState:
    """Everything the log says about a run; rebuilt by folding its events in order."""

    run_id: str | None = None
    status: RunStatus = RunStatus.NEW
    reason: str = ""  # why the run ended (run_finished's reason)
    created_ns: int | None = None
    descriptor_sha256: str | None = None
    segments: int = 0  # coordinator starts seen (created + resumed)
    nets: dict[str, NetRecord] = field(default_factory=dict)
    events: int = 0
    last_event_id: str | None = None
    anomalies: list[str] = field(default_factory=list)
    # what the stages' pruners were told, in order (angel.pruning): ("judged", ((net, epoch, best
    # test error), ...)) from each net_judged, ("ended", ((net, 0, best test error or inf),)) for
    # each result of a net_finished, ("restarted", ((net, 0, 0.0),)) for a user's restart
    judgements: list[tuple[str, tuple[tuple[str, int, float], ...]]] = field(default_factory=list)

    @classmethod
    def fold(cls, events: Iterable[Event]) -> RunState:
        state = cls()
        for e in events:
            state.apply(e)
        return state

    def copy(self) -> RunState:
        """An independent copy (specs and checkpoint refs are immutable and shared)."""
        nets = {n: replace(r, checkpoints=list(r.checkpoints)) for n, r in self.nets.items()}
        return replace(self, nets=nets, anomalies=list(self.anomalies), judgements=list(self.judgements))

    # ----------------------------------------------------------------- queries

    def nets_in(self, *phases: NetPhase) -> list[str]:
        return [n for n, r in self.nets.items() if r.phase in phases]

    def finished(self) -> list[str]:
        """Nets whose training is over (never to be re-run by a recovering coordinator)."""
        return [n for n, r in self.nets.items() if r.phase.is_finished()]

    def running(self) -> list[str]:
        """Nets that were running when the log ends: re-queue them from ``resume_point()``."""
        return self.nets_in(NetPhase.RUNNING)

    def pending(self) -> list[str]:
        """Nets chosen or queued but never started."""
        return self.nets_in(NetPhase.CHOSEN, NetPhase.QUEUED)

    def failed(self) -> list[str]:
        return self.nets_in(NetPhase.FAILED)

    # ----------------------------------------------------------------- the fold

    def apply(self, event: Event) -> None:
        """Advance the state by one event (in log order)."""
        if self.run_id is None:
            self.run_id = event.run_id
        elif event.run_id != self.run_id:
            self._anomaly(event.event_id, f"event for run {event.run_id!r} in run {self.run_id!r}")
            return
        self.events += 1
        self.last_event_id = event.event_id
        match event:
            case RunCreated():
                self.status = RunStatus.ACTIVE
                self.created_ns = event.time_ns
                self.descriptor_sha256 = event.descriptor_sha256
                self.segments += 1
            case RunResumed():
                if self.status is RunStatus.NEW:
                    self.status = RunStatus.ACTIVE
                self.segments += 1
            case RunFinished():
                self.status = RunStatus.FAILED if event.outcome == "failed" else RunStatus.FINISHED
                self.reason = event.reason
            case NetsChosen():
                for c in event.nets:
                    self._choose(event.event_id, c)
            case NetQueued():
                for n in event.net_ids:
                    self._move(event, n)
            case NetStarted():
                for n in event.net_ids:
                    if (r := self._move(event, n)) is not None:
                        r.machine = event.worker_id
                        r.bundle_id = event.bundle_id
            case Fitness():
                self._fitness(event)
            case NetCheckpointed():
                for n, ep in zip(event.net_ids, event.epochs):
                    self._net(event.event_id, n).checkpoints.append(
                        CheckpointRef(event.file, ep, event.purpose)
                    )
            case NetMoved():
                for n in event.net_ids:
                    r = self._net(event.event_id, n)
                    if r.phase.is_live():
                        r.machine = event.to_worker
                    else:
                        self._anomaly(event.event_id, f"net {n!r} moved while {r.phase}")
            case NetStopped():
                for n, ep in zip(event.net_ids, event.epochs):
                    if (r := self._move(event, n)) is not None:
                        r.stop_reason = event.reason
                        r.stop_detail = event.detail
                        r.epoch = max(r.epoch, ep)
            case NetDiverged():
                for n, ep in zip(event.net_ids, event.epochs):
                    if (r := self._move(event, n)) is not None:
                        r.diverged_epoch = ep
            case NetFailed():
                for n in event.net_ids:
                    if (r := self._move(event, n)) is not None:
                        r.failure = event.reason
            case NetRestarted():
                for n in event.net_ids:
                    if (r := self._move(event, n)) is not None:
                        r.restarts += 1
                        r.resume_from = event.checkpoint
                        r.failure = None
                        r.stop_reason = None
                        r.stop_detail = ""
                        r.outcome = None
                if event.by == "user":  # a net the user restarts trains on, whatever a pruner said
                    self.judgements += [("restarted", ((n, 0, 0.0),)) for n in event.net_ids]
            case NetJudged():
                self.judgements.append(("judged", tuple((n, e, math.inf if v is None else v)
                                                        for n, e, v in zip(event.net_ids, event.epochs, event.values))))
            case NetFinished():
                for res in event.results:
                    r = self._net(event.event_id, res.net_id)
                    if self._transition(event.event_id, event.kind, r) is None:
                        continue
                    value = repeat_value(selection_error(res.best_test_error, res.best_validation_error),
                                         res.outcome in OK)  # angel.ranking, rule 1
                    self.judgements.append(("ended", ((res.net_id, 0, value),)))
                    r.outcome = res.outcome
                    r.epoch = res.epochs
                    r.weight_adjustments = res.weight_adjustments
                    if res.best_epoch is not None:
                        r.best_epoch = res.best_epoch
                        r.best_test_error = res.best_test_error
                        r.best_validation_error = res.best_validation_error
                    if res.best_checkpoint is not None and not any(
                        c.file == res.best_checkpoint for c in r.checkpoints
                    ):
                        r.checkpoints.append(CheckpointRef(res.best_checkpoint, res.best_epoch or 0, "best"))

    def _choose(self, event_id: str, c: ChosenNet) -> None:
        r = self.nets.get(c.net_id)
        if r is not None and r.spec is not None:
            self._anomaly(event_id, f"net {c.net_id!r} chosen twice")
            return
        if r is None:
            r = self.nets[c.net_id] = NetRecord(c.net_id)
        r.spec, r.seed, r.stage = c.spec, c.seed, c.stage

    def _fitness(self, e: Fitness) -> None:
        val = e.validation_error or [None] * len(e.net_ids)
        for n, ep, tr, te, wa, va in zip(e.net_ids, e.epochs, e.train_error, e.test_error, e.weight_adjustments, val):
            r = self._net(e.event_id, n)
            r.epoch = ep
            r.train_error = tr
            r.weight_adjustments = wa
            r.bundle_id = e.bundle_id
            if te is not None:
                r.test_error = te
            if new_best(te, va, r.best_test_error, r.best_validation_error):  # the test error there is recorded
                r.best_test_error, r.best_epoch = te, ep
                if va is not None:
                    r.best_validation_error = va

    def _net(self, event_id: str, net_id: str) -> NetRecord:
        r = self.nets.get(net_id)
        if r is None:
            self._anomaly(event_id, f"net {net_id!r} was never chosen")
            r = self.nets[net_id] = NetRecord(net_id)
        return r

    def _move(self, event: Event, net_id: str) -> NetRecord | None:
        return self._transition(event.event_id, event.kind, self._net(event.event_id, net_id))

    def _transition(self, event_id: str, kind: str, r: NetRecord) -> NetRecord | None:
        allowed, to = _TRANSITIONS[kind]
        if r.phase not in allowed:
            self._anomaly(event_id, f"net {r.net_id!r}: {kind} while {r.phase}")
            return None
        r.phase = to
        return r

    def _anomaly(self, event_id: str, text: str) -> None:
        if len(self.anomalies) < 10_000:  # a bound, so a broken producer cannot exhaust memory
            self.anomalies.append(f"{event_id}: {text}")
