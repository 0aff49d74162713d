"""The Monitor's state machine: :class:`MonitorState` (see :mod:`angel.monitor` for its contract)."""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable
from typing import Literal

from angel import events as E
from angel import protocol as P
from angel.monitor._messages import (
    Adopt,
    Advance,
    AssignAnswered,
    CheckpointStored,
    Command,
    DataPrepared,
    Ended,
    EndedNet,
    Enqueue,
    FitnessHeard,
    Flush,
    ForgetRun,
    JobFailedHeard,
    KillAsked,
    Log,
    MonitorEvent,
    Note,
    Placed,
    Prepare,
    Progress,
    Refusal,
    Refused,
    ReleaseAsked,
    Reply,
    RestartAsked,
    ResumeFailed,
    RunOpened,
    RunPaused,
    RunRecovered,
    SendAssign,
    SendControl,
    Started,
    StoreCheckpoint,
    TrainerSeen,
    Unplace,
    RunBroken,
    Unresumable,
    UploadHeard,
    WorkerGone,
    WorkerListed,
)
from angel.monitor._tables import (
    LIVE,
    FITNESS_ROWS_PER_EVENT,
    Attempt,
    JobEntry,
    NetEntry,
    Paused,
    RunBook,
    Voice,
    attempt_of,
    job_key,
)
from angel.netmaker.state import NetsMade, NetsReopened, RunDone, WantNets, choice_to_json
from angel.outcomes import OK
from angel.pruning import Judge, Verdict, replay
from angel.ranking import new_best, repeat_value, selection_error
from angel.store import NetPhase
from mammoth_core.fitness import CURVES
from mammoth_core.job import config_record
from mammoth_core.summary import NetSummary

__all__ = ["MonitorState", "NET_ROW_FIELDS", "NetValues"]

_PURPOSE: dict[str, Literal["snapshot", "pause", "best"]] = {
    "snapshot": "snapshot", "release": "pause", "requested": "pause", "result": "best"}




# ----------------------------------------------------------------------------------------------
# the state machine
# ----------------------------------------------------------------------------------------------
NetValues = tuple[str, str, str, str, int, float | None, int | None, float | None, str | None, float | None, int,
                  dict[str, float] | None]
NET_ROW_FIELDS = ("net_id", "run_id", "stage", "state", "epoch", "best_test_error", "best_epoch", "test_error",
                  "worker", "updated", "moves", "fitness")  # what each of NetValues is: protocol.NetRow's fields, in order


PRUNE_AGAIN_S = 5.0  # a pruned net still heard training this long after its Trainer was told: tell it again


