"""The Monitor and NetMaker state machines, driven in-process: no sockets, no files, no clock.

Each case the scripted-worker and intruder system tests reach through real processes (and some
only by luck of timing) is a transition here, stated exactly.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass, field

import pytest
from pydantic import BaseModel

from angel import events as E
from angel import monitor as M
from angel import protocol as P
from angel.descriptor import loads
from angel.netmaker import ChoiceResult
from angel.netmaker.maker import MadeNet, Maker
from angel.netmaker.state import (
    NetMakerState,
    NetsEnded,
    NetsMade,
    NetsReopened,
    OpenRun,
    ResumeRun,
    ResyncAsked,
    RunDone,
    WantNets,
)
from angel.store import RunState
from mammoth_core.state import NetStatus
from mammoth_core.summary import NetSummary
from workers.trainer import job_from_spec

DESCRIPTOR = """
data:
  edges:
    generate: {scenario: edges, exemplars: 50}
stages:
  edges:
    kind: plain
    data: edges
    hidden: [2, 4, 8]
    train: {max_epochs: 40}
"""
RUN = "r1"


@dataclass
class Farm:
    """A Monitor and a NetMaker wired as the coordinator wires them, with every I/O command recorded."""

    max_crashes: int = 3
    max_restarts: int = 10
    monitor: M.MonitorState = field(init=False)
    netmaker: NetMakerState = field(default_factory=NetMakerState)
    now: float = 1000.0
    log: list[E.Event] = field(default_factory=list)
    controls: list[tuple[str, P.Control]] = field(default_factory=list)
    assigns: list[M.SendAssign] = field(default_factory=list)
    executor: list[M.Command] = field(default_factory=list)  # Enqueue, Unplace, Started, ...
    refused: list[M.Refused] = field(default_factory=list)
    results: list[ChoiceResult] = field(default_factory=list)
    replies: list[object] = field(default_factory=list)
    forgotten: list[str] = field(default_factory=list)
    files: int = 0
    broken_store: str = ""  # the next checkpoint write fails with this

    def __post_init__(self) -> None:
        self.monitor = M.MonitorState(max_crashes=self.max_crashes, max_restarts=self.max_restarts)

    def feed(self, *events: M.MonitorEvent) -> object:
        self.replies.clear()
        self._do(self.monitor.handle(*events, now=self.now))
        return self.replies[-1] if self.replies else None

    def _do(self, commands: list[M.Command]) -> None:
        work = list(commands)
        while work:
            c = work.pop(0)
            if isinstance(c, M.Log):
                self.log.append(c.event)
            elif isinstance(c, M.Reply):
                self.replies.append(c.message)
            elif isinstance(c, M.SendControl):
                self.controls.append((c.worker_id, c.control))
            elif isinstance(c, M.SendAssign):
                self.assigns.append(c)
            elif isinstance(c, (M.Enqueue, M.Unplace, M.Started, M.Progress, M.Refusal, M.Adopt)):
                self.executor.append(c)
            elif isinstance(c, M.Refused):
                self.refused.append(c)
            elif isinstance(c, M.Prepare):  # data made at once
                spec = c.made.spec
                work += self.monitor.handle(M.DataPrepared(c.run_id, c.bundle_id, ("d" * 64, spec.layers[0],
                                                                                    spec.layers[-1])), now=self.now)
            elif isinstance(c, M.Ended):
                results = tuple(ChoiceResult(n.made.choice, status=n.status, epochs=n.epochs,
                                             fitness={"sse": n.best_test_error or 0.0} if n.status == "finished" else {})
                                for n in c.nets)
                self.results += results
                work += self._netmaker(NetsEnded(c.run_id, results))
            elif isinstance(c, (WantNets, NetsReopened)):
                work += self._netmaker(c)
            elif isinstance(c, M.StoreCheckpoint):
                if self.broken_store:
                    work += self.monitor.handle(M.RunPaused(c.upload.run_id, self.broken_store, self.now + 5),
                                                now=self.now)
                    continue
                self.files += 1
                file = f"ckpt-{self.files}"
                self.log.append(E.NetCheckpointed(run_id=c.upload.run_id, net_ids=[s.net_id for s in c.states],
                                                  bundle_id=c.bundle_id, purpose=c.purpose, file=file,
                                                  epochs=[s.epoch for s in c.states], sha256=c.upload.sha256,
                                                  size=c.upload.size))  # as the store logs it
                work += self.monitor.handle(M.CheckpointStored(c.upload, c.states, file), now=self.now)
            elif isinstance(c, M.ForgetRun):
                self.forgotten.append(c.run_id)

    def _netmaker(self, *events: object) -> list[M.Command]:
        made = self.netmaker.handle(*events)  # type: ignore[arg-type]
        assert not any(isinstance(c, ResyncAsked) for c in made)
        return self.monitor.handle(*made, now=self.now)  # type: ignore[arg-type]

    # -- conveniences --------------------------------------------------------------------------
    def submit(self, text: str = DESCRIPTOR) -> None:
        loaded = loads(text)
        self.netmaker.handle(OpenRun(RUN, loaded))
        self.feed(M.RunOpened(RUN, loaded, created=self.now))

    @property
    def book(self) -> M.RunBook:
        return self.monitor.runs[RUN]

    def only_job(self) -> M.JobEntry:
        (job,) = self.book.jobs.values()
        return job

    def start(self, job: M.JobEntry, worker: str, accept: bool = True) -> M.SendAssign:
        self.feed(M.Placed(job.key, worker))
        a = self.assigns[-1]
        if accept:
            self.feed(M.AssignAnswered(a.job_id, worker, True))
            self.feed(M.TrainerSeen(worker, a.job_id, True))
        return a

    def events(self, kind: type[E.Event]) -> list[E.Event]:
        return [e for e in self.log if isinstance(e, kind)]



def same(a: object, b: object) -> bool:
    """Equal as messages go: wire messages compared without their event id and time stamp."""
    if isinstance(a, BaseModel) and isinstance(b, BaseModel):
        return type(a) is type(b) and a.model_dump(exclude={"event_id", "sent"}) == b.model_dump(exclude={"event_id", "sent"})
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return a == b


UPLOADS = itertools.count()  # each upload's bytes differ


def states_for(a: M.SendAssign, *, finished: bool = True, epoch: int = 20, error: float = 0.25,
               nets: tuple[P.NetJobSpec, ...] | None = None) -> tuple[NetSummary, ...]:
    """What the Monitor hears of an upload: its nets' summaries (the server read the blob)."""
    return tuple(NetSummary(job_from_spec(n), epoch, epoch // 2, error,
                            NetStatus.FINISHED if finished else NetStatus.RUNNING, None,
                            [1.0] * epoch, [error] * epoch) for n in (nets if nets is not None else a.nets))


