"""The Monitor's process (``angel up``, ``angel monitor``): the server around
:class:`~angel.monitor.MonitorState`.

The Monitor's decisions are a pure state machine (every net and job: who may speak for an
attempt, losses and restarts, endings, recovery); this module does its I/O. It is a client of
the router (``angel.router``): it turns what arrives — CLI requests, worker status, fitness,
uploads, the NetMaker's and the Executor's messages, workers and Trainers appearing and
vanishing — into events, handles them on one thread in order (CLI requests jump the queue), and
carries out the commands the state machine returns: write the run store, send controls and
assignments, tell the NetMaker (:mod:`angel.netmaker_link`) and the Executor
(:mod:`angel.executor_link`), answer requests. Uploads are checked and read on report threads
and decoder processes (:mod:`angel.decoders`) before the loop hears them; a reply that needs the
store's events on disk waits for the store's writer, not the loop.

Beside it: :mod:`angel.recovery` (reopening runs from the store, the durable truth),
:mod:`angel.monitor_store` (submissions checked before a run exists; blobs served from the
store) and :mod:`angel.monitor_view` (what ``angel status`` shows of this process).
"""
from __future__ import annotations

import collections
import concurrent.futures
import logging
import os
import queue
import re
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mammoth_core._numerics  # noqa: F401  (flush denormals before torch starts its threads)

from angel import monitor as M
from angel import protocol as P
from angel.bus import Bus, BusConfig, Message, Request
from angel.decoders import Decoders
from angel.descriptor import LoadedDescriptor
from angel.exceptions import AngelError, BusError, StoreError
from angel.executor_link import ExecutorLink
from angel.monitor_store import check_submission, checkpoint_blob, descriptor_file, finals_blob, record_submission
from angel.monitor_view import QueueWaits, monitor_row, status_json, worker_rows
from angel.netmaker.maker import Maker
from angel.netmaker.state import NetsMade, NetsReopened, WantNets
from angel.netmaker_link import NetMakerLink, told
from angel.recovery import RunRecovery
from angel.store import FileRunStore, RunHandle

__all__ = ["CoordinatorSettings", "Coordinator"]

log = logging.getLogger("angel.coordinator")

@dataclass(frozen=True)
class CoordinatorSettings:
    runs: Path
    connect: tuple[str, ...]
    lease_ms: int = 3000
    tick: float = 0.2
    max_restarts: int = 10  # per job, for Trainers that die (a crashing bug gives up sooner)
    max_crashes: int = 3  # Trainer exits with an error code (not a signal): likely a bug, not a machine
    # a Trainer snapshots nets that ask for no epoch interval (checkpoint_every 0) this often:
    # by the training time a lost machine would cost, not by epochs, whose cost varies 1000-fold
    snapshot_seconds: float = 30.0
    worker_silence: float = 30.0  # a worker with no status for this long leaves the status table
    store_retry: float = 5.0  # seconds between attempts to reopen a run whose store failed
    data_roots: tuple[Path, ...] = ()  # folders submitted descriptors may read NPZ files from
    bus_extra: dict[str, object] = field(default_factory=dict)  # zenoh config: TLS, credentials
    # None while this Monitor holds the run store's lease, else who does (angel.store.Fence)
    fence: Callable[[], str | None] | None = None
    decoders: int = 1  # helper processes that read uploads (angel.decoders); 0: the report threads do


# report threads: each checks and decodes one upload (a few ms) and then waits, while the loop
# decides and the store makes it durable; several keep the loop fed under a farm's uploads
REPORT_THREADS = 8


@dataclass
class _Ev:
    kind: str
    data: Any = None
    reply: concurrent.futures.Future[bytes | Callable[[], bytes]] | None = None
    at: float = 0.0  # when it was queued (monotonic), for the kinds whose wait is measured


@dataclass(frozen=True)
class _Misaddressed:
    """A report whose key names another worker than the one it is about: refused, and logged."""

    msg: P.JobFailed | P.Upload
    sender: str
    key: str


