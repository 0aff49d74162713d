"""The coordinator (``angel up``): the server around the NetMaker, Executor and Monitor state machines.

Each module's decisions are a pure state machine: :class:`~angel.netmaker.state.NetMakerState`
(choose, make, bundle), :class:`~angel.executor.ExecutorState` (machines by speed, placements,
moves) and :class:`~angel.monitor.MonitorState` (every net and job: who may speak for an attempt,
losses and restarts, endings, recovery). This module does their I/O: it is a client of its
router (``angel.router``), turns what arrives — CLI requests, worker status, fitness, uploads,
workers and Trainers appearing and vanishing — into events, handles them on one thread in order
(CLI requests jump the queue), and carries out the commands the state machines return: write the
run store, send controls and assignments, prepare data sets on data threads, answer requests.

The run store's event log is the durable truth: a restarted coordinator folds it
(:class:`~angel.store.RunState`), rebuilds the NetMaker from the recorded choices and the
Monitor from the recorded nets (:class:`~angel.monitor.RunRecovered`), and adopts the Trainers
still at work.
"""

from __future__ import annotations

import collections
import concurrent.futures
import json
import logging
import math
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

from angel import events as E
from angel import monitor as M
from angel import protocol as P
from angel.bus import Bus, BusConfig, Message, Request
from angel.decoders import Decoders
from angel.descriptor import LoadedDescriptor, loads
from angel.exceptions import AngelError, BusError, DescriptorError, StoreError
from angel.netmaker.data import reused_fenn
from angel.netmaker.maker import Maker
from angel.netmaker import ChoiceResult
from angel.netmaker.state import NetsMade, NetsReopened, WantNets, choice_from_json
from angel.netmaker.wire import result_to_wire
from angel.module_server import ServingModule
from angel.netmaker_link import NetMakerLink
from angel.store import FileRunStore, RunHandle, RunState
from mammoth_core.atomic import atomic_write
from mammoth_core.checkpoint import states_to_bytes
from mammoth_core.exceptions import MammothError
from mammoth_core.state import NetState

__all__ = ["CoordinatorSettings", "Coordinator"]

log = logging.getLogger("angel.coordinator")

ORDERS_PER_MESSAGE = 5000  # ~150 bytes each: well under protocol.MAX_MESSAGE_BYTES


@dataclass(frozen=True)
class CoordinatorSettings:
    runs: Path
    connect: tuple[str, ...]
    lease_ms: int = 3000
    tick: float = 0.2
    max_restarts: int = 10  # per job, for Trainers that die (a crashing bug gives up sooner)
    max_crashes: int = 3  # Trainer exits with an error code (not a signal): likely a bug, not a machine
    snapshot_every: int = 25  # default upload interval (epochs) when a stage asks for none
    worker_silence: float = 30.0  # a worker with no status for this long leaves the status table
    store_retry: float = 5.0  # seconds between attempts to reopen a run whose store failed
    data_roots: tuple[Path, ...] = ()  # folders submitted descriptors may read NPZ files from
    bus_extra: dict[str, object] = field(default_factory=dict)  # zenoh config: TLS, credentials
    # None while this Monitor holds the run store's lease, else who does (angel.store.Fence)
    fence: Callable[[], str | None] | None = None
    decoders: int = 1  # helper processes that read uploads (angel.decoders); 0: the report threads do


HELD_RETRY = 1.0  # seconds between tries to open a run another writer holds
# report threads: each checks and decodes one upload (a few ms) and then waits, while the loop
# decides and the store makes it durable; several keep the loop fed under a farm's uploads
REPORT_THREADS = 8


def _descriptor_file(filename: str) -> str:
    """The descriptor's file name in its run directory: the submitted name made safe, or ``descriptor.yaml``."""
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(filename).name).lstrip("._-")[:100]
    return name if name.endswith((".yaml", ".yml")) else "descriptor.yaml"


def _told(e: M.EndedNet) -> P.ToldResult:
    """A net's ending as its chooser learns it; the fitness routines besides sse (of a net that
    finished or stopped) are named in ``evaluate``: the NetMaker computes them from its best weights."""
    ok = e.status in ("finished", "stopped")
    fitness = {"sse": math.inf if e.best_test_error is None else e.best_test_error} if ok else {}
    return result_to_wire(ChoiceResult(e.made.choice, status=e.status, fitness=fitness, best_epoch=e.best_epoch,
                                       epochs=e.epochs, weight_adjustments=e.weight_adjustments, reason=e.reason),
                          evaluate=[f for f in e.made.fitness if f != "sse"] if ok else [])