def upload(a: M.SendAssign, worker: str, states: tuple[NetSummary, ...], reason: str = "result",
           job_id: str | None = None) -> M.UploadHeard:
    blob = f"{next(UPLOADS)}".encode()
    return M.UploadHeard(P.Upload(run_id=a.run_id, job_id=job_id or a.job_id, worker_id=worker,
                                  reason=reason, epoch=states[0].epoch if states else 0,  # type: ignore[arg-type]
                                  sha256=P.sha256(blob), size=len(blob)), blob, states,
                         "" if states else "not a checkpoint")


def fitness(a: M.SendAssign, worker: str, epoch: int, error: float) -> M.FitnessHeard:
    ids = [n.net_id for n in a.nets]
    return M.FitnessHeard(P.FitnessReport(run_id=a.run_id, job_id=a.job_id, worker_id=worker, net_ids=ids, epoch=epoch,
                                          epochs=[epoch] * len(ids), train_error=[1.0] * len(ids),
                                          test_error=[error] * len(ids)))


# ----------------------------------------------------------------------------------------------
# a run from submission to its end
# ----------------------------------------------------------------------------------------------
def test_a_run_is_chosen_made_queued_started_and_finished() -> None:
    farm = Farm()
    farm.submit()
    chosen = farm.events(E.NetsChosen)
    assert len(chosen) == 1 and len(chosen[0].nets) == 3  # type: ignore[attr-defined]
    job = farm.only_job()
    assert [type(c) for c in farm.executor] == [M.Enqueue]  # queued once its data is ready
    a = farm.start(job, "w1")
    assert a.job_id == job.job_id and len(a.nets) == 3 and a.resume_file is None
    assert [e.worker_id for e in farm.events(E.NetStarted)] == ["w1"]  # type: ignore[attr-defined]
    assert all(n.state == "running" for n in farm.book.nets.values())
    reply = farm.feed(upload(a, "w1", states_for(a)))
    assert same(reply, P.UploadReply(stored=True))
    finished = farm.events(E.NetFinished)
    assert len(finished) == 1 and {r.outcome for r in finished[0].results} == {"finished"}  # type: ignore[attr-defined]
    curves = farm.events(E.Fitness)
    assert sum(len(e.epochs) for e in curves) == 3 * 20  # type: ignore[attr-defined]  # every epoch, exactly once
    assert len(farm.results) == 3 and farm.book.finished
    assert isinstance(farm.log[-1], E.RunFinished)
    assert isinstance(farm.executor[-1], M.Unplace)


def test_the_monitor_holds_the_concurrency_cap() -> None:
    farm = Farm()
    farm.submit(DESCRIPTOR.replace("hidden: [2, 4, 8]", "hidden: [2, 4, 8]\n    repeats: 4") + "concurrency: 5\n")
    assert len(farm.book.nets) == 5
    farm.feed(M.Advance())  # no room: nothing more is chosen
    assert len(farm.book.nets) == 5
    job = next(iter(farm.book.jobs.values()))
    a = farm.start(job, "w1")
    farm.feed(upload(a, "w1", states_for(a)))
    assert len(farm.book.nets) == 5 + len(a.nets)  # room again: the NetMaker was asked for that many


# ----------------------------------------------------------------------------------------------
# who may speak for a job
# ----------------------------------------------------------------------------------------------
def test_only_the_worker_given_the_current_attempt_changes_the_job() -> None:
    farm = Farm()
    farm.submit()
    job = farm.only_job()
    a = farm.start(job, "w1")
    farm.feed(fitness(a, "mallory", 5, 0.01))  # a stranger
    assert all(n.epoch == 0 for n in farm.book.nets.values())
    assert farm.refused and farm.refused[-1].sender == "mallory"
    farm.feed(fitness(a, "w1", 5, 0.5))
    assert all(n.epoch == 5 and n.best_test_error == 0.5 for n in farm.book.nets.values())
    forged = farm.feed(upload(a, "mallory", states_for(a, error=0.001)))
    assert same(forged, P.UploadReply(stored=False, reason=f"refused: {a.job_id} was not given to mallory"))
    failed = farm.feed(M.JobFailedHeard(P.JobFailed(run_id=RUN, job_id=a.job_id, worker_id="mallory",
                                                    reason="lies", last_epoch=0, exit_code=1)))
    assert same(failed, P.SimpleReply(ok=False, message=f"{a.job_id} was not given to mallory"))
    assert not farm.events(E.NetFinished) and not farm.events(E.NetFailed) and job.crashes == 0


def test_an_upload_must_hold_exactly_the_nets_given_with_their_architecture() -> None:
    farm = Farm()
    farm.submit()
    a = farm.start(farm.only_job(), "w1")
    partial = farm.feed(upload(a, "w1", states_for(a, nets=a.nets[:2])))
    assert same(partial, P.UploadReply(stored=False, reason="refused: the checkpoint holds 2 of the attempt's 3 nets"))
    other = a.nets[0].model_copy(update={"layers": [a.nets[0].layers[0], 99, a.nets[0].layers[-1]]})
    wrong = farm.feed(upload(a, "w1", states_for(a, nets=(other, *a.nets[1:]))))
    assert isinstance(wrong, P.UploadReply) and not wrong.stored and "is " in wrong.reason
    twice = farm.feed(upload(a, "w1", states_for(a, nets=(a.nets[0], *a.nets))))
    assert same(twice, P.UploadReply(stored=False, reason="refused: the checkpoint holds a net twice"))
    garbage = farm.feed(upload(a, "w1", ()))
    assert same(garbage, P.UploadReply(stored=False, reason="not a checkpoint"))
    empty = upload(a, "w1", (), reason="snapshot")  # a checkpoint that decodes, to no nets
    empty = M.UploadHeard(empty.upload, empty.blob)
    assert same(farm.feed(empty), P.UploadReply(stored=False, reason="refused: the checkpoint holds no nets"))
    assert farm.files == 0 and not farm.events(E.NetFinished) and not farm.monitor.paused