class Coordinator(RunRecovery):
    def __init__(self, settings: CoordinatorSettings, bus: Bus | None = None) -> None:
        self.s = settings
        self.s.runs.mkdir(parents=True, exist_ok=True)
        self.store = FileRunStore(self.s.runs / "runs", fence=settings.fence)
        self.fenced: str | None = None  # why this Monitor stopped serving: another holds the store
        self._held: dict[str, float] = {}  # runs another writer still held at recovery -> next try
        self._held_since: dict[str, float] = {}  # those runs -> when last said to be held
        self.bus = bus or Bus(BusConfig(connect=settings.connect, lease_ms=settings.lease_ms,
                                        extra=dict(settings.bus_extra)))
        self.inbox: queue.Queue[_Ev] = queue.Queue()
        # CLI requests (status, submit, kill) jump the queue: a farm's backlog of uploads and
        # fitness must not make `angel status` wait; worker events keep their order among themselves
        self.urgent: queue.SimpleQueue[_Ev] = queue.SimpleQueue()
        self.monitor = M.MonitorState(max_restarts=settings.max_restarts, max_crashes=settings.max_crashes)
        self.netmaker = NetMakerLink(self.bus, self._refuse)
        self.executor = ExecutorLink(self.bus)
        self.handles: dict[str, RunHandle] = {}  # open runs' stores
        self.workers: dict[str, P.WorkerStatus] = {}
        self.heard: dict[str, float] = {}  # worker -> when its last status arrived (our clock, not its)
        self.pool = concurrent.futures.ThreadPoolExecutor(8, thread_name_prefix="coord-io")
        self.decoders = Decoders(settings.decoders)
        self._checking = threading.BoundedSemaphore(2)  # submitted descriptors checked at once
        self._refused: dict[tuple[str, str], float] = {}  # (what, sender) -> last logged refusal
        self.stopping = threading.Event()
        self.ready = threading.Event()  # serving: its queryables declared, the store recovered
        self.started = time.time()
        self.host = socket.gethostname()
        self.messages = 0
        self._advanced = 0.0
        self._beat = time.time()  # when the loop last handled an event
        self.waits = QueueWaits()
        self._flushing: set[str] = set()  # runs whose events the event being handled must see durable

    # -- lifecycle -------------------------------------------------------------------------
    def start(self) -> None:
        b = self.bus
        self.decoders.start()
        # several at once: a descriptor being checked (seconds, for a large data file) must not
        # hold up `angel status` behind it
        b.serve(P.K_COORD_RPC, self._serve_rpc, threads=4)
        # uploads are checked and decoded on these threads, side by side, while the loop decides
        b.serve(P.K_COORD_REPORT, self._serve_report, threads=REPORT_THREADS)
        b.serve(P.K_COORD_FINAL, self._serve_finals)
        b.serve(P.K_COORD_CKPT, self._serve_ckpt)
        b.subscribe(P.K_WORKER_STATUS, lambda m: self.inbox.put(_Ev("status", m)))
        b.subscribe(P.K_JOB_FITNESS, lambda m: self.inbox.put(_Ev("fitness", m, at=time.monotonic())))
        b.subscribe(P.K_EXECUTOR_DECISIONS, lambda m: self.inbox.put(_Ev("decisions", m)))
        b.subscribe(P.K_MODULE_STATUS, lambda m: self.inbox.put(_Ev("module_status", m)))
        b.subscribe(P.K_NETMAKER_MADE, lambda m: self.inbox.put(_Ev("made", m)))
        self._recover()
        self.executor.orders.clear()  # the executor gets the recovered table whole, once it is seen
        self.netmaker.asks.clear()  # and the netmaker every run, once it is seen serving
        b.watch("angel/alive/module/executor/*", lambda k, a: self.inbox.put(_Ev("executor_alive", (k, a))))
        b.watch("angel/alive/module/netmaker/*", lambda k, a: self.inbox.put(_Ev("netmaker_alive", (k, a))))
        b.watch(P.K_ALIVE_WORKER, lambda k, a: self.inbox.put(_Ev("worker_alive", (k, a))))
        b.watch(P.K_ALIVE_TRAINER, lambda k, a: self.inbox.put(_Ev("trainer_alive", (k, a))))
        b.announce(P.K_ALIVE_COORDINATOR)
        log.info("Monitor ready (pid %d): %d run%s open", os.getpid(), len(self.handles),
                 "s" if len(self.handles) != 1 else "")
        self.ready.set()

    def run(self) -> None:
        self.start()
        next_tick = time.monotonic()
        while not self.stopping.is_set():
            timeout = max(0.0, next_tick - time.monotonic())
            try:
                ev = self.inbox.get(timeout=timeout)
            except queue.Empty:
                ev = None
            while True:
                try:
                    self._dispatch(self.urgent.get_nowait())
                except queue.Empty:
                    break
            if ev is not None and ev.kind != "wake":
                self._dispatch(ev)
            if time.monotonic() >= next_tick:
                self._dispatch(_Ev("tick"))
                next_tick = time.monotonic() + self.s.tick
        self.close()

    def stop(self) -> None:
        self.stopping.set()

    def close(self) -> None:
        for handle in self.handles.values():
            try:
                handle.close()
            except AngelError:
                pass
        self.pool.shutdown(wait=False, cancel_futures=True)
        self.decoders.close()
        self.bus.close()

    def _dispatch(self, ev: _Ev) -> None:
        self._beat = time.time()
        if ev.at:
            self.waits.add(ev.kind, ev.at, time.monotonic())
        self._flushing.clear()
        try:
            out = getattr(self, f"_on_{ev.kind}")(ev.data)
            self.netmaker.flush()  # what the event made the Monitor ask the NetMaker, at once
            # new work goes to the Executor once the events waiting now are handled, not next tick
            self.executor.flush_new_work(self.inbox.empty() and self.urgent.empty())
            if ev.reply is not None:
                self._reply_when_durable(ev.reply, out if isinstance(out, bytes) or callable(out) else b"")
        except Exception as e:  # one bad message must not stop the coordinator
            if ev.reply is not None:
                ev.reply.set_exception(e)
            elif not isinstance(e, StoreError):  # a failed store pauses its run at the next tick
                log.exception("while handling %s", ev.kind)

    def _reply_when_durable(self, fut: concurrent.futures.Future[bytes | Callable[[], bytes]],
                            out: bytes | Callable[[], bytes]) -> None:
        """Answer once the events of the runs this event flushed are on disk (the store's writer
        says so; one fsync serves every reply waiting on it), while the loop goes on: a Trainer's
        result is acknowledged only once a crash cannot lose it, without the loop waiting for the
        disk."""
        handles = [self.handles[r] for r in self._flushing if r in self.handles]
        if not handles:
            fut.set_result(out)
            return
        lock, left, errors = threading.Lock(), [len(handles)], []

        def durable(why: str | None) -> None:
            with lock:
                left[0] -= 1
                if why is not None:
                    errors.append(why)
                last = left[0] == 0
            if last and errors:
                fut.set_exception(StoreError(errors[0]))
            elif last:
                fut.set_result(out)

        for handle in handles:
            handle.when_durable(durable)

    def _ask(self, kind: str, data: object, timeout: float = 60, urgent: bool = False, timed: bool = False) -> bytes:
        """Handle ``data`` on the loop thread (``_on_<kind>``) and answer with its result (a reply
        the loop made but did not serialise is serialised here, on the asking thread)."""
        fut: concurrent.futures.Future[bytes | Callable[[], bytes]] = concurrent.futures.Future()
        if urgent:
            self.urgent.put(_Ev(kind, data, fut, at=time.monotonic() if timed else 0.0))
            self.inbox.put(_Ev("wake"))  # the loop may be waiting on the main queue
        else:
            self.inbox.put(_Ev(kind, data, fut, at=time.monotonic() if timed else 0.0))
        out = fut.result(timeout)
        return out if isinstance(out, bytes) else out()

    # -- the state machines' commands ------------------------------------------------------
    def _feed(self, *events: M.MonitorEvent) -> bytes:
        """Hand events to the Monitor and carry out what it (and the NetMaker, through it) decides;
        the answer to a request, if the events made one."""
        reply = self._do(self.monitor.handle(*events, now=time.time()))
        return reply.model_dump_json().encode() if reply is not None else b""

    def _do(self, commands: list[M.Command]) -> Any:
        work = collections.deque(commands)
        reply = None
        while work:
            c = work.popleft()
            now = time.time()
            if isinstance(c, M.Log):
                handle = self.handles.get(c.run_id)
                if handle is not None:
                    handle.log(c.event)
            elif isinstance(c, M.Flush):  # a reply this event makes waits for it: _reply_when_durable
                self._flushing.add(c.run_id)
            elif isinstance(c, M.Reply):
                reply = c.message
            elif isinstance(c, M.Note):
                getattr(log, c.level)("%s", c.text)
            elif isinstance(c, M.Refused):
                self._refuse(c.what, c.sender, c.detail)
            elif isinstance(c, M.SendControl):
                self._send_control(c.worker_id, c.control)
            elif isinstance(c, M.SendAssign):
                self._assign(c)
            elif isinstance(c, (M.Enqueue, M.Unplace, M.Started, M.Progress, M.Refusal, M.Adopt)):
                self.executor.order(c)  # sent once a tick: see _on_tick
            elif isinstance(c, M.Prepare):
                self.netmaker.prepare(c.run_id, c.bundle_id, c.made.choice)
            elif isinstance(c, M.Ended):
                self.netmaker.ended(c.run_id, [(n.made.net_id, told(n)) for n in c.nets])
            elif isinstance(c, WantNets):
                self.netmaker.want(c, self.monitor.runs.get(c.run_id), now)
            elif isinstance(c, NetsReopened):
                self.netmaker.reopened(c)
            elif isinstance(c, M.StoreCheckpoint):
                work.extend(self._store_checkpoint(c, now))
            elif isinstance(c, M.ForgetRun):
                self._close_run(c.run_id)
        return reply

    def _store_checkpoint(self, c: M.StoreCheckpoint, now: float) -> list[M.Command]:
        handle = self.handles.get(c.upload.run_id)
        try:
            if handle is None:
                raise StoreError(f"run {c.upload.run_id} is not open")
            ev = handle.put_checkpoint(c.blob, bundle_id=c.bundle_id, purpose=c.purpose, states=list(c.states))
        except StoreError as e:  # disk full: the run pauses, the Trainer keeps its states and tries again
            paused = self.monitor.handle(M.RunPaused(c.upload.run_id, str(e), now + self.s.store_retry), now=now)
            return [*paused, M.Reply(P.UploadReply(stored=False, reason=f"cannot store the checkpoint: {e}"))]
        return self.monitor.handle(M.CheckpointStored(c.upload, c.states, ev.file), now=now)

    def _close_run(self, run_id: str) -> None:
        self.netmaker.close(run_id)
        handle = self.handles.pop(run_id, None)
        if handle is not None:
            try:
                handle.close()
            except AngelError:
                pass

    def _refuse(self, what: str, sender: str, detail: str) -> None:
        """Log a message refused from ``sender`` (at most every 10 s per kind and sender: an
        intruder must not be able to fill the log)."""
        now = time.monotonic()
        key = (what, sender)
        if now - self._refused.get(key, -1e9) < 10:
            return
        if len(self._refused) > 10_000:
            self._refused.clear()
        self._refused[key] = now
        log.warning("refused %s from %s: %s", what, sender, detail)

    # -- blobs -----------------------------------------------------------------------------
    def _serve_finals(self, req: Request) -> tuple[bytes, bytes]:
        """The final states of nets of a run, for the NetMaker (FeNNs a Task Net's data is
        harvested from; nets whose fitness routines it computes): each from its best checkpoint
        (the Monitor keeps no weights in memory); a run no longer open (a reused FeNN's), from
        its store."""
        run_id = req.key.rpartition("/")[2]
        msg = P.parse(P.FinalsRequest, req.payload)
        assert isinstance(msg, P.FinalsRequest)
        blob = finals_blob(self.store, self.monitor.runs.get(run_id), run_id, msg.net_ids)
        return blob, P.BlobMeta(sha256=P.sha256(blob), size=len(blob), kind="checkpoint").model_dump_json().encode()

    def _serve_ckpt(self, req: Request) -> tuple[bytes, bytes]:
        """A checkpoint by (run, hash), read from that run's own files (two runs of one descriptor
        make identical checkpoints, and each run prunes its own)."""
        found = P.key_ckpt(req.key)
        if found is None:
            raise StoreError("not a checkpoint key: angel/coord/ckpt/<run>/<sha256>")
        run_id, h = found
        blob = checkpoint_blob(self.store, self.monitor.runs.get(run_id), run_id, h)
        return blob, P.BlobMeta(sha256=h, size=len(blob), kind="checkpoint").model_dump_json().encode()

    # -- CLI requests ----------------------------------------------------------------------
    def _serve_rpc(self, req: Request) -> bytes:
        """A CLI request, on one of the RPC threads. A submitted descriptor is checked here (YAML,
        every data file read in full, reused FeNNs looked up), off the event loop; only the run's
        creation happens on it."""
        msg = P.parse(P.CoordRequest, req.payload)
        if isinstance(msg, P.Submit):
            with self._checking:
                checked = check_submission(msg, self.store, self._data_roots())
            if isinstance(checked, P.SubmitReply):
                return checked.model_dump_json().encode()
            return self._ask("submit", (msg, checked), urgent=True)
        return self._ask("rpc", msg, urgent=True, timed=True)

    def _on_rpc(self, msg: object) -> bytes | Callable[[], bytes]:
        if isinstance(msg, P.Kill):
            return self._feed(M.KillAsked(msg))
        if isinstance(msg, P.Restart):
            return self._feed(M.RestartAsked(msg))
        if isinstance(msg, P.Shutdown):
            self.stop()
            return P.SimpleReply(ok=True, message="coordinator stopping").model_dump_json().encode()
        request = msg if isinstance(msg, P.StatusRequest) else P.StatusRequest(nets=False)
        return self._status(request)  # made and turned into JSON on the asking thread, not the loop

    def _on_submit(self, data: tuple[P.Submit, LoadedDescriptor]) -> bytes:
        msg, loaded = data
        stem = re.sub(r"[^A-Za-z0-9_-]", "-", loaded.name)[:40].strip("-") or "run"
        run_id = f"{stem}-{time.strftime('%Y%m%d-%H%M%S')}-{os.urandom(2).hex()}"
        handle = self.store.create(run_id, msg.descriptor, descriptor_file=descriptor_file(msg.filename))
        record_submission(self.store.path(run_id), msg)
        self.handles[run_id] = handle
        log.info("run %s submitted (%s)", run_id, loaded.name)
        self.netmaker.open(run_id, Maker(loaded), P.RunText(descriptor=msg.descriptor, filename=msg.filename,
                                                            base_dir=msg.base_dir))
        self._feed(M.RunOpened(run_id, loaded, time.time(), handle.segment))
        self.netmaker.resume(self.monitor.runs[run_id])
        self._feed(M.Advance())
        handle.flush()
        return P.SubmitReply(ok=True, run_id=run_id).model_dump_json().encode()

    def _data_roots(self) -> tuple[Path, ...]:
        return self.s.data_roots or (Path.cwd(),)

    def _status(self, msg: P.StatusRequest) -> Callable[[], bytes]:
        """What the reply needs, copied on the loop (values, and the workers' latest statuses,
        which are replaced, never changed); the reply made from them on the asking thread."""
        runs, nets, total = self.monitor.status(msg)
        statuses, heard = list(self.workers.values()), dict(self.heard)
        now = time.time()
        coord: dict[str, float | int | str] = {
            "pid": os.getpid(), "host": self.host, "uptime": now - self.started,
            "runs_dir": str(self.s.runs), "queued_jobs": self.executor.queued_jobs(), "messages": self.messages,
            "preparing_jobs": self.monitor.preparing_jobs()}
        others = (self.netmaker.module, self.executor.module)  # processes of their own: each reports once a second
        modules = [r for r in (m.row(now) for m in others) if r is not None]
        modules.append(monitor_row(self.monitor, host=self.host, pid=os.getpid(), started=self.started, beat=self._beat,
                                   messages=self.messages, waits=self.waits, others=others, now=now))
        # a run said to be over is over on disk too: `angel report` right after reads all of it
        ended = [self.handles[r.run_id] for r in runs if r.state in ("finished", "failed") and r.run_id in self.handles]

        def reply() -> bytes:
            for handle in ended:  # on the asking thread: the loop does not wait for the disk
                try:
                    handle.flush(timeout=30)
                except StoreError:
                    pass  # closed since (all written), or its store failed (the run pauses): answer anyway
            return status_json(P.StatusReply(coordinator=coord, runs=runs, workers=[], nets=[], nets_total=total,
                                             modules=modules), worker_rows(statuses, heard), nets)

        return reply

    # -- workers and Trainers --------------------------------------------------------------
    def _on_status(self, m: Message) -> None:
        wid = P.key_worker(m.key, "angel/worker", "/status")
        try:
            st = P.WorkerStatus.model_validate_json(m.payload)
        except ValueError:
            log.warning("dropped a malformed worker status on %s", m.key[:200])
            return
        if st.worker_id != wid:  # angel/worker/{wid}/status: only about itself
            self._refuse("a worker status", wid or m.key[:200], f"it is about {st.worker_id}")
            return
        now = time.time()
        before = self.workers.get(st.worker_id)
        if before is None:
            log.info("worker %s joined: host %s, %d slot%s, speed %.1f M weight adjustments/s, %s%s", st.worker_id,
                     st.host, st.slots, "s" if st.slots != 1 else "", st.speed / 1e6,
                     "available" if st.available else "unavailable", f" ({st.reason})" if st.reason else "")
        elif (before.available, before.action) != (st.available, st.action):
            log.info("worker %s is %s%s%s", st.worker_id, "available" if st.available else "unavailable",
                     f", its work told to {st.action}" if st.action != "run" else "",
                     f" ({st.reason})" if st.reason else "")
        self.workers[st.worker_id] = st
        self.heard[st.worker_id] = now
        if st.jobs:
            self._feed(M.WorkerListed(st.worker_id, tuple(j.job_id for j in st.jobs)))

    def _on_worker_alive(self, data: tuple[str, bool]) -> None:
        """A worker's token vanished: off the status table (what it means for its jobs, the
        Executor says: see _on_decisions)."""
        key, alive = data
        wid = P.key_worker(key, "angel/alive/worker")
        if not alive and wid is not None:
            if self.workers.pop(wid, None) is not None:
                log.info("worker %s left", wid)
            self.heard.pop(wid, None)

    # -- the Executor ----------------------------------------------------------------------
    def _on_executor_alive(self, data: tuple[str, bool]) -> None:
        self.executor.module.alive(*data)

    def _on_module_status(self, m: Message) -> None:
        try:
            st = P.ModuleStatus.model_validate_json(m.payload)
        except ValueError:
            return
        if self.netmaker.module.heartbeat(st):  # a NetMaker that begins to serve is told every run
            self.netmaker.resync([b for b in self.monitor.runs.values() if not b.finished])
            self._feed(M.Advance())  # and asks for nets where there is room
        if self.executor.module.heartbeat(st):
            self.executor.resync(self.monitor)  # an Executor that begins to serve starts from the Monitor's whole table

    def _on_decisions(self, m: Message) -> None:
        try:
            msg = P.ExecutorDecisions.model_validate_json(m.payload)
        except ValueError:
            log.warning("dropped malformed executor decisions")
            return
        if msg.executor != self.executor.serving:
            self._refuse("executor decisions", msg.executor, f"executor {self.executor.serving} serves")
            return
        for d in msg.decisions:
            if d.op == "place" and d.job is not None:
                self._feed(M.Placed(d.job, d.worker, d.queued, d.device, tuple(d.prefetch)))
            elif d.op == "release" and d.job is not None:
                self._feed(M.ReleaseAsked(d.job, d.worker, d.reason))
            elif d.op == "worker_gone":
                self.workers.pop(d.worker, None)
                self.heard.pop(d.worker, None)
                self._feed(M.WorkerGone(d.worker, tuple(d.jobs)))

    # -- the NetMaker ----------------------------------------------------------------------
    def _on_netmaker_alive(self, data: tuple[str, bool]) -> None:
        self.netmaker.alive(*data)

    def _on_trainer_alive(self, data: tuple[str, bool]) -> None:
        key, alive = data
        parsed = P.key_trainer(key, "angel/alive/trainer")
        if parsed is not None:
            self._feed(M.TrainerSeen(parsed[0], parsed[1], alive))

    def _on_fitness(self, m: Message) -> None:
        self.messages += 1
        parsed = P.key_trainer(m.key, "angel/fitness")
        try:
            f = P.FitnessReport.model_validate_json(m.payload)
        except ValueError:
            log.warning("dropped a malformed fitness message on %s", m.key[:200])
            return
        if parsed is None or parsed != (f.worker_id, f.job_id):  # angel/fitness/{wid}/{job}: about itself
            self._refuse("fitness", parsed[0] if parsed else m.key[:200], f"it is about {f.job_id} of {f.worker_id}")
            return
        self._feed(M.FitnessHeard(f))

    # -- reports: uploads and failures -----------------------------------------------------
    def _serve_report(self, req: Request) -> bytes:
        """A worker's report, on one of the report threads: who sent it and its hash are checked
        here and its checkpoint read by a decoder process (most of an upload's cost, off this
        interpreter's lock), then the loop decides."""
        msg = P.parse(P.ReportRequest, req.attachment or b"")
        assert isinstance(msg, (P.JobFailed, P.Upload))
        sender = P.key_worker(req.key, "angel/coord/report")  # with access control only it may ask there
        heard: M.JobFailedHeard | M.UploadHeard | _Misaddressed
        if sender is None or msg.worker_id != sender:
            heard = _Misaddressed(msg, sender or req.key[:200], req.key[:200])
        elif isinstance(msg, P.JobFailed):
            heard = M.JobFailedHeard(msg)
        elif P.sha256(req.payload) != msg.sha256 or len(req.payload) != msg.size:
            return P.UploadReply(stored=False, reason="checkpoint damaged in transit (sha256 mismatch); send it again",
                                 resend=True).model_dump_json().encode()
        else:
            heard = M.UploadHeard(msg, req.payload, *self.decoders.decode(req.payload, f"upload from {sender}"))
        return self._ask("report", heard, timeout=120, timed=True)

    def _on_report(self, heard: M.JobFailedHeard | M.UploadHeard | _Misaddressed) -> bytes:
        if isinstance(heard, _Misaddressed):
            msg = heard.msg
            self._refuse(msg.kind, heard.sender, f"it is about worker {msg.worker_id}")
            refusal = f"a report on {heard.key} may only be about that worker"
            if isinstance(msg, P.JobFailed):
                return P.SimpleReply(ok=False, message=refusal).model_dump_json().encode()
            return P.UploadReply(stored=False, reason=refusal).model_dump_json().encode()
        return self._feed(heard)

    def _on_made(self, m: Message) -> None:
        try:
            msg = P.NetMakerMade.model_validate_json(m.payload)
        except ValueError:
            log.warning("dropped a malformed answer from the netmaker")
            return
        made = False
        for a in self.netmaker.answers(msg, self.monitor.runs):
            if isinstance(a, M.DataPrepared):
                self._feed(a)
            elif isinstance(a, M.Unresumable):
                log.error("run %s: %s", a.run_id, a.why)
                self._close_run(a.run_id)
                self._feed(a)
            else:
                made |= isinstance(a, NetsMade)
                self._feed(a)
        if self.netmaker.wants_again() or made:
            self._feed(M.Advance())  # more room may be left, or a want came due meanwhile: ask again at once

    # -- placing work ----------------------------------------------------------------------
    def _on_tick(self, _: object) -> None:
        now = time.time()
        why = self.s.fence() if self.s.fence is not None else None
        if why is not None:  # a newer Monitor holds the store: answer nothing more, write nothing more
            log.error("%s: this Monitor stops serving", why)
            self.fenced = why
            self.stop()
            return
        self.executor.flush()  # progress and the rest: new work went at once (see _dispatch)
        self.netmaker.expire(now)
        self._check_stores(now)
        if self._held:
            self._retry_held(now)
        if self.monitor.paused:
            self._retry_paused(now)
        if now - self._advanced > 1.0:
            self._advanced = now
            self._feed(M.Advance())
        for wid in list(self.workers):  # off the status table (the Executor decides what it means)
            if now - self.heard.get(wid, now) > self.s.worker_silence:
                self._on_worker_alive((P.alive_worker(wid), False))

    def _assign(self, c: M.SendAssign) -> None:
        resume_hash = None
        if c.resume_file is not None:
            book = self.monitor.runs[c.run_id]
            resume_hash = book.sha.get(c.resume_file)
            if resume_hash is None:  # after a restart: hash the stored file
                resume_hash = P.sha256(self.store.checkpoint_bytes(c.run_id, c.resume_file))
                book.remember(resume_hash, c.resume_file)
        assign = P.Assign(run_id=c.run_id, job_id=c.job_id, nets=list(c.nets), data=c.data, resume=resume_hash,
                          queued=c.queued, snapshot_seconds=self.s.snapshot_seconds, precision=c.precision,
                          engine=c.engine, device=c.device, judge_epochs=list(c.judge_epochs),
                          prune_nets=list(c.prune_nets), routines=list(c.routines), prefetch=list(c.prefetch))
        self.pool.submit(self._send_assign, c.worker_id, assign)

    def _send_assign(self, wid: str, assign: P.Assign) -> None:
        try:
            reply = P.AssignReply.model_validate_json(
                self.bus.ask(P.worker_rpc(wid), assign.model_dump_json().encode(), timeout=15))
            ok, reason, busy = reply.accepted, reply.reason, reply.busy
        except (BusError, ValueError) as e:
            ok, reason, busy = False, str(e), False
        self.inbox.put(_Ev("assigned", M.AssignAnswered(assign.job_id, wid, ok, reason, busy)))

    def _on_assigned(self, ev: M.AssignAnswered) -> None:
        self._feed(ev)

    def _send_control(self, wid: str, c: P.Control) -> None:
        def send() -> None:
            try:
                self.bus.ask(P.worker_rpc(wid), c.model_dump_json().encode(), timeout=10)
            except BusError as e:
                log.warning("control %s to %s: %s", c.action, wid, e)

        self.pool.submit(send)