def _order(c: M.ExecutorOrder) -> P.Order:
    """The Monitor's command to the Executor as its wire message."""
    if isinstance(c, M.Enqueue):
        return P.Order(op="enqueue", job=c.job, work=c.work, front=c.front)
    if isinstance(c, M.Unplace):
        return P.Order(op="unplace", job=c.job)
    if isinstance(c, M.Started):
        return P.Order(op="started", job=c.job, worker=c.worker_id)
    if isinstance(c, M.Progress):
        return P.Order(op="progress", job=c.job, work=c.work)
    if isinstance(c, M.Refusal):
        return P.Order(op="refused", job=c.job, worker=c.worker_id, busy=c.busy)
    return P.Order(op="adopt", job=c.job, worker=c.worker_id, work=c.work)


@dataclass
class _Ev:
    kind: str
    data: Any = None
    reply: concurrent.futures.Future[bytes | Callable[[], P.StatusReply]] | None = None
    at: float = 0.0  # when it was queued (monotonic), for the kinds whose wait is measured


@dataclass(frozen=True)
class _Misaddressed:
    """A report whose key names another worker than the one it is about: refused, and logged."""

    msg: P.JobFailed | P.Upload
    sender: str
    key: str


LAG_WINDOW = 10.0  # seconds of queue waits ModuleRow.waited_ms summarises
_TIMED = ("fitness", "report")