def test_a_stale_attempt_is_ignored_and_a_superseded_trainer_is_killed() -> None:
    """A machine hangs, its job restarts elsewhere, and the machine comes back."""
    farm = Farm()
    farm.submit()
    job = farm.only_job()
    old = farm.start(job, "w1")
    farm.feed(M.TrainerSeen("w1", old.job_id, False))  # lost (its machine hung)
    assert job.restarts == 1 and job.state == "waiting"
    assert [e.reason for e in farm.events(E.NetRestarted)][-1].endswith("restarting")  # type: ignore[attr-defined]
    new = farm.start(job, "w2")
    assert new.job_id != old.job_id
    farm.controls.clear()
    farm.feed(M.WorkerListed("w1", (old.job_id,)))  # back: its status lists the old attempt
    assert same(farm.controls, [("w1", P.Control(job_id=old.job_id, action="kill", reason="superseded"))])
    farm.feed(M.WorkerListed("w1", (old.job_id,)))  # at most every 10 s
    assert len(farm.controls) == 1
    farm.now += 11
    farm.feed(M.TrainerSeen("w1", old.job_id, True))
    assert len(farm.controls) == 2
    assert same(farm.feed(upload(old, "w1", states_for(old))), P.UploadReply(stored=True, reason="stale attempt: ignored"))
    farm.feed(fitness(old, "w1", 30, 0.001))
    assert all(n.best_test_error is None for n in farm.book.nets.values())
    assert same(farm.feed(upload(new, "w2", states_for(new))), P.UploadReply(stored=True))
    assert farm.book.finished


# ----------------------------------------------------------------------------------------------
# starts, refusals, losses
# ----------------------------------------------------------------------------------------------
def test_a_start_never_confirmed_is_retried_as_a_new_attempt() -> None:
    farm = Farm()
    farm.submit()
    job = farm.only_job()
    first = farm.start(job, "w1", accept=False)
    farm.feed(M.Placed(job.key, "w2"))  # the Executor's start timeout: placed again
    second = farm.assigns[-1]
    assert second.job_id != first.job_id and second.worker_id == "w2"
    assert same(farm.controls, [("w1", P.Control(job_id=first.job_id, action="kill", reason="start timed out"))])
    assert farm.feed(M.AssignAnswered(first.job_id, "w1", True)) is None  # a late answer for the old one
    assert not farm.events(E.NetStarted)


@pytest.mark.parametrize("busy", [True, False])
def test_a_refusal_requeues_the_job_at_no_cost(busy: bool) -> None:
    farm = Farm()
    farm.submit()
    job = farm.only_job()
    a = farm.start(job, "w1", accept=False)
    farm.feed(M.AssignAnswered(a.job_id, "w1", False, "owner is back", busy=busy))
    assert farm.executor[-1] == M.Refusal(job.key, "w1", busy)
    assert job.state == "waiting" and job.restarts == 0 and a.job_id not in job.attempts
    assert farm.events(E.NetQueued)[-1].reason == "w1 refused: owner is back"  # type: ignore[attr-defined]
    # nothing about the refused attempt counts from anyone now
    assert farm.feed(upload(a, "w1", states_for(a))).stored is False  # type: ignore[union-attr]


def test_a_worker_that_vanishes_before_taking_a_job_costs_it_no_restart() -> None:
    farm = Farm()
    farm.submit()
    job = farm.only_job()
    farm.start(job, "w1", accept=False)
    farm.feed(M.WorkerGone("w1", (job.key,)))
    assert job.restarts == 0 and job.state == "waiting" and not farm.events(E.NetFailed)
    assert isinstance(farm.executor[-1], M.Enqueue) and farm.executor[-1].front


def test_a_lost_job_restarts_from_its_latest_snapshot() -> None:
    farm = Farm()
    farm.submit()
    job = farm.only_job()
    a = farm.start(job, "w1")
    farm.feed(upload(a, "w1", states_for(a, finished=False, epoch=25), reason="snapshot"))
    farm.feed(M.TrainerSeen("w1", a.job_id, False), M.WorkerGone("w1", (job.key,)))
    assert (farm.events(E.NetFailed)[-1].epoch, job.resume_file) == (25, "ckpt-1")  # type: ignore[attr-defined]
    b = farm.start(job, "w2")
    assert b.resume_file == "ckpt-1"
    assert farm.events(E.NetStarted)[-1].from_epoch == [25, 25, 25]  # type: ignore[attr-defined]


def test_an_orphaned_trainer_hands_its_work_back_itself() -> None:
    """The worker vanished but its Trainer lives on: no restart until the Trainer releases."""
    farm = Farm()
    farm.submit()
    job = farm.only_job()
    a = farm.start(job, "w1")
    farm.feed(M.WorkerGone("w1", (job.key,)))
    assert job.restarts == 0 and job.state == "given"
    farm.feed(upload(a, "w1", states_for(a, finished=False, epoch=7), reason="release"))
    assert job.state == "waiting" and job.resume_file == "ckpt-1" and job.moved_from == "w1"
    b = farm.start(job, "w2")
    assert b.resume_file == "ckpt-1"
    assert farm.events(E.NetMoved)[-1].to_worker == "w2"  # type: ignore[attr-defined]