class MonitorState:
    """Every run's nets and jobs. See the module's contract."""

    def __init__(self, *, max_restarts: int = 10, max_crashes: int = 3) -> None:
        self.max_restarts = max_restarts  # per job, for Trainers that die (a crashing bug gives up sooner)
        self.max_crashes = max_crashes  # Trainer exits with an error code (not a signal): likely a bug
        self.runs: dict[str, RunBook] = {}
        self.jobs: dict[str, tuple[str, str]] = {}  # job key -> (run id, bundle id)
        self.paused: dict[str, Paused] = {}  # runs whose store failed, until it can be written again
        self.unresumable: dict[str, str] = {}  # runs this start could not resume -> why (shown as failed)
        self.trainers: set[tuple[str, str]] = set()  # (worker, job id) alive
        self._killed: dict[tuple[str, str], float] = {}  # (worker, superseded attempt) -> when told to kill it
        self._prune_sent: dict[tuple[str, str], float] = {}  # (attempt, net) -> when told to prune it
        self._out: list[Command] = []
        self.now = 0.0

    def handle(self, *events: MonitorEvent, now: float) -> list[Command]:
        self.now = now
        for ev in events:
            getattr(self, f"_on_{type(ev).__name__}")(ev)
        out, self._out = self._out, []
        return out

    # -- queries -------------------------------------------------------------------------------
    def job(self, key: str) -> tuple[RunBook, JobEntry] | None:
        """The job of a key ``<run id>.<bundle id>`` (a job id without its ``~attempt``)."""
        ref = self.jobs.get(key)
        if ref is None:
            return None
        book = self.runs.get(ref[0])
        job = book.jobs.get(ref[1]) if book is not None else None
        return None if book is None or job is None else (book, job)

    def status(self, msg: P.StatusRequest) -> tuple[list[P.RunRow], list[NetValues], int]:
        """The runs (paused and unresumable ones too) and the nets worth a look (their values, in
        the order of :data:`NET_ROW_FIELDS`: copying them is all that must happen while the tables
        hold still; the rows are made elsewhere, ``monitor_view.status_json``), with their total."""
        runs: list[P.RunRow] = []
        rows: list[tuple[RunBook, NetEntry]] = []
        shown = [(b, None) for b in self.runs.values()] + [(p.book, p.why) for p in self.paused.values()]
        for book, why in shown:
            if msg.run_id is not None and book.run_id != msg.run_id:
                continue
            held = book.counts()  # kept as nets change: no pass over them unless rows are asked for
            counts = {k: held.get(k, 0) for k in ("running", "queued", "failed")}
            counts["done"] = len(book.nets) - sum(counts.values())
            best = book.best()
            stages = book.work()
            if msg.nets:
                rows += [(book, n) for n in book.nets.values()]
            state = ("paused" if why is not None else "failed" if book.failed is not None
                     else "finished" if book.finished else "running")
            runs.append(P.RunRow(run_id=book.run_id, name=book.loaded.name, state=state,
                                 message=why or book.failed or "", nets=len(book.nets), done=counts["done"],
                                 running=counts["running"], queued=counts["queued"], failed=counts["failed"],
                                 best=best[1] if best else None, best_test_error=best[0] if best else None,
                                 created=book.created, pruned=held.get("pruned", 0),
                                 work_done=sum(w[0] for w in stages.values()),
                                 work_planned=sum(w[1] for w in stages.values()), stages=stages))
        for run_id, why in self.unresumable.items():
            if msg.run_id is None or msg.run_id == run_id:
                runs.append(P.RunRow(run_id=run_id, name="", state="failed", message=why, nets=0, done=0, running=0,
                                     queued=0, failed=0, best=None, best_test_error=None, created=0.0))
        total = len(rows)
        if msg.limit is not None and total > msg.limit:  # the rows worth a look, in O(nets log limit)
            rows = heapq.nsmallest(msg.limit, rows, key=lambda r: (r[1].state != "running", -(r[1].updated or 0.0)))
        nets: list[NetValues] = [(n.made.net_id, b.run_id, n.made.stage, n.state, n.epoch, n.best_test_error, n.best_epoch,
                                  n.test_error, n.worker, n.updated, n.moves, n.fitness) for b, n in rows]
        return runs, nets, total

    def preparing_jobs(self) -> int:
        return sum(1 for b in self.runs.values() for j in b.jobs.values() if j.preparing and j.state != "done")

    # -- small helpers -------------------------------------------------------------------------
    def _log(self, book: RunBook, event: E.Event) -> None:
        self._out.append(Log(book.run_id, event))

    def _hear(self, what: str, job_id: str, sender: str) -> tuple[RunBook, JobEntry, Voice] | None:
        """The job a message is about and who speaks about it (a stranger is refused); None when
        the job is not one of this Monitor's."""
        found = self.job(job_id.rpartition("~")[0])
        if found is None:
            return None
        book, job = found
        voice = job.voice(job_id, sender)
        if voice is Voice.STRANGER:
            self._out.append(Refused(what, sender, f"{job_id} was not given to it"))
        return book, job, voice

    def _control(self, worker: str, job_id: str, action: Literal["kill", "release", "stop_nets", "prune_nets"], reason: str,
                 net_ids: list[str] | None = None) -> None:
        self._out.append(SendControl(worker, P.Control(job_id=job_id, action=action, reason=reason,
                                                       net_ids=net_ids or [])))

    @staticmethod
    def work_left(book: RunBook, job: JobEntry) -> float:
        return float(sum(book.nets[n].made.spec.connections * max(0, book.nets[n].made.job.config.max_epochs
                                                                   - book.nets[n].epoch) for n in job.nets))

    def _queue(self, book: RunBook, job: JobEntry) -> None:
        """Back to the front of the Executor's queue (once its data is ready: see DataPrepared)."""
        if not job.preparing:
            self._out.append(Enqueue(job.key, self.work_left(book, job), True, job.data_hash))

    def _job_done(self, job: JobEntry) -> None:
        job.state = "done"
        self._out.append(Unplace(job.key))

    def _kill_attempt(self, job: JobEntry, reason: str = "superseded") -> None:
        """Tell the worker running the job's current attempt to kill it."""
        if job.worker:
            self._control(job.worker, job.job_id, "kill", reason)

    def _kill_if_superseded(self, wid: str, job_id: str) -> None:
        """An attempt given up on (its machine hung, its start timed out) that is alive after all
        holds a slot and would train nets that run elsewhere now: tell its worker to kill it (at
        most every 10 s, as statuses keep listing it until it is gone)."""
        found = self.job(job_id.rpartition("~")[0])
        if (found is None or attempt_of(job_id) >= found[1].attempt
                or self.now - self._killed.get((wid, job_id), -1e18) < 10):
            return
        if len(self._killed) > 10_000:
            self._killed.clear()
        self._killed[(wid, job_id)] = self.now
        self._control(wid, job_id, "kill", "superseded")

    # -- runs ----------------------------------------------------------------------------------
    def _on_RunOpened(self, ev: RunOpened) -> None:
        self.runs[ev.run_id] = RunBook(ev.run_id, ev.loaded, ev.created, ev.segment)
        self.paused.pop(ev.run_id, None)
        self._out.append(WantNets(ev.run_id, ev.loaded.descriptor.concurrency))

    def _on_Advance(self, _: Advance) -> None:
        for book in self.runs.values():
            self._advance(book)

    def _advance(self, book: RunBook) -> None:
        if not book.finished:
            self._out.append(WantNets(book.run_id, book.loaded.descriptor.concurrency - book.live()))

    def _on_NetsMade(self, ev: NetsMade) -> None:
        """New nets: recorded (in the order made) and queued bundle by bundle. Nets it holds
        already are left out (a NetMaker sends a batch again when it cannot know it arrived)."""
        book = self.runs.get(ev.run_id)
        if book is None or book.finished:
            return
        made = [m for m in ev.made if m.net_id not in book.nets]
        if not made:
            return
        self._log(book, E.NetsChosen(run_id=book.run_id, chooser=ev.chooser, nets=[
            E.ChosenNet(net_id=m.net_id, spec=E.NetSpec(layers=list(m.spec.layers), activations=list(m.spec.activations),
                                                       fields=[[list(r) for r in f] for f in m.spec.fields]),
                        seed=m.job.seed, stage=m.stage_index,
                        hyperparameters={"choice": choice_to_json(m.choice), "stage_name": m.stage,
                                         "learning_rate": m.job.config.learning_rate,
                                         "momentum": m.job.config.momentum},
                        parents=[w.net_id for w in m.choice.winners]) for m in made]))
        new = {m.net_id for m in made}
        for m in made:
            book.add(m)
        for bundle in ev.bundles:
            entries = [book.nets[m.net_id] for m in bundle.nets if m.net_id in new]
            if entries:
                self._new_job(book, entries, None, bundle_id=bundle.bundle_id)

    def _on_RunDone(self, ev: RunDone) -> None:
        book = self.runs.get(ev.run_id)
        if book is None or book.finished or book.live():
            return
        book.finished = True
        self._log(book, E.RunFinished(run_id=book.run_id, reason="every chosen net has a result"))
        self._out += [Flush(book.run_id), Note("info", f"run {book.run_id} finished")]

    def _fail_run(self, book: RunBook, reason: str) -> None:
        """The run cannot go on (its data is bad): its work stops, its unfinished nets fail, and
        the run ends as failed with ``reason``. Other runs go on."""
        self._out.append(Note("error", f"run {book.run_id} failed: {reason}"))
        for job in book.jobs.values():
            if job.state == "given":
                self._kill_attempt(job, "its run failed")
            if job.state != "done":
                left = [n for n in job.nets if book.nets[n].state in LIVE]
                if left:
                    self._log(book, E.NetFailed(run_id=book.run_id, net_ids=left, reason=reason, worker_id="",
                                                bundle_id=job.bundle_id))
                    for n in left:
                        book.nets[n].state = "failed"
                self._job_done(job)
        book.failed, book.finished = reason, True
        self._log(book, E.RunFinished(run_id=book.run_id, reason=reason, outcome="failed"))
        self._out.append(Flush(book.run_id))

    def _forget(self, book: RunBook) -> None:
        """Stop tracking a run (paused, or it cannot be resumed)."""
        self.runs.pop(book.run_id, None)
        for job in book.jobs.values():
            self.jobs.pop(job.key, None)
            self._out.append(Unplace(job.key))
        self._out.append(ForgetRun(book.run_id))

    def _on_RunPaused(self, ev: RunPaused) -> None:
        book = self.runs.get(ev.run_id)
        if book is None:
            return
        self._out.append(Note("error", f"run {ev.run_id} paused: its store cannot be written: {ev.why}"))
        self._forget(book)
        self.paused[ev.run_id] = Paused(book, ev.why, ev.retry_at)

    def _on_ResumeFailed(self, ev: ResumeFailed) -> None:
        book = self.runs.get(ev.run_id)
        if book is not None:  # it was reopened part way
            self._forget(book)
        p = self.paused.get(ev.run_id)
        if p is not None:
            p.why, p.retry_at = ev.why, ev.retry_at

    def _on_RunBroken(self, ev: RunBroken) -> None:
        book = self.runs.get(ev.run_id)
        if book is not None and not book.finished:
            self._fail_run(book, ev.why)

    def _on_Unresumable(self, ev: Unresumable) -> None:
        book = self.runs.get(ev.run_id)
        if book is not None:
            self._forget(book)
        self.unresumable[ev.run_id] = ev.why

    # -- jobs and their data -------------------------------------------------------------------
    def _new_job(self, book: RunBook, nets: list[NetEntry], resume: str | None, *, suffix: str = "",
                 bundle_id: str | None = None, adopt: tuple[int, Attempt] | None = None) -> JobEntry:
        """A job for ``nets``: queued once its data is ready. ``adopt``: the attempt number and
        record of a Trainer found running it (a restarted coordinator)."""
        made0 = nets[0].made
        if bundle_id is None:
            book.made_jobs += 1
            bundle_id = f"{made0.data.name}-s{book.segment}j{book.made_jobs}{suffix}"
        # attempts of a resumed run start above any a previous opening handed out
        job = JobEntry(book.run_id, bundle_id, None, 0, 0, [n.made.net_id for n in nets],
                       attempt=book.floor, floor=book.floor, resume_file=resume)
        book.jobs[bundle_id] = job
        self.jobs[job.key] = (book.run_id, bundle_id)
        if adopt is not None:  # its Trainer is at work
            job.attempt, job.state, job.worker = adopt[0], "given", adopt[1].worker
            job.accepted = job.heard = True
            job.attempts[job.job_id] = adopt[1]
            for n in nets:
                n.job, n.state, n.worker = bundle_id, "running", job.worker
            self._out.append(Adopt(job.key, adopt[1].worker, self.work_left(book, job)))
        else:
            for n in nets:
                n.job, n.state = bundle_id, "queued"
            self._log(book, E.NetQueued(run_id=book.run_id, net_ids=list(job.nets), reason="chosen"))
        self._out.append(Prepare(book.run_id, bundle_id, made0))
        return job

    def _on_DataPrepared(self, ev: DataPrepared) -> None:
        found = self.job(job_key(ev.run_id, ev.bundle_id))
        if found is None:
            return  # the run was paused or has ended meanwhile
        book, job = found
        if not job.preparing:
            return  # told twice (asked again after a NetMaker restart): the first answer stands
        if isinstance(ev.result, str):
            if not book.finished:
                self._fail_run(book, f"the data of {ev.bundle_id} cannot be prepared: {ev.result}")
            return
        job.data_hash, job.n_inputs, job.n_outputs = ev.result
        job.constant_sse = ev.constant_sse
        if job.state == "waiting" and job.nets:
            self._out.append(Enqueue(job.key, self.work_left(book, job), False, job.data_hash))

    # -- placing work --------------------------------------------------------------------------
    def _on_Placed(self, ev: Placed) -> None:
        found = self.job(ev.job)
        if found is None:
            self._out.append(Unplace(ev.job))
            return
        book, job = found
        if job.state == "done" or not job.nets:  # it ended while the Executor's decision was on its way
            self._out.append(Unplace(ev.job))
            return
        if job.state == "given":  # the last start was never confirmed (the Executor gave up on it)
            self._kill_attempt(job, "start timed out")
            job.next_attempt()
        if job.data_hash is None:  # never placed before its data is ready (see DataPrepared)
            self._out.append(Unplace(ev.job))
            return
        job.give(ev.worker_id)
        nets = [book.nets[n] for n in job.nets]
        specs = tuple(P.NetJobSpec(net_id=n.made.net_id, layers=list(n.made.spec.layers),
                                   activations=list(n.made.spec.activations), seed=n.made.job.seed,
                                   config=self._config(n),
                                   fields=[[list(r) for r in f] for f in n.made.spec.fields]) for n in nets)
        data = P.DataRef(hash=job.data_hash, name=nets[0].made.data.name, n_inputs=job.n_inputs,
                         n_outputs=job.n_outputs)
        made = nets[0].made  # a bundle's nets share precision, engine and judged epochs (Maker.bundles)
        judge = book.judge(made.stage)
        pruned = tuple(n.made.net_id for n in nets if n.pruning is not None)
        self._prune_sent.update(((job.job_id, n), self.now) for n in pruned)
        self._out.append(SendAssign(ev.worker_id, book.run_id, job.job_id, specs, data, job.resume_file, ev.queued,
                                    made.precision, made.engine, ev.device,
                                    tuple(sorted(judge.epochs)) if judge is not None else (), pruned,
                                    tuple(r for r in made.fitness if r in CURVES),
                                    tuple(h for h in ev.prefetch if h != job.data_hash)))

    def _config(self, n: NetEntry) -> dict[str, float | int | str | bool | None]:
        return config_record(n.made.job.config)  # an sgd net's as before the newer rules existed

    def _on_ReleaseAsked(self, ev: ReleaseAsked) -> None:
        found = self.job(ev.job)
        if found is not None:
            job = found[1]
            job.move_reason = ev.reason
            self._control(ev.worker_id, job.job_id, "release", ev.reason)

    def _on_AssignAnswered(self, ev: AssignAnswered) -> None:
        found = self.job(ev.job_id.rpartition("~")[0])
        if found is None or found[1].job_id != ev.job_id:
            return
        book, job = found
        if ev.ok:  # the worker took it: now it has started (and perhaps moved)
            job.accepted = True
            nets = [book.nets[n] for n in job.nets]
            from_epochs = [n.resume_epoch if job.resume_file else 0 for n in nets]
            self._log(book, E.NetStarted(run_id=book.run_id, net_ids=list(job.nets), bundle_id=job.bundle_id,
                                         worker_id=ev.worker_id, from_epoch=from_epochs, checkpoint=job.resume_file,
                                         constant_sse=job.constant_sse))
            if job.moved_from is not None and job.moved_from != ev.worker_id:
                self._log(book, E.NetMoved(run_id=book.run_id, net_ids=list(job.nets), bundle_id=job.bundle_id,
                                           from_worker=job.moved_from, to_worker=ev.worker_id,
                                           reason=job.move_reason or "released", checkpoint=job.resume_file))
                for n in nets:
                    n.moves += 1
            job.moved_from = None
            for n in nets:
                n.worker, n.state = ev.worker_id, "running"
            return
        self._out.append(Note("info", f"{ev.worker_id} refused {ev.job_id}: {ev.reason}"))
        self._not_taken(book, job, f"{ev.worker_id} refused: {ev.reason}")
        self._out.append(Refusal(job.key, ev.worker_id, ev.busy))

    def _not_taken(self, book: RunBook, job: JobEntry, reason: str) -> None:
        """The worker offered the current attempt never took it (it refused, or vanished before
        it answered): nothing ran there, so it is no restart. The job waits for its next attempt
        (the caller puts it back in the Executor's queue)."""
        job.attempts.pop(job.job_id, None)  # nothing about it may come from anyone now
        job.state, job.worker = "waiting", None
        job.next_attempt()
        for nid in job.nets:
            book.nets[nid].state = "queued"
        self._log(book, E.NetQueued(run_id=book.run_id, net_ids=list(job.nets), reason=reason))

    # -- workers and Trainers ------------------------------------------------------------------
    def _on_WorkerListed(self, ev: WorkerListed) -> None:
        for j in ev.job_ids:  # attempts superseded while this worker was out of touch (hung, cut off)
            self._kill_if_superseded(ev.worker_id, j)

    def _on_WorkerGone(self, ev: WorkerGone) -> None:
        for key in ev.jobs:
            found = self.job(key)
            if found is None:
                continue
            book, job = found
            if (ev.worker_id, job.job_id) in self.trainers:
                continue  # its Trainer lives on (orphaned): it will hand the work back itself
            if job.state == "given" and not job.accepted:  # offered, never taken: nothing ran there
                self._not_taken(book, job, f"worker {ev.worker_id} vanished before it took the job")
                self._queue(book, job)
                continue
            self._lost(book, job, f"worker {ev.worker_id} vanished")

    def _on_TrainerSeen(self, ev: TrainerSeen) -> None:
        wid, job_id = ev.worker_id, ev.job_id
        found = self.job(job_id.rpartition("~")[0])
        voice = found[1].voice(job_id, wid) if found is not None else Voice.STRANGER
        if ev.alive:
            self.trainers.add((wid, job_id))
            if found is not None and voice is Voice.CURRENT:
                job = found[1]
                if job.state == "given" and not job.heard:  # its Trainer has the job: started
                    job.heard = True
                    self._out.append(Started(job.key, wid))
            else:
                self._kill_if_superseded(wid, job_id)
            return
        self.trainers.discard((wid, job_id))
        if found is None or voice is not Voice.CURRENT:
            return  # a stale attempt's Trainer, or a token nobody was given the job for
        book, job = found
        if job.state == "given":
            self._lost(book, job, f"Trainer of {job_id} on {wid} vanished without handing back its work")

    # -- the fitness stream --------------------------------------------------------------------
    def _on_FitnessHeard(self, ev: FitnessHeard) -> None:
        f = ev.msg
        heard = self._hear("fitness", f.job_id, f.worker_id)
        if heard is None or heard[2] is not Voice.CURRENT:
            return
        book, job, _ = heard
        given = job.attempts[f.job_id].nets
        judged: list[tuple[str, int, float]] = []
        for i, net_id in enumerate(f.net_ids):
            n = book.nets.get(net_id) if net_id in given else None
            if n is None or n.state not in LIVE:
                continue
            if f.best_test_error is not None:  # an epoch its pruner judges at: on the selection error
                b = selection_error(f.best_test_error[i],
                                    f.best_validation_error[i] if f.best_validation_error is not None else None)
                judged.append((net_id, f.epochs[i], math.inf if b is None else b))
            n.epoch = f.epochs[i]
            n.updated, n.worker = self.now, f.worker_id
            n.state = "running"
            te = f.test_error[i] if f.test_error is not None else None
            va = f.validation_error[i] if f.validation_error is not None else None
            if te is not None:
                n.test_error = te
            if f.curves:  # each followed routine's latest value on the test set
                latest = {k[:-5]: x for k, v in f.curves.items() if k.endswith(":test") and (x := v[i]) is not None}
                if latest:
                    n.fitness = {**(n.fitness or {}), **latest}
            if new_best(te, va, n.best_test_error, n.best_validation_error):  # the test error there is what it shows
                n.best_test_error, n.best_epoch = te, n.epoch
                if va is not None:
                    n.best_validation_error = va
        if not job.heard:
            job.heard = True
            self._out.append(Started(job.key, f.worker_id))
        if judged:
            self._judged(book, judged)
        pending = [n for n in f.net_ids if n in given and book.nets[n].pruning is not None
                   and book.nets[n].state in LIVE
                   and self.now - self._prune_sent.get((f.job_id, n), -1e18) > PRUNE_AGAIN_S]
        if pending:  # pruned while its job was elsewhere, or the control was lost: tell this attempt
            self._send_prune(book, job, pending)
        self._out.append(Progress(job.key, self.work_left(book, job)))

    # -- pruning (angel.pruning): the stages' judges decide, the Trainers end the nets -------------
    def _judged(self, book: RunBook, judged: list[tuple[str, int, float]]) -> None:
        """Best test errors at epochs a pruner judges (logged first: a restart replays them)."""
        heard = [(n, e, v) for n, e, v in judged  # each (net, epoch) once, however often reported
                 if (j := book.judge(book.nets[n].made.stage)) is not None and j.wants(n, e)]
        if not heard:
            return
        self._log(book, E.NetJudged(run_id=book.run_id, net_ids=[n for n, _, _ in heard], epochs=[e for _, e, _ in heard],
                                    values=[v if math.isfinite(v) else None for _, _, v in heard]))
        self._judge(book, heard)

    def _judge(self, book: RunBook, reports: Iterable[tuple[str, int, float]]) -> None:
        """One report's values to their stages' judges (a bundle may hold two stages' nets)."""
        by_stage: dict[str, list[tuple[str, int, float]]] = {}
        for item in reports:
            n = book.nets.get(item[0])
            if n is not None:
                by_stage.setdefault(n.made.stage, []).append(item)
        for stage, items in by_stage.items():
            judge = book.judge(stage)
            if judge is not None:
                for verdict in judge.heard(items):
                    self._prune(book, verdict)

    def _prune(self, book: RunBook, verdict: Verdict) -> None:
        """A pruner's verdict: each net is ended by its Trainer (it keeps its curve and best weights).
        A shadow pruner's verdicts end nothing: the report replays them from the record."""
        if verdict.net_ids and book.shadow(book.nets[verdict.net_ids[0]].made.stage):
            return
        by_job: dict[str, list[str]] = {}
        for net_id in verdict.net_ids:
            n = book.nets[net_id]
            if n.state not in LIVE or n.pruning is not None:
                continue
            n.pruning = verdict.reason
            if n.job is not None:
                by_job.setdefault(n.job, []).append(net_id)
        for bid, nets in by_job.items():
            job = book.jobs[bid]
            if job.state == "given" and job.worker:
                self._send_prune(book, job, nets)
            # a job waiting for a machine: its next attempt ends them at once (SendAssign.prune_nets)

    def _send_prune(self, book: RunBook, job: JobEntry, nets: list[str]) -> None:
        if job.worker is None:
            return
        if len(self._prune_sent) > 100_000:
            self._prune_sent.clear()
        self._prune_sent.update(((job.job_id, n), self.now) for n in nets)
        reason = book.nets[nets[0]].pruning or "pruned"
        self._control(job.worker, job.job_id, "prune_nets", reason, net_ids=nets)

    def _tell_ended(self, book: RunBook, told: tuple[EndedNet, ...]) -> None:
        """Nets that have a result: the NetMaker learns them, and so do their stages' pruners."""
        self._out.append(Ended(book.run_id, told))
        for e in told:
            judge = book.judge(e.made.stage)
            if judge is None:
                continue
            for verdict in judge.ended(e.made.net_id, repeat_value(e.selection_error, e.status in OK)):
                self._prune(book, verdict)

    # -- reports: failures and uploads ---------------------------------------------------------
    def _on_JobFailedHeard(self, ev: JobFailedHeard) -> None:
        msg = ev.msg
        heard = self._hear("a job failure", msg.job_id, msg.worker_id)
        if heard is None:
            self._out.append(Reply(P.SimpleReply(ok=True, message="unknown job: ignored")))
            return
        book, job, voice = heard
        if voice is Voice.STRANGER:
            self._out.append(Reply(P.SimpleReply(ok=False, message=f"{msg.job_id} was not given to {msg.worker_id}")))
            return
        if msg.exit_code is not None and msg.exit_code > 0:
            # counted whichever of its attempts it was: the Trainer's liveliness token often
            # vanishes (and the job is requeued as the next attempt) before the daemon's report arrives
            job.crashed.add(msg.job_id)
        if voice is Voice.CURRENT:
            self._lost(book, job, f"{msg.reason} on {msg.worker_id}")
        elif job.crashes >= self.max_crashes and job.state == "waiting":
            self._give_up(book, job, f"{msg.reason} on {msg.worker_id}: {job.crashes} crashes")
        self._out.append(Reply(P.SimpleReply(ok=True)))

    def _on_UploadHeard(self, ev: UploadHeard) -> None:
        u = ev.upload
        heard = self._hear("an upload", u.job_id, u.worker_id)
        if heard is None and u.run_id in self.paused:  # keep it: it is stored once the run resumes
            self._reply_upload(False, f"run {u.run_id} is paused: {self.paused[u.run_id].why}")
        elif heard is None:
            self._reply_upload(True, "unknown job: ignored")
        elif heard[2] is Voice.STRANGER:
            self._reply_upload(False, f"refused: {u.job_id} was not given to {u.worker_id}")
        elif heard[2] is Voice.STALE:  # its Trainer may stop: the job runs on as a newer attempt
            self._reply_upload(True, "stale attempt: ignored")
        elif heard[1].state == "done":  # a retry of an upload whose reply was lost or late
            self._reply_upload(True, "already stored")
        elif ev.error:
            self._reply_upload(False, ev.error)
        else:
            book, job, _ = heard
            wrong = self._not_given(book, job.attempts[u.job_id], ev.states, complete=u.reason in ("result", "release"))
            if wrong:
                self._out.append(Refused("an upload", u.worker_id, wrong))
                self._reply_upload(False, f"refused: {wrong}")
                return
            self._out.append(StoreCheckpoint(u, ev.blob, job.bundle_id, _PURPOSE[u.reason], ev.states))

    def _reply_upload(self, stored: bool, reason: str = "") -> None:
        self._out.append(Reply(P.UploadReply(stored=stored, reason=reason)))

    @staticmethod
    def _not_given(book: RunBook, given: Attempt, states: tuple[NetSummary, ...], complete: bool) -> str:
        """Why these uploaded states are not the attempt's to give (empty when they are): every
        net must be one the attempt was given, with its architecture; a result or a release
        must hold every net the attempt was given."""
        ids = [s.net_id for s in states]
        if not ids:
            return "the checkpoint holds no nets"
        if len(set(ids)) != len(ids):
            return "the checkpoint holds a net twice"
        for s in states:
            n = book.nets.get(s.net_id)
            if s.net_id not in given.nets or n is None:
                return f"net {s.net_id} is not one of this attempt's"
            if tuple(s.spec.layers) != tuple(n.made.spec.layers):
                return f"net {s.net_id} is {s.spec}, not {n.made.spec}"
        if complete and not given.adopted and set(ids) != given.nets:
            return f"the checkpoint holds {len(ids)} of the attempt's {len(given.nets)} nets"
        return ""

    def _on_CheckpointStored(self, ev: CheckpointStored) -> None:
        u, states, file = ev.upload, ev.states, ev.file
        found = self.job(u.job_id.rpartition("~")[0])
        if found is None:
            self._reply_upload(True, "unknown job: ignored")
            return
        book, job = found
        book.remember(u.sha256, file)
        purpose = _PURPOSE[u.reason]
        for s in states:
            n = book.nets.get(s.net_id)
            if n is not None and purpose != "best" and not s.status.is_finished():
                n.resume_file, n.resume_epoch = file, s.epoch
        if u.reason == "snapshot":
            self._finish_ended(book, job, states, file)  # nets that ended since the last upload
        if u.reason == "result":
            self._results(book, job, states, file)
        elif u.reason == "release":
            job.state, job.worker = "waiting", None
            job.resume_file = file
            job.moved_from = u.worker_id
            job.nets = [s.net_id for s in states if not s.status.is_finished() and s.net_id in job.nets]
            self._finish_ended(book, job, states, file)
            job.next_attempt()
            if job.nets:
                for nid in job.nets:
                    book.nets[nid].state = "queued"
                self._out.append(Enqueue(job.key, self.work_left(book, job), True, job.data_hash))
            else:
                self._job_done(job)
        self._out.append(Flush(book.run_id))  # acknowledged only once durable: a crash after loses nothing
        self._reply_upload(True)

    def _results(self, book: RunBook, job: JobEntry, states: tuple[NetSummary, ...], file: str) -> None:
        self._finish_ended(book, job, states, file, final=True)
        left = [book.nets[n] for n in job.nets if book.nets[n].state in LIVE]
        self._job_done(job)
        if left:  # an adopted attempt's result without them: each trains on as a job of its own
            self._log(book, E.NetRestarted(run_id=book.run_id, net_ids=[n.made.net_id for n in left],
                                           reason=f"not in the result of {job.job_id}"))
            for n in left:
                self._new_job(book, [n], n.resume_file, suffix="x")
        self._advance(book)

    def _finish_ended(self, book: RunBook, job: JobEntry, states: tuple[NetSummary, ...], file: str,
                      final: bool = False) -> None:
        """Record every net of these states that has ended (all of them for a final upload)."""
        ended = [s for s in states if s.net_id in book.nets and book.nets[s.net_id].state in LIVE
                 and (final or s.status.is_finished())]
        if not ended:
            return
        # the complete fitness curves, from the states themselves (exactly once per net): rows of
        # (net, epoch), net by net, a few thousand to an event
        rows: list[tuple[str, int, float, float | None, int, float | None]] = []
        keys = list(dict.fromkeys(k for s in ended for k in s.curves))  # fitness routines' curves, if any
        curves: list[list[float | None]] = [[] for _ in keys]
        for s in ended:
            c = s.spec.connections * s.job.config.updates_per_epoch  # a mini-batch epoch counts its updates
            val = s.validation_error or [math.nan] * len(s.train_error)  # a validation curve where its data had a set
            rows += [(s.net_id, e, tr, None if math.isnan(te) else te, c * e, None if math.isnan(v) else v)
                     for e, (tr, te, v) in enumerate(zip(s.train_error, s.test_error, val))]
            for k, out in zip(keys, curves):
                out += [None if math.isnan(v) else v for v in s.curves.get(k, [math.nan] * len(s.train_error))]
        split = any(s.validation_error for s in ended)
        for i in range(0, len(rows), FITNESS_ROWS_PER_EVENT):
            net_ids, epochs, train, test, wa, va = zip(*rows[i:i + FITNESS_ROWS_PER_EVENT])
            self._log(book, E.Fitness(run_id=book.run_id, net_ids=list(net_ids), bundle_id=job.bundle_id,
                                      epochs=list(epochs), train_error=list(train), test_error=list(test),
                                      weight_adjustments=list(wa), validation_error=list(va) if split else None,
                                      curves={k: c[i:i + FITNESS_ROWS_PER_EVENT] for k, c in zip(keys, curves)}
                                      or None))
        results, stopped, diverged, pruned, told = [], [], [], [], []
        for s in ended:
            n = book.nets[s.net_id]
            e = EndedNet.of(n.made, s)  # its outcome and finite best error, as the chooser learns them
            results.append(E.NetResult(net_id=s.net_id, outcome=e.status, epochs=s.epoch,  # type: ignore[arg-type]
                                       best_epoch=s.best_epoch, best_test_error=e.best_test_error,
                                       best_validation_error=e.best_validation_error,
                                       weight_adjustments=s.weight_adjustments, best_checkpoint=file))
            if e.status == "stopped":
                stopped.append(s)
            if e.status == "diverged":
                diverged.append(s)
            if e.status == "pruned":
                pruned.append((s, n.pruning or "pruned"))
            n.state, n.epoch = e.status, s.epoch
            n.best_file = file
            n.best_test_error, n.best_epoch = e.best_test_error, s.best_epoch
            n.best_validation_error = e.best_validation_error
            if s.net_id in job.nets:
                job.nets.remove(s.net_id)
            told.append(e)
        if stopped:
            self._log(book, E.NetStopped(run_id=book.run_id, net_ids=[s.net_id for s in stopped], reason="patience",
                                         by="trainer", epochs=[s.epoch for s in stopped]))
        for detail in sorted({why for _, why in pruned}):
            these = [s for s, why in pruned if why == detail]
            self._log(book, E.NetStopped(run_id=book.run_id, net_ids=[s.net_id for s in these], reason="pruned",
                                         by="monitor", epochs=[s.epoch for s in these], detail=detail))
        if diverged:
            self._log(book, E.NetDiverged(run_id=book.run_id, net_ids=[s.net_id for s in diverged],
                                          bundle_id=job.bundle_id, epochs=[s.diverged_epoch or s.epoch for s in diverged],
                                          values=["nan"] * len(diverged)))
        self._log(book, E.NetFinished(run_id=book.run_id, results=results))
        self._tell_ended(book, tuple(told))

    # -- losing and ending work ----------------------------------------------------------------
    def _lost(self, book: RunBook, job: JobEntry, reason: str) -> None:
        if job.state != "given":
            return
        old = job.worker
        self._out.append(Unplace(job.key))
        job.restarts += 1
        job.next_attempt()
        job.worker, job.state = None, "waiting"
        nets = [book.nets[n] for n in job.nets]
        resume = _common_resume(nets)
        epoch = book.nets[job.nets[0]].resume_epoch if job.nets and resume else None
        self._log(book, E.NetFailed(run_id=book.run_id, net_ids=list(job.nets), reason=reason, epoch=epoch,
                                    worker_id=old or "", bundle_id=job.bundle_id))
        if job.crashes >= self.max_crashes or job.restarts > self.max_restarts:
            self._give_up(book, job, reason, logged=True)
            return
        if resume is None and len({n.resume_file for n in nets}) > 1:
            # the nets' latest checkpoints differ: each group continues from its own
            groups: dict[str | None, list[NetEntry]] = {}
            for n in nets:
                groups.setdefault(n.resume_file, []).append(n)
            (resume, keep), *rest = sorted(groups.items(), key=lambda kv: -len(kv[1]))
            job.nets = [n.made.net_id for n in keep]
            for file, group in rest:
                self._log(book, E.NetRestarted(run_id=book.run_id, net_ids=[n.made.net_id for n in group],
                                               reason=f"{reason}; restarting", checkpoint=file))
                self._new_job(book, group, file, suffix="s")
            nets = keep
        job.resume_file = resume
        self._log(book, E.NetRestarted(run_id=book.run_id, net_ids=list(job.nets), reason=f"{reason}; restarting",
                                       checkpoint=resume))
        job.moved_from = old
        job.move_reason = reason
        for n in nets:
            n.state, n.worker = "queued", None
        self._queue(book, job)

    def _give_up(self, book: RunBook, job: JobEntry, reason: str, logged: bool = False) -> None:
        """Too many crashes or restarts: the job's nets fail (``angel restart`` can try them again)."""
        self._out.append(Note("warning", f"giving up on {job.key} after {job.restarts} restarts, "
                                         f"{job.crashes} crashes: {reason}"))
        if not logged:
            self._log(book, E.NetFailed(run_id=book.run_id, net_ids=list(job.nets), reason=f"gave up: {reason}",
                                        worker_id="", bundle_id=job.bundle_id))
        for nid in job.nets:
            book.nets[nid].state = "failed"
        self._tell_ended(book, tuple(EndedNet(book.nets[nid].made, "failed", book.nets[nid].epoch, reason=reason)
                                     for nid in job.nets))
        self._job_done(job)
        self._advance(book)

    # -- the user: kill and restart ------------------------------------------------------------
    def _find_net(self, net_id: str, run_id: str | None) -> tuple[RunBook, NetEntry] | None:
        for book in self.runs.values():
            if run_id is not None and book.run_id != run_id:
                continue
            if net_id in book.nets:
                return book, book.nets[net_id]
        return None

    def _asked_about(self, msg: P.Kill | P.Restart) -> tuple[RunBook, NetEntry] | None:
        """The net a user's request names (None, answered, when there is no such net)."""
        found = self._find_net(msg.net_id, msg.run_id)
        if found is None:
            self._answer(False, f"no net {msg.net_id}")
        return found

    def _answer(self, ok: bool, message: str) -> None:
        self._out.append(Reply(P.SimpleReply(ok=ok, message=message)))

    def _on_KillAsked(self, ev: KillAsked) -> None:
        msg = ev.msg
        found = self._asked_about(msg)
        if found is None:
            return
        book, net = found
        if net.state == "queued" and net.job is not None:
            job = book.jobs[net.job]
            job.nets.remove(msg.net_id)
            net.state = "killed"
            self._log(book, E.NetStopped(run_id=book.run_id, net_ids=[net.made.net_id], reason="killed", by="user",
                                         epochs=[net.epoch]))
            self._log(book, E.NetFinished(run_id=book.run_id, results=[E.NetResult(
                net_id=net.made.net_id, outcome="killed", epochs=net.epoch, best_epoch=net.best_epoch,
                best_test_error=net.best_test_error, weight_adjustments=net.made.spec.connections * net.epoch)]))
            self._tell_ended(book, (EndedNet(net.made, "killed", net.epoch),))
            if not job.nets:
                self._job_done(job)
            self._answer(True, f"{msg.net_id} killed before it started")
            return
        if net.state == "running" and net.job is not None:
            job = book.jobs[net.job]
            if job.worker:
                self._control(job.worker, job.job_id, "stop_nets", "killed by user", net_ids=[msg.net_id])
            self._answer(True, f"stopping {msg.net_id} on {job.worker}")
            return
        self._answer(False, f"{msg.net_id} is {net.state}")

    def _on_RestartAsked(self, ev: RestartAsked) -> None:
        msg = ev.msg
        found = self._asked_about(msg)
        if found is None:
            return
        book, net = found
        if net.state in LIVE:
            self._answer(False, f"{msg.net_id} is {net.state}")
            return
        resume = net.resume_file if net.state in ("killed", "pruned", "failed") else None
        self._log(book, E.NetRestarted(run_id=book.run_id, net_ids=[msg.net_id], reason="restarted by user",
                                       by="user", checkpoint=resume))
        net.state, net.best_file, net.pruning = "queued", None, None  # a pruned net trains on when asked
        self._out.append(NetsReopened(book.run_id, (net.made.choice,)))
        if resume is None:
            net.epoch = 0
        self._new_job(book, [net], resume, suffix="r")
        book.finished = False
        self._answer(True, f"{msg.net_id} queued again" + (f" from {resume}" if resume else " from scratch"))

    # -- recovery ------------------------------------------------------------------------------
    def _on_RunRecovered(self, ev: RunRecovered) -> None:
        """Every net and job of a reopened run, from its record. A bundle whose Trainer is alive is
        adopted (its attempt and worker kept); any other is queued again, with its bundle id and
        net order as first made, from its nets' common latest checkpoint, or one job per
        checkpoint when they differ."""
        self.paused.pop(ev.run_id, None)
        self.unresumable.pop(ev.run_id, None)  # held by another writer at first, free now
        self.trainers |= ev.trainers
        book = self.runs[ev.run_id] = RunBook(ev.run_id, ev.loaded, ev.created, ev.segment)
        ended: list[EndedNet] = []
        by_bundle: dict[str, list[NetEntry]] = {}
        for m in ev.made:
            rec = ev.records.get(m.net_id)
            n = book.add(m)
            if rec is None:
                continue
            n.epoch, n.best_epoch, n.best_test_error = rec.epoch, rec.best_epoch, rec.best_test_error
            point = rec.resume_point()
            if point is not None:
                n.resume_file, n.resume_epoch = point.file, point.epoch
            if rec.phase.is_finished() or rec.phase is NetPhase.FAILED:
                n.state = {NetPhase.FINISHED: rec.outcome or "finished", NetPhase.STOPPED: "stopped",  # type: ignore[assignment]
                           NetPhase.DIVERGED: "diverged", NetPhase.FAILED: "failed"}.get(rec.phase, "finished")
                best = [c.file for c in rec.checkpoints if c.purpose == "best"]
                n.best_file = best[-1] if best else None  # its final state is there, when asked for
                if n.state in ("finished", "stopped", "diverged") and best:
                    ended.append(EndedNet(m, n.state, rec.epoch, best_test_error=rec.best_test_error,
                                          best_epoch=rec.best_epoch, weight_adjustments=rec.weight_adjustments,
                                          best_validation_error=rec.best_validation_error))
                else:
                    ended.append(EndedNet(m, n.state if n.state in ("failed", "pruned") else "killed", rec.epoch))
            else:
                if rec.bundle_id is None and m.net_id not in ev.original:
                    book.made_jobs += 1
                bid = rec.bundle_id or (ev.original[m.net_id].bundle_id if m.net_id in ev.original
                                        else f"{m.data.name}-s{ev.segment}j{book.made_jobs}")
                by_bundle.setdefault(bid, []).append(n)
        if ended:
            self._out.append(Ended(ev.run_id, tuple(ended)))
        self._replay_judgements(book, ev)
        in_bundle: dict[str, set[str]] = {}  # every net the record says each bundle has held
        for net_id, rec in ev.records.items():
            if rec.bundle_id is not None:
                in_bundle.setdefault(rec.bundle_id, set()).add(net_id)
        for bid, nets in by_bundle.items():
            key = job_key(ev.run_id, bid)
            running_here = sorted(((attempt_of(j), w) for (w, j) in self.trainers if j.rpartition("~")[0] == key),
                                  reverse=True)
            resume = _common_resume(nets)
            if running_here:  # its Trainer is still at work: adopt the latest (older ones are killed when seen)
                attempt, w = running_here[0]  # it holds whichever nets of its bundle it was given
                given = frozenset(in_bundle.get(bid, set()) | {n.made.net_id for n in nets})
                self._new_job(book, nets, resume, bundle_id=bid, adopt=(attempt, Attempt(w, given, adopted=True)))
                continue
            for n in nets:
                n.state = "queued"
            if resume is None and any(n.resume_file for n in nets):
                for n in nets:  # different checkpoints: one job each
                    self._new_job(book, [n], n.resume_file, suffix="x")
                continue
            self._log(book, E.NetRestarted(run_id=ev.run_id, net_ids=[n.made.net_id for n in nets],
                                           reason="coordinator restarted", checkpoint=resume))
            first = ev.original.get(nets[0].made.net_id)
            if first is not None and first.bundle_id == bid:
                order = {m.net_id: i for i, m in enumerate(first.nets)}  # the original order too
                nets.sort(key=lambda n: order.get(n.made.net_id, len(order)))
            self._new_job(book, nets, resume, bundle_id=bid)
        done = sum(1 for n in book.nets.values() if n.state not in LIVE)
        self._out.append(Note("info", f"resumed run {ev.run_id}: {len(book.nets)} nets, {done} finished"))
        self._advance(book)

    def _replay_judgements(self, book: RunBook, ev: RunRecovered) -> None:
        """The stages' pruners asked again what the record says they were asked, in its order
        (:func:`angel.pruning.replay`): the same answers, so a net they pruned that is still
        training is pruned once heard from."""

        def judge_of(net_id: str) -> Judge | None:
            n = book.nets.get(net_id)
            return book.judge(n.made.stage) if n is not None else None

        failed = [n.made.net_id for n in book.nets.values() if n.state == "failed"]
        for what, net_id, verdict in replay(ev.judgements, judge_of, failed):
            if what == "restarted":
                book.nets[net_id].pruning = None
            elif verdict is not None:
                self._prune(book, verdict)


def _common_resume(nets: list[NetEntry]) -> str | None:
    files = {n.resume_file for n in nets}
    return files.pop() if len(files) == 1 else None