class _Waits:
    """How long messages of each timed kind waited in the loop's queue, over the last LAG_WINDOW s."""

    def __init__(self) -> None:
        self.seen: dict[str, collections.deque[tuple[float, float]]] = {k: collections.deque() for k in _TIMED}
        self._summary: tuple[float, dict[str, float]] = (-1e9, {})

    def add(self, kind: str, queued: float, now: float) -> None:
        q = self.seen[kind]
        q.append((now, now - queued))
        while q and q[0][0] < now - LAG_WINDOW:
            q.popleft()
        if len(q) > 10_000:  # a flood: the newest are what matters
            q.popleft()

    def summary(self, now: float) -> dict[str, float]:
        """p50, p95 and max of each kind (recomputed at most once a second: status stays cheap)."""
        if now - self._summary[0] < 1.0:
            return self._summary[1]
        out: dict[str, float] = {}
        for kind, q in self.seen.items():
            waits = sorted(w for t, w in q if t >= now - LAG_WINDOW)
            if waits:
                out |= {f"{kind}_p50": 1000 * waits[len(waits) // 2],
                        f"{kind}_p95": 1000 * waits[min(len(waits) - 1, int(0.95 * len(waits)))],
                        f"{kind}_max": 1000 * waits[-1]}
        self._summary = (now, out)
        return out


class Coordinator:
    def __init__(self, settings: CoordinatorSettings, bus: Bus | None = None) -> None:
        self.s = settings
        self.s.runs.mkdir(parents=True, exist_ok=True)
        self.store = FileRunStore(self.s.runs / "runs", fence=settings.fence)
        self.fenced: str | None = None  # why this Monitor stopped serving: another holds the store
        self._held: dict[str, float] = {}  # runs another writer still held at recovery -> next try
        self.bus = bus or Bus(BusConfig(connect=settings.connect, lease_ms=settings.lease_ms,
                                        extra=dict(settings.bus_extra)))
        self.inbox: queue.Queue[_Ev] = queue.Queue()
        # CLI requests (status, submit, kill) jump the queue: a farm's backlog of uploads and
        # fitness must not make `angel status` wait; worker events keep their order among themselves
        self.urgent: queue.SimpleQueue[_Ev] = queue.SimpleQueue()
        self.monitor = M.MonitorState(max_restarts=settings.max_restarts, max_crashes=settings.max_crashes,
                                      snapshot_every=settings.snapshot_every)
        self._orders: list[M.ExecutorOrder] = []  # for the Executor, sent at the next tick
        self.netmaker = NetMakerLink(self.bus, self._refuse)
        self.executor = ServingModule("executor", log, "nothing is placed")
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
        self.waits = _Waits()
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
        self._orders.clear()  # the executor gets the recovered table whole, once it is seen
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
            if ev.reply is not None:
                self._reply_when_durable(ev.reply, out if isinstance(out, bytes) or callable(out) else b"")
        except Exception as e:  # one bad message must not stop the coordinator
            if ev.reply is not None:
                ev.reply.set_exception(e)
            elif not isinstance(e, StoreError):  # a failed store pauses its run at the next tick
                log.exception("while handling %s", ev.kind)

    def _reply_when_durable(self, fut: concurrent.futures.Future[bytes | Callable[[], P.StatusReply]],
                            out: bytes | Callable[[], P.StatusReply]) -> None:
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
        fut: concurrent.futures.Future[bytes | Callable[[], P.StatusReply]] = concurrent.futures.Future()
        if urgent:
            self.urgent.put(_Ev(kind, data, fut))
            self.inbox.put(_Ev("wake"))  # the loop may be waiting on the main queue
        else:
            self.inbox.put(_Ev(kind, data, fut, at=time.monotonic() if timed else 0.0))
        out = fut.result(timeout)
        return out if isinstance(out, bytes) else out().model_dump_json().encode()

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
                self._orders.append(c)  # made into messages once a tick: see _flush_orders
            elif isinstance(c, M.Prepare):
                self.netmaker.prepare(c.run_id, c.bundle_id, c.made.choice)
            elif isinstance(c, M.Ended):
                self.netmaker.ended(c.run_id, [(n.made.net_id, _told(n)) for n in c.nets])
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

    # -- a run whose store cannot be written (disk full, I/O error) ------------------------
    def _check_stores(self, now: float) -> None:
        for run_id, handle in list(self.handles.items()):
            why = handle.failure
            if why is not None:
                log.error("run %s: its store cannot be written: %s (retrying every %g s)", run_id, why,
                          self.s.store_retry)
                self._feed(M.RunPaused(run_id, why, now + self.s.store_retry))

    def _retry_paused(self, now: float) -> None:
        for run_id, p in list(self.monitor.paused.items()):
            if now < p.retry_at:
                continue
            try:
                self._resume_run(run_id, self.store.state(run_id))
            except (AngelError, MammothError, OSError, MemoryError) as e:
                self._close_run(run_id)
                self._feed(M.ResumeFailed(run_id, str(e) or type(e).__name__, now + self.s.store_retry))
                continue
            log.info("run %s resumed: its store can be written again", run_id)

    # -- blobs -----------------------------------------------------------------------------
    def _serve_finals(self, req: Request) -> tuple[bytes, bytes]:
        """The final states of nets of a run, for the NetMaker (FeNNs a Task Net's data is
        harvested from; nets whose fitness routines it computes): each from its best checkpoint
        (the Monitor keeps no weights in memory); a run no longer open (a reused FeNN's), from
        its store."""
        run_id = req.key.rpartition("/")[2]
        msg = P.parse(P.FinalsRequest, req.payload)
        assert isinstance(msg, P.FinalsRequest)
        book = self.monitor.runs.get(run_id)
        states: list[NetState] = []
        files: dict[str, dict[str, NetState]] = {}  # a bundle's checkpoint, read once
        for net_id in msg.net_ids:
            n = book.nets.get(net_id) if book is not None else None
            if n is None:
                states.append(reused_fenn(self.store, run_id, net_id))
            elif n.best_file is not None:
                if n.best_file not in files:
                    files[n.best_file] = {s.net_id: s for s in self.store.load_checkpoint(run_id, n.best_file)}
                found = files[n.best_file].get(net_id)
                if found is None:
                    raise StoreError(f"the best checkpoint of {net_id} does not hold it")
                states.append(found)
            else:
                raise StoreError(f"net {net_id} of run {run_id} has no final state")
        blob = states_to_bytes(states)
        return blob, P.BlobMeta(sha256=P.sha256(blob), size=len(blob), kind="checkpoint").model_dump_json().encode()

    def _serve_ckpt(self, req: Request) -> tuple[bytes, bytes]:
        """A checkpoint by (run, hash), read from that run's own files (two runs of one descriptor
        make identical checkpoints, and each run prunes its own)."""
        found = P.key_ckpt(req.key)
        if found is None:
            raise StoreError("not a checkpoint key: angel/coord/ckpt/<run>/<sha256>")
        run_id, h = found
        book = self.monitor.runs.get(run_id)
        for f in reversed(list(book.blobs.get(h, ())) if book is not None else []):
            try:
                blob = self.store.checkpoint_bytes(run_id, f)
            except StoreError:
                continue  # that file was pruned: another may hold the same bytes
            if P.sha256(blob) == h:
                return blob, P.BlobMeta(sha256=h, size=len(blob), kind="checkpoint").model_dump_json().encode()
        raise StoreError(f"run {run_id} has no checkpoint {h[:12]}")

    # -- CLI requests ----------------------------------------------------------------------
    def _serve_rpc(self, req: Request) -> bytes:
        """A CLI request, on one of the RPC threads. A submitted descriptor is checked here (YAML,
        every data file read in full, reused FeNNs looked up), off the event loop; only the run's
        creation happens on it."""
        msg = P.parse(P.CoordRequest, req.payload)
        if isinstance(msg, P.Submit):
            with self._checking:
                checked = self._check_submit(msg)
            if isinstance(checked, P.SubmitReply):
                return checked.model_dump_json().encode()
            return self._ask("submit", (msg, checked), urgent=True)
        return self._ask("rpc", msg, urgent=True)

    def _on_rpc(self, msg: object) -> bytes | Callable[[], P.StatusReply]:
        if isinstance(msg, P.Kill):
            return self._feed(M.KillAsked(msg))
        if isinstance(msg, P.Restart):
            return self._feed(M.RestartAsked(msg))
        if isinstance(msg, P.Shutdown):
            self.stop()
            return P.SimpleReply(ok=True, message="coordinator stopping").model_dump_json().encode()
        request = msg if isinstance(msg, P.StatusRequest) else P.StatusRequest(nets=False)
        return self._status(request)  # made and turned into JSON on the asking thread, not the loop

    def _check_submit(self, msg: P.Submit) -> LoadedDescriptor | P.SubmitReply:
        """Everything about a submission that can be checked before a run exists (off the loop)."""
        base = Path(msg.base_dir) if msg.base_dir else None
        try:
            loaded = loads(msg.descriptor, file=msg.filename, base_dir=base, data_roots=self._data_roots(),
                           verify_data=True)
        except DescriptorError as e:
            return P.SubmitReply(ok=False, errors=[str(p) for p in e.problems] or [str(e)])
        errors = []
        for name in loaded.order:
            for src in loaded.fenn_sources(name):
                if src.reuse is not None:
                    try:
                        state = reused_fenn(self.store, src.reuse.run, src.reuse.net)
                    except (AngelError, MammothError) as e:
                        errors.append(f"stages.{name}: reused FeNN {src.reuse.net}: {e}")
                        continue
                    if tuple(state.spec.layers) != tuple(src.reuse.layers):
                        errors.append(f"stages.{name}: reused FeNN {src.reuse.net} of run {src.reuse.run} is "
                                      f"{state.spec}, not {'-'.join(map(str, src.reuse.layers))}")
        if errors:
            return P.SubmitReply(ok=False, errors=errors)
        return loaded

    def _on_submit(self, data: tuple[P.Submit, LoadedDescriptor]) -> bytes:
        msg, loaded = data
        base = Path(msg.base_dir) if msg.base_dir else None
        stem = re.sub(r"[^A-Za-z0-9_-]", "-", loaded.name)[:40].strip("-") or "run"
        run_id = f"{stem}-{time.strftime('%Y%m%d-%H%M%S')}-{os.urandom(2).hex()}"
        handle = self.store.create(run_id, msg.descriptor, descriptor_file=_descriptor_file(msg.filename))
        meta = {"base_dir": str(base) if base else None, "filename": msg.filename}
        atomic_write(self.s.runs / "runs" / run_id / "submit.json", json.dumps(meta))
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

    def _status(self, msg: P.StatusRequest) -> Callable[[], P.StatusReply]:
        """What the reply needs, copied on the loop (values, and the workers' latest statuses,
        which are replaced, never changed); the reply made from them on the asking thread."""
        runs, nets, total = self.monitor.status(msg)
        statuses, heard = list(self.workers.values()), dict(self.heard)
        coord: dict[str, float | int | str] = {
            "pid": os.getpid(), "host": self.host, "uptime": time.time() - self.started,
            "runs_dir": str(self.s.runs), "queued_jobs": self._queued_jobs(), "messages": self.messages,
            "preparing_jobs": self.monitor.preparing_jobs()}
        modules = self._modules()

        def reply() -> P.StatusReply:
            workers = [P.WorkerRow(worker_id=w.worker_id, host=w.host, speed=w.speed, available=w.available,
                                   action=w.action, reason=w.reason, slots=w.slots, jobs=[j.job_id for j in w.jobs],
                                   seen=heard.get(w.worker_id, w.sent), threads=w.threads,
                                   job_threads={j.job_id: j.threads for j in w.jobs if j.threads})
                       for w in statuses]
            return P.StatusReply(coordinator=coord, runs=runs, workers=workers, nets=M.net_rows(nets),
                                 nets_total=total, modules=modules)

        return reply

    def _queued_jobs(self) -> int:
        """Jobs in the Executor's queue, as its last heartbeat said."""
        st = self.executor.status
        return st.row.queues.get("queued", 0) if st is not None else 0

    def _modules(self) -> list[P.ModuleRow]:
        """Each module's status. The NetMaker and the Executor are processes of their own and
        report once a second (their heartbeat age counts on from when that report arrived); the
        Monitor is this process (its heartbeat: the time since its loop last handled an event)."""
        now = time.time()
        modules = (self.netmaker.module, self.executor)
        rows = [r for r in (m.row(now) for m in modules) if r is not None]
        mon = self.monitor
        jobs = [j for b in mon.runs.values() for j in b.jobs.values() if j.state != "done"]
        live = sum(b.live() for b in mon.runs.values())
        missing = [m.name for m in modules if m.status is None]
        rows.append(P.ModuleRow(name="monitor", host=socket.gethostname(), pid=os.getpid(), uptime=now - self.started,
                                heartbeat_age=max(0.0, now - self._beat),
                                queues={"runs": len(mon.runs), "paused": len(mon.paused), "nets_live": live,
                                        "jobs_waiting": sum(1 for j in jobs if j.state == "waiting"),
                                        "jobs_given": sum(1 for j in jobs if j.state == "given"),
                                        "preparing": mon.preparing_jobs(),
                                        "messages": self.messages},
                                doing=f"{live} nets queued or running in {len(mon.runs)} runs"
                                      + "".join(f"; no {n} heard from" for n in missing),
                                waited_ms=self.waits.summary(time.monotonic())))
        return rows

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
        self.executor.alive(*data)

    def _resync(self) -> None:
        """The Monitor's whole job table to the Executor serving now (it replaces what it had)."""
        orders = []
        for book in self.monitor.runs.values():
            for job in book.jobs.values():
                work = self.monitor.work_left(book, job)
                if job.state == "given" and job.worker is not None:
                    orders.append(P.Order(op="adopt", job=job.key, worker=job.worker, work=work))
                elif job.state == "waiting" and not job.preparing and job.nets:
                    orders.append(P.Order(op="enqueue", job=job.key, work=work))
        self._orders.clear()  # superseded by the table itself
        for i in range(0, max(1, len(orders)), ORDERS_PER_MESSAGE):  # the first replaces, the rest add
            self._send_orders(P.ExecutorOrders(orders=orders[i:i + ORDERS_PER_MESSAGE], resync=i == 0))

    def _send_orders(self, msg: P.ExecutorOrders) -> None:
        try:
            self.bus.put(P.K_EXECUTOR_ORDERS, msg.model_dump_json().encode())
        except BusError as e:
            log.warning("orders to the executor not sent: %s", e)

    def _flush_orders(self) -> None:
        """Send the orders gathered since the last tick, in order, with only the latest progress
        of each job (every fitness message makes one: a fleet's worth would be a message each)."""
        if self._orders:
            latest = {o.job: i for i, o in enumerate(self._orders) if isinstance(o, M.Progress)}
            orders = [_order(o) for i, o in enumerate(self._orders) if not isinstance(o, M.Progress) or latest[o.job] == i]
            self._orders = []
            for i in range(0, len(orders), ORDERS_PER_MESSAGE):
                self._send_orders(P.ExecutorOrders(orders=orders[i:i + ORDERS_PER_MESSAGE]))

    def _on_module_status(self, m: Message) -> None:
        try:
            st = P.ModuleStatus.model_validate_json(m.payload)
        except ValueError:
            return
        if self.netmaker.module.heartbeat(st):  # a NetMaker that begins to serve is told every run
            self.netmaker.resync([b for b in self.monitor.runs.values() if not b.finished])
            self._feed(M.Advance())  # and asks for nets where there is room
        if self.executor.heartbeat(st):
            self._resync()  # an Executor that begins to serve starts from the Monitor's whole table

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
                self._feed(M.Placed(d.job, d.worker, d.queued))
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
        if made:
            self._feed(M.Advance())  # more room may be left: ask again at once

    # -- placing work ----------------------------------------------------------------------
    def _on_tick(self, _: object) -> None:
        now = time.time()
        why = self.s.fence() if self.s.fence is not None else None
        if why is not None:  # a newer Monitor holds the store: answer nothing more, write nothing more
            log.error("%s: this Monitor stops serving", why)
            self.fenced = why
            self.stop()
            return
        self._flush_orders()  # the Executor ticks at this rate too: sooner would buy nothing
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
                          queued=c.queued)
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

    # -- recovery --------------------------------------------------------------------------
    def _recover(self) -> None:
        """Reopen every unfinished run from the store. A run that cannot be resumed is shown as
        failed with its reason (and tried again at the next start); it never stops the others,
        nor the coordinator."""
        try:
            for key in self.bus.alive(P.K_ALIVE_TRAINER, timeout=2):
                parsed = P.key_trainer(key, "angel/alive/trainer")
                if parsed is not None:
                    self.monitor.trainers.add(parsed)
        except BusError:
            pass
        for run_id in self.store.runs():
            try:
                state = self.store.state(run_id)
                if state.status.is_over():
                    continue
                self._resume_run(run_id, state)
            except StoreError as e:
                if e.holder_pid is None:
                    self._unresumable(run_id, e)
                    continue
                # a Monitor that has just lost the lease to this one closes its runs within a tick
                self._held[run_id] = time.time() + HELD_RETRY
                self._close_run(run_id)
                self._feed(M.Unresumable(run_id, f"{e}: trying again every {HELD_RETRY:g} s"))
            except Exception as e:  # whatever one run's record holds, the others resume
                self._unresumable(run_id, e)

    def _unresumable(self, run_id: str, e: Exception) -> None:
        """Called while ``e`` is being handled."""
        why = "not enough memory" if isinstance(e, MemoryError) else str(e) or type(e).__name__
        if not isinstance(e, (AngelError, MammothError, OSError, MemoryError)):
            log.exception("cannot resume run %s", run_id)
        log.error("cannot resume run %s: %s", run_id, why)
        self._close_run(run_id)
        self._feed(M.Unresumable(run_id, f"cannot resume: {why}; once the cause is fixed, restart "
                                         "the coordinator to try again"))

    def _retry_held(self, now: float) -> None:
        """Runs another writer held at recovery: resumed once it lets them go."""
        for run_id, at in list(self._held.items()):
            if now < at:
                continue
            try:
                self._resume_run(run_id, self.store.state(run_id))
            except StoreError as e:
                self._close_run(run_id)
                if e.holder_pid is not None:
                    self._held[run_id] = now + HELD_RETRY
                    continue
                del self._held[run_id]
                self._unresumable(run_id, e)
                continue
            except Exception as e:
                del self._held[run_id]
                self._unresumable(run_id, e)
                continue
            del self._held[run_id]
            log.info("run %s resumed: its store was let go by the writer that held it", run_id)

    def _resume_run(self, run_id: str, state: RunState) -> None:
        """Reopen a run (a new log segment): the NetMaker re-makes its recorded choices, the
        Monitor gets back every net and job from the record."""
        meta_path = self.s.runs / "runs" / run_id / "submit.json"
        meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
        text = self.store.descriptor(run_id)
        loaded = loads(text, file=meta.get("filename"), base_dir=meta.get("base_dir"), data_roots=self._data_roots())
        handle = self.handles[run_id] = self.store.open(run_id)
        chosen = self.store.nets(run_id)
        choices = tuple(choice_from_json(str(c.hyperparameters["choice"])) for c in chosen)
        batches = tuple(tuple(c.net_id for c in ev.nets) for ev in self.store.replay(run_id)
                        if isinstance(ev, E.NetsChosen))
        maker = Maker(loaded)
        made, original = maker.remake(choices, batches)
        self.netmaker.open(run_id, maker, P.RunText(descriptor=text, filename=meta.get("filename") or "descriptor.yaml",
                                                    base_dir=meta.get("base_dir")))
        created = state.created_ns / 1e9 if state.created_ns else time.time()
        self._feed(M.RunRecovered(run_id, loaded, created, handle.segment, tuple(made), original,
                                  dict(state.nets), frozenset(self.monitor.trainers)))
        self.netmaker.resume(self.monitor.runs[run_id])  # with the results known so far