def test_nets_with_different_checkpoints_restart_as_separate_jobs() -> None:
    farm = Farm()
    farm.submit()
    job = farm.only_job()
    a = farm.start(job, "w1")
    one = states_for(a, finished=False, epoch=10)
    farm.feed(upload(a, "w1", (one[0], *states_for(a, epoch=10)[1:]), reason="snapshot"))  # two of them ended
    assert len(job.nets) == 1
    farm.feed(M.TrainerSeen("w1", a.job_id, False))
    assert len(farm.book.jobs) == 1 and job.resume_file == "ckpt-1"
    # and a job whose nets' resume points differ is split by checkpoint
    farm2 = Farm()
    farm2.submit()
    job2 = farm2.only_job()
    a2 = farm2.start(job2, "w1")
    n0, n1, n2 = job2.nets
    farm2.book.nets[n0].resume_file = "ckpt-x"
    farm2.book.nets[n1].resume_file = farm2.book.nets[n2].resume_file = "ckpt-y"
    farm2.feed(M.TrainerSeen("w1", a2.job_id, False))
    assert sorted(len(j.nets) for j in farm2.book.jobs.values()) == [1, 2]
    assert {j.resume_file for j in farm2.book.jobs.values()} == {"ckpt-x", "ckpt-y"}


def test_crashes_are_counted_when_the_report_comes_after_the_trainer_vanished() -> None:
    farm = Farm(max_crashes=2)
    farm.submit()
    job = farm.only_job()
    for attempt in range(2):
        a = farm.start(job, f"w{attempt}")
        farm.feed(M.TrainerSeen(a.worker_id, a.job_id, False))  # the token goes first ...
        farm.feed(M.JobFailedHeard(P.JobFailed(run_id=RUN, job_id=a.job_id, worker_id=a.worker_id,  # ... then the report
                                               reason="Trainer exited with status 1", last_epoch=0, exit_code=1)))
    assert job.crashes == 2 and job.state == "done"
    assert all(n.state == "failed" for n in farm.book.nets.values())
    assert {r.status for r in farm.results} == {"failed"} and farm.book.finished


def test_a_trainer_killed_by_a_signal_is_not_counted_as_a_crash() -> None:
    farm = Farm(max_crashes=1)
    farm.submit()
    job = farm.only_job()
    a = farm.start(job, "w1")
    farm.feed(M.JobFailedHeard(P.JobFailed(run_id=RUN, job_id=a.job_id, worker_id="w1",
                                           reason="Trainer exited with signal 9", last_epoch=3, exit_code=-9)))
    assert job.crashes == 0 and job.restarts == 1 and job.state == "waiting"


def test_too_many_restarts_fail_the_nets_and_restart_can_requeue_them() -> None:
    farm = Farm(max_restarts=1)
    farm.submit()
    job = farm.only_job()
    for w in ("w1", "w2"):
        a = farm.start(job, w)
        farm.feed(M.TrainerSeen(w, a.job_id, False))
    assert all(n.state == "failed" for n in farm.book.nets.values()) and farm.book.finished
    net = next(iter(farm.book.nets))
    reply = farm.feed(M.RestartAsked(P.Restart(net_id=net, run_id=RUN)))
    assert isinstance(reply, P.SimpleReply) and reply.ok
    assert farm.book.nets[net].state == "queued" and not farm.book.finished


def test_kill_before_start_and_while_running() -> None:
    farm = Farm()
    farm.submit()
    job = farm.only_job()
    first = job.nets[0]
    reply = farm.feed(M.KillAsked(P.Kill(net_id=first)))
    assert same(reply, P.SimpleReply(ok=True, message=f"{first} killed before it started"))
    assert farm.book.nets[first].state == "killed" and first not in job.nets
    a = farm.start(job, "w1")
    assert [n.net_id for n in a.nets] == job.nets
    second = job.nets[0]
    reply = farm.feed(M.KillAsked(P.Kill(net_id=second)))
    assert same(reply, P.SimpleReply(ok=True, message=f"stopping {second} on w1"))
    assert same(farm.controls[-1], ("w1", P.Control(job_id=a.job_id, action="stop_nets", net_ids=[second],
                                                 reason="killed by user")))
    assert same(farm.feed(M.KillAsked(P.Kill(net_id="nope"))), P.SimpleReply(ok=False, message="no net nope"))


# ----------------------------------------------------------------------------------------------
# data, store, recovery
# ----------------------------------------------------------------------------------------------
def test_data_that_cannot_be_made_fails_the_run_with_its_reason() -> None:
    farm = Farm()
    loaded = loads(DESCRIPTOR)
    farm.netmaker.handle(OpenRun(RUN, loaded))
    commands = farm.monitor.handle(M.RunOpened(RUN, loaded, created=0.0), now=0.0)
    made = farm.netmaker.handle(*[c for c in commands if isinstance(c, WantNets)])
    prepare = [c for c in farm.monitor.handle(*made, now=0.0) if isinstance(c, M.Prepare)]  # type: ignore[arg-type]
    farm.feed(M.DataPrepared(RUN, prepare[0].bundle_id, "shape mismatch"))
    assert farm.book.failed is not None and "shape mismatch" in farm.book.failed
    assert all(n.state == "failed" for n in farm.book.nets.values())
    assert farm.events(E.RunFinished)[-1].outcome == "failed"  # type: ignore[attr-defined]


def test_nets_that_cannot_be_made_fail_the_run_with_its_reason() -> None:
    """The NetMaker says the run is broken (its nets cannot be made, every time it is told the run
    again): the run ends failed, running work is killed, and its status says why; it does not
    wait for nets forever."""
    farm = Farm()
    farm.submit()
    a = farm.start(farm.only_job(), "w1")
    out = farm.monitor.handle(M.RunBroken(RUN, "the NetMaker cannot make its nets: choice does not fit"), now=1.0)
    assert any(isinstance(c, M.SendControl) and c.control.action == "kill" and c.control.job_id == a.job_id
               for c in out)
    assert farm.book.failed is not None and "does not fit" in farm.book.failed
    assert all(n.state == "failed" for n in farm.book.nets.values())
    runs, _, _ = farm.monitor.status(P.StatusRequest())
    assert [(r.state, "does not fit" in r.message) for r in runs] == [("failed", True)]
    assert farm.monitor.handle(M.RunBroken(RUN, "again"), now=2.0) == []  # ended: told twice changes nothing
    assert farm.book.failed is not None and "does not fit" in farm.book.failed


def test_a_store_that_cannot_be_written_pauses_the_run_and_refuses_uploads() -> None:
    farm = Farm()
    farm.submit()
    a = farm.start(farm.only_job(), "w1")
    farm.broken_store = "No space left on device"
    farm.feed(upload(a, "w1", states_for(a)))
    assert RUN in farm.monitor.paused and RUN not in farm.monitor.runs and farm.forgotten == [RUN]
    reply = farm.feed(upload(a, "w1", states_for(a)))
    assert same(reply, P.UploadReply(stored=False, reason=f"run {RUN} is paused: No space left on device"))
    runs, _, _ = farm.monitor.status(P.StatusRequest())
    assert [(r.state, r.message) for r in runs] == [("paused", "No space left on device")]


def test_a_recovered_run_adopts_live_trainers_and_requeues_the_rest() -> None:
    farm = Farm()
    farm.submit(DESCRIPTOR.replace("hidden: [2, 4, 8]", "hidden: [2, 4, 8]\n    repeats: 2") + "max_bundle: 3\n")
    jobs = list(farm.book.jobs.values())
    assert len(jobs) == 2
    a = farm.start(jobs[0], "w1")
    farm.feed(upload(a, "w1", states_for(a, finished=False, epoch=5), reason="snapshot"))
    b = farm.start(jobs[1], "w2")
    record = RunState.fold(farm.log)
    # a new coordinator: the NetMaker re-makes the recorded choices, the Monitor reads the record
    again = Farm()
    loaded = loads(farm.book.loaded.text) if hasattr(farm.book.loaded, "text") else farm.book.loaded
    chosen = [c for e in farm.events(E.NetsChosen) for c in e.nets]  # type: ignore[attr-defined]
    choices = tuple(farm.book.nets[c.net_id].made.choice for c in chosen)
    batches = tuple(tuple(c.net_id for c in e.nets) for e in farm.events(E.NetsChosen))  # type: ignore[attr-defined]
    made, original = Maker(loaded).remake(choices, batches)
    assert {m.net_id: original[m.net_id].bundle_id for m in made} == \
        {n: farm.book.nets[n].job for n in farm.book.nets}  # the same bundles, as first made
    again.netmaker.handle(ResumeRun(RUN, loaded, choices))
    again.feed(M.RunRecovered(RUN, loaded, 0.0, 2, tuple(made), original, dict(record.nets),
                              frozenset({("w2", b.job_id)})))
    adopted = again.book.jobs[jobs[1].bundle_id]
    assert (adopted.state, adopted.worker, adopted.job_id) == ("given", "w2", b.job_id)
    requeued = again.book.jobs[jobs[0].bundle_id]
    assert requeued.state == "waiting" and requeued.resume_file == "ckpt-1" and requeued.attempt == 1000
    assert again.events(E.NetRestarted)[-1].reason == "coordinator restarted"  # type: ignore[attr-defined]
    # the adopted Trainer's result counts, and so does the restarted job's
    assert same(again.feed(upload(b, "w2", states_for(b))), P.UploadReply(stored=True))
    c = again.start(requeued, "w3")
    assert same(again.feed(upload(c, "w3", states_for(c))), P.UploadReply(stored=True))
    assert again.book.finished


def test_status_shows_nets_worth_a_look_first() -> None:
    farm = Farm()
    farm.submit()
    a = farm.start(farm.only_job(), "w1")
    farm.feed(fitness(a, "w1", 3, 0.4))
    runs, values, total = farm.monitor.status(P.StatusRequest(limit=2))
    nets = [P.NetRow(**dict(zip(M.NET_ROW_FIELDS, v))) for v in values]
    assert total == 3 and len(nets) == 2 and all(n.state == "running" for n in nets)
    assert runs[0].running == 3 and runs[0].best_test_error == 0.4


def test_the_status_reply_made_straight_from_values_is_the_reply_the_models_make() -> None:
    from angel.monitor_view import status_json, worker_rows

    def models(values: list[M.NetValues]) -> list[P.NetRow]:  # the rows as the models make them, field by field
        return [P.NetRow(net_id=i, run_id=r, stage=s, state=st, epoch=e, best_test_error=b, best_epoch=be,
                         test_error=t, worker=w, updated=u, moves=m, fitness=f)
                for i, r, s, st, e, b, be, t, w, u, m, f in values]

    farm = Farm()
    farm.submit()
    a = farm.start(farm.only_job(), "w1")
    farm.feed(fitness(a, "w1", 3, 0.4))
    runs, values, total = farm.monitor.status(P.StatusRequest())
    values = [*values, ("n-odd", RUN, "s", "failed", 0, None, None, math.inf, "w\"1", None, 2,
                        {"classification_error": 12.5})]
    head = P.StatusReply(coordinator={"pid": 1, "host": 'h"ost'}, runs=runs, workers=[], nets=[], nets_total=total)
    job = P.JobInfo(job_id="j~1", run_id=RUN, pid=7, epoch=3, nets=2, started=1.5, threads=2, device="cuda:0")
    gpu = [P.DeviceSlot(device="cpu", speed=1e6, slots=2), P.DeviceSlot(device="cuda:0", speed=3e7, slots=1, memory=8 << 30)]
    workers = worker_rows([P.WorkerStatus(worker_id=w, host="h", pid=1, slots=2, speed=1e6, available=w == "w1",
                                          reason="" if w == "w1" else "owner back", jobs=[job] if w == "w1" else [],
                                          devices=gpu if w == "w1" else [])
                           for w in ("w1", "w2")], {"w1": 12.5})
    wire = status_json(head, workers, values)
    slow = head.model_copy(update={"workers": [P.WorkerRow(**w) for w in workers],
                                   "nets": models(values)}).model_dump_json()
    assert M.NET_ROW_FIELDS == tuple(P.NetRow.model_fields) and tuple(workers[0]) == tuple(P.WorkerRow.model_fields)
    assert workers[0]["job_threads"] == {"j~1": 2} and workers[0]["seen"] == 12.5
    assert workers[0]["job_devices"] == {"j~1": "cuda:0"} and workers[1]["devices"] == []
    assert json.loads(wire, parse_constant=lambda c: pytest.fail(f"{c} is not JSON")) == json.loads(slow)
    assert P.StatusReply.model_validate_json(wire) == P.StatusReply.model_validate_json(slow)
    from rich.console import Console

    from angel.tables import status_tables

    out = Console(record=True, width=250)
    for t in status_tables(P.StatusReply.model_validate_json(wire)):
        out.print(t)
    text = out.export_text()
    assert "cpu 1.0 x2, cuda:0 30.0 x1" in text and "j~1 (cuda:0) (2 thr.)" in text


# ----------------------------------------------------------------------------------------------
# the NetMaker alone
# ----------------------------------------------------------------------------------------------
def test_the_netmaker_makes_what_it_is_asked_for_and_says_when_a_run_is_done() -> None:
    nm = NetMakerState()
    nm.handle(OpenRun(RUN, loads(DESCRIPTOR)))
    (made,) = nm.handle(WantNets(RUN, 2))
    assert len(made.made) == 2 and sum(len(b.nets) for b in made.bundles) == 2  # type: ignore[union-attr]
    assert nm.handle(WantNets(RUN, 0)) == []  # two pending
    (more,) = nm.handle(WantNets(RUN, 5))
    assert len(more.made) == 1  # type: ignore[union-attr]
    every = made.made + more.made  # type: ignore[union-attr]
    assert nm.handle(NetsEnded(RUN, tuple(ChoiceResult(m.choice, fitness={"sse": 1.0}) for m in every[:2]))) == []
    assert nm.handle(WantNets(RUN, 5)) == []
    (done,) = nm.handle(NetsEnded(RUN, (ChoiceResult(every[2].choice, fitness={"sse": 1.0}),)), WantNets(RUN, 5))
    assert done.run_id == RUN and type(done).__name__ == "RunDone"
    assert nm.handle(NetsReopened(RUN, (every[0].choice,)), WantNets(RUN, 5)) == []  # pending again


def test_the_netmaker_waits_for_room_for_a_whole_bundle_while_nets_train() -> None:
    """The cap's room opens one ended net at a time: used at once, every net of the stage after
    the first bundle would train in a bundle of its own."""
    nm = NetMakerState()
    nm.handle(OpenRun(RUN, loads(DESCRIPTOR.replace("hidden: [2, 4, 8]", "hidden: {from: 1, to: 10}")
                                 .replace("data:\n", "concurrency: 4\nmax_bundle: 4\ndata:\n", 1))))

    def ended(*nets: MadeNet) -> NetsEnded:
        return NetsEnded(RUN, tuple(ChoiceResult(m.choice, fitness={"sse": 1.0}) for m in nets))

    (first,) = nm.handle(WantNets(RUN, 4))
    assert isinstance(first, NetsMade) and [len(b.nets) for b in first.bundles] == [4]
    assert nm.handle(ended(first.made[0]), WantNets(RUN, 1)) == []  # three still train: wait
    assert nm.handle(ended(*first.made[1:3]), WantNets(RUN, 3)) == []
    (second,) = nm.handle(ended(first.made[3]), WantNets(RUN, 4))
    assert isinstance(second, NetsMade) and [len(b.nets) for b in second.bundles] == [4]
    (third,) = nm.handle(ended(*second.made[:3]), WantNets(RUN, 3))  # the stage's last two: no more to wait for
    assert isinstance(third, NetsMade) and [len(b.nets) for b in third.bundles] == [2]
    alone = NetMakerState()  # nothing training: whatever room there is, is used
    alone.handle(OpenRun(RUN, loads(DESCRIPTOR)))
    (one,) = alone.handle(WantNets(RUN, 1))
    assert isinstance(one, NetsMade) and len(one.made) == 1


def test_a_placement_that_crossed_the_jobs_end_is_withdrawn() -> None:
    """The Executor decided to place a job just as it ended (its order to forget it was on the wire)."""
    farm = Farm()
    farm.submit()
    job = farm.only_job()
    a = farm.start(job, "w1")
    farm.feed(upload(a, "w1", states_for(a)))
    assert job.state == "done"
    sent = len(farm.assigns)
    farm.feed(M.Placed(job.key, "w2"))
    assert len(farm.assigns) == sent and farm.executor[-1] == M.Unplace(job.key)
    assert all(n.state == "finished" for n in farm.book.nets.values())


def test_the_netmaker_sends_a_lost_batch_again_and_the_monitor_keeps_each_net_once() -> None:
    nm = NetMakerState()
    nm.handle(OpenRun(RUN, loads(DESCRIPTOR)))
    (first,) = nm.handle(WantNets(RUN, 2, chosen=0, results=0))
    assert isinstance(first, NetsMade) and len(first.made) == 2
    # the answer was lost: the Monitor still holds none and asks again with the same room
    again = nm.handle(WantNets(RUN, 2, chosen=0, results=0))
    assert again == [first]  # the same nets, none more (they fill the room)
    farm = Farm()  # its Monitor alone: what it asks for goes nowhere here

    def feed(*events: M.MonitorEvent) -> None:
        farm._do([c for c in farm.monitor.handle(*events, now=0.0) if not isinstance(c, WantNets)])

    feed(M.RunOpened(RUN, loads(DESCRIPTOR), created=0.0))
    feed(first)
    feed(*again)  # a duplicate arriving late changes nothing
    assert len(farm.book.nets) == 2 and len(farm.book.jobs) == len(first.bundles)
    assert len(farm.events(E.NetsChosen)) == 1
    # once the Monitor holds both, a want makes the third; the run is not done while it is unheld
    (third,) = nm.handle(WantNets(RUN, 5, chosen=2, results=0))
    assert isinstance(third, NetsMade) and len(third.made) == 1
    every = first.made + third.made
    nm.handle(NetsEnded(RUN, tuple(ChoiceResult(m.choice, fitness={"sse": 1.0}) for m in every)))
    assert nm.handle(WantNets(RUN, 5, chosen=2, results=3)) == [third]  # lost too: sent again, not done
    assert nm.handle(WantNets(RUN, 5, chosen=3, results=3)) == [RunDone(RUN)]


def test_a_netmaker_that_missed_results_or_never_heard_of_a_run_asks_for_it_again() -> None:
    nm = NetMakerState()
    assert nm.handle(WantNets(RUN, 2, chosen=0, results=0)) == [ResyncAsked(RUN)]
    loaded = loads(DESCRIPTOR)
    nm.handle(OpenRun(RUN, loaded))
    (made,) = nm.handle(WantNets(RUN, 3, chosen=0, results=0))
    assert isinstance(made, NetsMade)
    nm.handle(NetsEnded(RUN, (ChoiceResult(made.made[0].choice, fitness={"sse": 1.0}),)))
    assert nm.handle(WantNets(RUN, 0, chosen=3, results=2)) == [ResyncAsked(RUN)]  # one result never came
    # told again, as the record has it: it goes on from there (a result told twice counts once)
    results = tuple(ChoiceResult(m.choice, fitness={"sse": 1.0}) for m in made.made[:2])
    nm.handle(ResumeRun(RUN, loaded, tuple(m.choice for m in made.made), results), NetsEnded(RUN, results[:1]))
    assert nm.handle(WantNets(RUN, 0, chosen=3, results=2)) == []
    nm.handle(NetsReopened(RUN, (made.made[0].choice, made.made[2].choice)))  # only one of them had a result
    assert nm.handle(WantNets(RUN, 0, chosen=3, results=1)) == []


def test_made_nets_cross_the_wire_as_choices_and_come_back_the_same() -> None:
    from angel.netmaker.wire import made_from_wire, made_to_wire, result_from_wire, result_to_wire

    loaded = loads(DESCRIPTOR.replace("hidden: [2, 4, 8]", "hidden: [2, 4, 8]\n    repeats: 2") + "max_bundle: 4\n")
    nm = NetMakerState()
    nm.handle(OpenRun(RUN, loaded))
    (made,) = nm.handle(WantNets(RUN, 6))
    assert isinstance(made, NetsMade) and len(made.bundles) == 2
    wire = P.Made.model_validate_json(made_to_wire(made, seq=7).model_dump_json())
    assert wire.seq == 7 and made_from_wire(wire, Maker(loaded)) == made
    r = ChoiceResult(made.made[0].choice, status="finished", fitness={"sse": 0.5, "classification_error": float("inf")},
                     best_epoch=3, epochs=10, weight_adjustments=99, reason="")
    back = result_from_wire(P.ToldResult.model_validate_json(result_to_wire(r).model_dump_json()))
    assert back == r
    bad = wire.model_copy(update={"bundles": wire.bundles[:1]})  # a net in no bundle
    with pytest.raises(ValueError):
        made_from_wire(bad, Maker(loaded))


def test_a_resume_longer_than_one_message_arrives_whole(monkeypatch: pytest.MonkeyPatch) -> None:
    """A record of more choices than one ask carries follows its resume as chosen asks; the
    NetMaker holds all of them before it answers the next want (it took only the first part)."""
    from angel.netmaker.state import choice_to_json
    from angel.netmaker_server import NetMakerServer, NetMakerSettings

    loaded = loads(DESCRIPTOR)
    nm = NetMakerState()
    nm.handle(OpenRun(RUN, loaded))
    (made,) = nm.handle(WantNets(RUN, 3))
    assert isinstance(made, NetsMade) and len(made.made) == 3
    choices = [choice_to_json(m.choice) for m in made.made]
    server = object.__new__(NetMakerServer)  # its asks alone: no bus
    server.s, server.state, server._resuming, server._out, server.made = NetMakerSettings(connect=()), NetMakerState(), {}, [], 0
    monkeypatch.setattr(P, "MAX_CHOICES_PER_ASK", 2)
    text = P.RunText(descriptor=DESCRIPTOR)
    for ask in (P.Ask(op="resume", run_id=RUN, run=text, choices=choices[:2]),
                P.Ask(op="chosen", run_id=RUN, choices=choices[2:]),
                P.Ask(op="want", run_id=RUN, seq=4, room=5, chosen=3, told=0)):
        server._ask(ask)
    assert server._out == [P.Made(op="made", run_id=RUN, seq=4)]  # all three held: nothing more to make
    assert len(server.state.history(RUN)) == 3


def test_the_monitor_summarises_how_long_timed_messages_waited() -> None:
    from angel.monitor_view import LAG_WINDOW, QueueWaits

    w = QueueWaits()
    assert w.summary(100.0) == {}
    for i in range(100):  # waits of 0..99 ms, handled over one second
        w.add("fitness", queued=100.0 + i / 100 - i / 1000, now=100.0 + i / 100)
    s = w.summary(101.0)
    assert s["fitness_max"] == pytest.approx(99.0) and s["fitness_p50"] == pytest.approx(50.0)
    assert s["fitness_p95"] == pytest.approx(95.0) and "report_p95" not in s
    assert w.summary(101.5) is s  # at most once a second
    w.add("report", queued=110.0, now=110.0 + 0.25)
    later = w.summary(101.0 + LAG_WINDOW + 1.5)
    assert "fitness_p95" not in later and later["report_max"] == pytest.approx(250.0)


def test_status_says_progress_in_weight_adjustments_by_stage() -> None:
    """Nets of a bundle progress together: counting ended nets would say 0 until the bundle ends,
    so the run row counts weight adjustments (connections x epochs) done of those planned."""
    farm = Farm()
    farm.submit()
    nets = list(farm.book.nets.values())
    planned = sum(n.made.spec.connections * n.made.job.config.max_epochs for n in nets)
    (row,), _, _ = farm.monitor.status(P.StatusRequest())
    assert (row.work_done, row.work_planned) == (0, planned) and list(row.stages) == [nets[0].made.stage]
    a = farm.start(farm.only_job(), "w1")
    farm.feed(fitness(a, "w1", 5, 0.5))
    (row,), _, _ = farm.monitor.status(P.StatusRequest())
    assert row.done == 0 and row.work_done == sum(n.made.spec.connections * 5 for n in nets)
    farm.feed(upload(a, "w1", states_for(a)))
    (row,), _, _ = farm.monitor.status(P.StatusRequest())
    assert row.work_done == row.work_planned == planned and row.stages == {nets[0].made.stage: [planned, planned]}


def test_the_run_tallies_follow_every_change_of_state_and_epoch() -> None:
    """The live count and the work done are kept as nets change, not counted per status: checked
    against a recount after random changes (epochs past the cap, ends, restarts)."""
    import random

    from angel.monitor._tables import LIVE, LiveTally, NetEntry

    farm = Farm()
    farm.submit()
    made = [n.made for n in farm.book.nets.values()]
    tally = LiveTally()
    nets = [NetEntry(made[i % len(made)], tally=tally) for i in range(60)]
    rnd = random.Random(20261218)
    for _ in range(5000):
        n = rnd.choice(nets)
        if rnd.random() < 0.7:
            n.epoch = rnd.randint(0, 2 * n.cap)
        else:
            n.state = rnd.choice(["queued", "running", "finished", "stopped", "diverged", "killed", "failed"])
    assert tally.live == sum(n.state in LIVE for n in nets)
    done = sum(n.work()[0] for n in nets)
    assert [sum(w[0] for w in tally.work.values()), sum(w[1] for w in tally.work.values())] == [
        done, sum(n.work()[1] for n in nets)]


def test_the_run_keeps_its_counts_and_best_net_as_nets_change() -> None:
    """`angel status` reads each run's state counts and best net from tallies, not a pass over
    its nets: checked against a recount after each of many random changes (errors that rise,
    are cleared by a restart, tie)."""
    import random

    farm = Farm()
    farm.submit(DESCRIPTOR.replace("hidden: [2, 4, 8]", "hidden: [2, 4, 8]\n    repeats: 4"))
    book = farm.book
    nets = list(book.nets.values())
    assert len(nets) == 12
    rnd = random.Random(20261218)
    for _ in range(3000):
        n = rnd.choice(nets)
        if rnd.random() < 0.5:
            n.best_test_error = rnd.choice([None, 0.5, 0.25, rnd.random()])
        else:
            n.state = rnd.choice(["queued", "running", "finished", "stopped", "failed"])
        recount: dict[str, int] = {}
        for m in nets:
            recount[m.state] = recount.get(m.state, 0) + 1
        assert book.counts() == recount
        errors = [(m.best_test_error, m.made.net_id) for m in nets if m.best_test_error is not None]
        first = min(errors, key=lambda e: e[0]) if errors else None  # min keeps the first of a tie
        assert book.best() == first


# ----------------------------------------------------------------------------------------------
# a validation set: what a net is selected and ranked on
# ----------------------------------------------------------------------------------------------
def test_a_net_with_a_validation_set_is_told_and_recorded_by_its_validation_error() -> None:
    from dataclasses import replace as dc_replace

    from angel.netmaker.wire import result_from_wire
    from angel.netmaker_link import told

    farm = Farm()
    farm.submit()
    a = farm.start(farm.only_job(), "w1")
    states = tuple(dc_replace(s, validation_error=[2.0] * 20, best_validation_error=0.5 + i)
                   for i, s in enumerate(states_for(a, error=0.25)))
    farm.feed(upload(a, "w1", states))
    (finished,) = farm.events(E.NetFinished)
    results = {r.net_id: r for r in finished.results}  # type: ignore[attr-defined]
    assert [(r.best_test_error, r.best_validation_error) for r in results.values()] == [(0.25, 0.5), (0.25, 1.5),
                                                                                     (0.25, 2.5)]
    state = RunState(RUN)
    for e in farm.log:
        state.apply(e)
    assert {n: r.best_validation_error for n, r in state.nets.items()} == {n: r.best_validation_error
                                                                          for n, r in results.items()}
    ended = [e for e in state.judgements if e[0] == "ended"]
    assert sorted(v for _, ((_, _, v),) in ended) == [0.5, 1.5, 2.5]  # a pruner resumed ranks them the same
    # the chooser learns the validation error as the net's sse; without a validation set, the test error
    [e] = [M.EndedNet.of(farm.book.nets[states[0].net_id].made, states[0])]
    assert e.best_validation_error == 0.5 and e.selection_error == 0.5
    assert result_from_wire(told(e)).fitness == {"sse": 0.5}
    plain = M.EndedNet.of(e.made, states_for(a, error=0.25)[0])
    assert plain.best_validation_error is None and result_from_wire(told(plain)).fitness == {"sse": 0.25}



def test_the_routines_a_trainer_follows_show_in_status_with_their_latest_test_values() -> None:
    farm = Farm()
    farm.submit()
    a = farm.start(farm.only_job(), "w1")
    ids = [n.net_id for n in a.nets]
    for epoch, ce in ((1, 40.0), (2, 30.0)):
        farm.feed(M.FitnessHeard(P.FitnessReport(
            run_id=a.run_id, job_id=a.job_id, worker_id="w1", net_ids=ids, epoch=epoch, epochs=[epoch] * len(ids),
            train_error=[1.0] * len(ids), test_error=[0.5] * len(ids),
            curves={"classification_error:test": [ce] * len(ids), "classification_error:validation": [1.0] * len(ids)})))
    farm.feed(fitness(a, "w1", 3, 0.4))  # an epoch without curves leaves the last values shown
    _, values, _ = farm.monitor.status(P.StatusRequest())
    shown = {v[0]: dict(zip(M.NET_ROW_FIELDS, v)) for v in values}
    assert all(shown[i]["fitness"] == {"classification_error": 30.0} for i in ids)
    with pytest.raises(ValueError):  # a curve not aligned with the nets is refused at the door
        P.FitnessReport(run_id=a.run_id, job_id=a.job_id, worker_id="w1", net_ids=ids, epoch=4, epochs=[4] * len(ids),
                        train_error=[1.0] * len(ids), test_error=None, curves={"classification_error:test": [1.0]})
