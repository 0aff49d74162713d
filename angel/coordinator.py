"""The coordinator: NetMaker, Executor, Monitor and run store in one process (``angel up``).

It is a client of its router (``angel.router``), so workers stay connected while it restarts.
Everything that arrives — CLI requests, worker status, fitness, uploads, workers and Trainers
appearing and vanishing — is turned into an event on a queue (CLI requests on a second one,
served first) and handled on one thread, in
order; decisions about placement are :class:`~angel.executor.ExecutorState`'s, the record of
every net is the run store's event log (:class:`~angel.store.RunState` is its fold), and a
restarted coordinator rebuilds everything from that log.

Per run (:class:`RunCtx`):

* **NetMaker.** The descriptor's :class:`~angel.netmaker.StagedChooser` proposes nets while fewer
  than ``concurrency`` are live; the :class:`~angel.netmaker.Maker` makes them and groups them into
  bundles. Choosing is deterministic given the run's seed, so a recovering coordinator re-derives
  exactly the nets the log says were chosen.
* **Data** is materialised here (generated or read from NPZ, modalities selected; a Task Net's
  data is its FeNN winners' harvested hidden activations), stored once by content hash under
  ``<runs>/data/`` and served to workers by that hash.
* **Jobs.** A bundle is a job; each start is an *attempt* with its own id (``bundle~2``), so a
  Trainer is identified by its liveliness token. A job whose Trainer vanishes without handing its
  work back is restarted from the bundle's latest checkpoint on another machine — never left
  "running", never run twice at once, never from scratch when a checkpoint exists.
* **Results.** A Trainer's final upload holds every net's full state and history; the complete
  fitness curves are written to the store from it (so gaps in the live stream during a
  coordinator outage lose nothing), and the chooser sees the results.
"""

from __future__ import annotations

import concurrent.futures
import heapq
import json
import logging
import math
import os
import queue
import re
import socket
import threading
import time
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

import mammoth_core._numerics  # noqa: F401  (flush denormals before torch starts its threads)

from angel import events as E
from angel import protocol as P
from angel.bus import Bus, BusConfig, Message, Request
from angel.descriptor import LoadedDescriptor, loads
from angel.exceptions import AngelError, BusError, DescriptorError, StoreError
from angel.executor import ExecutorState, ProbeWorker, ReleaseJob, StartJob
from angel.fitness import evaluate
from angel.netmaker import History, NetChoice, NetResult, StagedChooser, Winner
from angel.netmaker.maker import Bundle, DataRef, MadeNet, Maker
from angel.store import FileRunStore, NetPhase, RunHandle
from mammoth_core.checkpoint import states_from_bytes
from mammoth_core.data.dataset import Dataset
from mammoth_core.data.npz import load_npz, save_npz
from mammoth_core.exceptions import MammothError
from mammoth_core.mammoth import ActivationCache, FrozenNet, task_dataset
from mammoth_core.mlp import forward
from mammoth_core.train import NetState

__all__ = ["CoordinatorSettings", "Coordinator", "choice_to_json", "choice_from_json"]

log = logging.getLogger("angel.coordinator")

SUCCESS = {"finished", "stopped"}
FITNESS_ROWS_PER_EVENT = 4096  # a finished bundle's curves: (net, epoch) rows per fitness event
ATTEMPTS_PER_SEGMENT = 1000  # a job's attempt numbers in the n-th coordinator start begin at 1000 (n - 1)


@dataclass(frozen=True)
class CoordinatorSettings:
    runs: Path
    connect: tuple[str, ...]
    lease_ms: int = 3000
    tick: float = 0.2
    max_restarts: int = 10  # per job, for Trainers that die (a crashing bug gives up sooner)
    max_crashes: int = 3  # Trainer exits with an error code (not a signal): likely a bug, not a machine
    snapshot_every: int = 25  # default upload interval (epochs) when a stage asks for none
    move_cost: float = 10.0
    worker_silence: float = 30.0  # a worker with no status for this long is treated as gone
    start_timeout: float = 60.0  # a start neither confirmed by fitness nor refused by then is retried elsewhere
    store_retry: float = 5.0  # seconds between attempts to reopen a run whose store failed
    data_roots: tuple[Path, ...] = ()  # folders submitted descriptors may read NPZ files from
    bus_extra: dict[str, object] = field(default_factory=dict)  # zenoh config: TLS, credentials


# ----------------------------------------------------------------------------------------------
# choices survive restarts: serialised into the chosen net's record
# ----------------------------------------------------------------------------------------------
def choice_to_json(c: NetChoice) -> str:
    return json.dumps({
        "stage": c.stage, "layers": list(c.layers), "lr": c.learning_rate, "m": c.momentum,
        "winners": [[w.source, w.rank, w.net_id, list(w.layers)] for w in c.winners],
        "repeat": c.repeat, "max_epochs": c.max_epochs,
    })


def choice_from_json(text: str) -> NetChoice:
    d = json.loads(text)
    return NetChoice(d["stage"], tuple(d["layers"]), float(d["lr"]), float(d["m"]),
                     tuple(Winner(s, int(r), n, tuple(ls)) for s, r, n, ls in d["winners"]),
                     int(d["repeat"]), int(d["max_epochs"]))


def _job_key(run_id: str, bundle_id: str) -> str:
    """A job's key, unique across runs (two runs of one descriptor make the same bundle ids)."""
    return f"{run_id}.{bundle_id}"


def _descriptor_file(filename: str) -> str:
    """The descriptor's file name in its run directory: the submitted name made safe, or ``descriptor.yaml``."""
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(filename).name).lstrip("._-")[:100]
    return name if name.endswith((".yaml", ".yml")) else "descriptor.yaml"


def _attempt(job_id: str) -> int:
    """The attempt number of a job id ``<run>.<bundle>~<attempt>`` (-1 when it has none)."""
    tail = job_id.rpartition("~")[2]
    return int(tail) if tail.isdigit() else -1


# ----------------------------------------------------------------------------------------------
# data: materialised once, stored by content hash, served to workers
# ----------------------------------------------------------------------------------------------
class DataService:
    """Data sets by content hash. Safe to call from several threads: the coordinator materialises
    data (reads files, generates, harvests) on its data threads, never on its event loop, and
    serves blobs from its bus threads."""

    def __init__(self, root: Path) -> None:
        self.root = root / "data"
        self.root.mkdir(parents=True, exist_ok=True)
        self._raw: dict[str, Dataset] = {}  # generator/file key -> all modalities
        self._blobs: dict[str, bytes] = {}
        self.harvests = ActivationCache(root / "harvests")
        self._lock = threading.Lock()  # guards the dicts and the per-key locks
        self._making: dict[str, threading.Lock] = {}  # one materialisation of a key at a time
        self.harvesting = threading.Lock()  # the activation cache is not thread-safe

    def _key_lock(self, key: str) -> threading.Lock:
        with self._lock:
            return self._making.setdefault(key, threading.Lock())

    def raw(self, ref: DataRef) -> Dataset:
        base = ref.key.split("[")[0]
        with self._key_lock(base):
            with self._lock:
                found = self._raw.get(base)
            if found is not None:
                return found
            if ref.source == "npz":
                assert ref.path is not None
                ds = load_npz(ref.path)
            elif ref.scenario == "edges":
                from mammoth_core.data.edges import make_edges

                n = ref.exemplars or 900
                ds = make_edges(n, n, seed=ref.seed or 0)
            else:
                from mammoth_core.sim.data import make_dataset

                assert ref.scenario is not None
                ds = make_dataset(ref.scenario, exemplars=ref.exemplars or 1000, seed=ref.seed or 0)
            with self._lock:
                self._raw[base] = ds
            return ds

    def put(self, ds: Dataset) -> str:
        h = ds.content_hash()
        path = self.root / f"{h}.npz"
        with self._key_lock(h):
            if not path.exists():
                save_npz(ds, path)
        return h

    def blob(self, h: str) -> bytes:
        with self._lock:
            found = self._blobs.get(h)
        if found is not None:
            return found
        path = self.root / f"{h}.npz"
        try:
            blob = path.read_bytes()
        except OSError:
            raise StoreError(f"no data set {h[:12]}") from None
        with self._lock:
            self._blobs[h] = blob
            while len(self._blobs) > 32:  # keep a few recent ones in memory
                self._blobs.pop(next(iter(self._blobs)))
        return blob


# ----------------------------------------------------------------------------------------------
# per-run bookkeeping
# ----------------------------------------------------------------------------------------------
@dataclass
class NetEntry:
    made: MadeNet
    state: str = "queued"  # queued | running | finished | stopped | diverged | killed | failed
    job: str | None = None  # bundle id
    epoch: int = 0
    test_error: float | None = None
    best_test_error: float | None = None
    best_epoch: int | None = None
    worker: str | None = None
    updated: float | None = None
    resume_file: str | None = None  # checkpoint file (run-relative) to continue from
    resume_epoch: int = 0
    moves: int = 0
    final: NetState | None = None


class Voice(Enum):
    """Who a message about a job comes from, as the coordinator's own record has it."""

    CURRENT = "current"  # the worker the job's current attempt was given to, about that attempt
    STALE = "stale"  # the worker an earlier attempt was given to, about that attempt
    STRANGER = "stranger"  # anyone else, or an attempt never given to that worker: refused


@dataclass(frozen=True)
class Attempt:
    """One start of a job: the worker it was given to and the nets it was given (``adopted``: found
    running by a restarted coordinator, which knows only which nets its bundle may hold)."""

    worker: str
    nets: frozenset[str]
    adopted: bool = False


@dataclass
class JobEntry:
    run_id: str
    bundle_id: str
    data_hash: str | None  # None while its data is being prepared (then it is in no queue yet)
    n_inputs: int
    n_outputs: int
    nets: list[str]  # net ids still to train in this job
    attempt: int = 0
    state: str = "queued"  # queued | starting | running | done
    worker: str | None = None
    resume_file: str | None = None
    accepted: bool = False  # the worker said it took the current attempt (its NetStarted is logged)
    restarts: int = 0
    moved_from: str | None = None
    move_reason: str = ""
    crashed: set[str] = field(default_factory=set)  # attempts whose Trainer exited with an error code
    floor: int = 0  # this coordinator's first attempt number: never reuse one an earlier start handed out
    attempts: dict[str, Attempt] = field(default_factory=dict)  # job id -> whom it was given, with what

    def voice(self, job_id: str, sender: str) -> Voice:
        """Whether ``sender`` may speak about attempt ``job_id``: only the worker it was given to;
        about the current attempt (it changes the job) or an earlier one (it is ignored)."""
        given = self.attempts.get(job_id)
        if given is None or given.worker != sender:
            return Voice.STRANGER
        return Voice.CURRENT if job_id == self.job_id else Voice.STALE

    def give(self, worker: str) -> None:
        """The current attempt goes to ``worker`` with the nets the job has now."""
        self.worker, self.accepted = worker, False
        self.attempts[self.job_id] = Attempt(worker, frozenset(self.nets))

    @property
    def preparing(self) -> bool:
        return self.data_hash is None

    @property
    def crashes(self) -> int:
        return len(self.crashed)

    def next_attempt(self) -> None:
        self.attempt = max(self.attempt + 1, self.floor)

    @property
    def key(self) -> str:
        return _job_key(self.run_id, self.bundle_id)

    @property
    def job_id(self) -> str:
        return f"{self.key}~{self.attempt}"


class RunCtx:
    def __init__(self, run_id: str, loaded: LoadedDescriptor, handle: RunHandle) -> None:
        self.run_id = run_id
        self.loaded = loaded
        self.handle = handle
        self.chooser = StagedChooser(loaded)
        self.maker = Maker(loaded)
        self.history = History()
        self.nets: dict[str, NetEntry] = {}
        self.jobs: dict[str, JobEntry] = {}
        self.finished = False
        self.failed: str | None = None  # why the run failed (it is finished then too)
        self.created = time.time()
        self.blobs: dict[str, list[str]] = {}  # checkpoint sha256 -> run-relative files holding it
        self.sha: dict[str, str] = {}  # checkpoint file -> its sha256
        # stages whose trained nets later stages read (FeNNs): only their final states stay in memory
        self.feeds = {src.stage for name in loaded.order for src in loaded.fenn_sources(name) if src.stage}

    def remember(self, sha: str, file: str) -> None:
        """A checkpoint file of this run and its content hash (served to Trainers by that hash)."""
        self.sha[file] = sha
        files = self.blobs.setdefault(sha, [])
        if file not in files:
            files.append(file)


# ----------------------------------------------------------------------------------------------
# the coordinator
# ----------------------------------------------------------------------------------------------
@dataclass
class _Ev:
    kind: str
    data: Any = None
    reply: concurrent.futures.Future[bytes] | None = None


@dataclass
class _Paused:
    ctx: RunCtx  # as it was when paused (for status)
    why: str
    retry_at: float


class Coordinator:
    def __init__(self, settings: CoordinatorSettings, bus: Bus | None = None) -> None:
        self.s = settings
        self.s.runs.mkdir(parents=True, exist_ok=True)
        self.store = FileRunStore(self.s.runs / "runs")
        self.data = DataService(self.s.runs)
        self.bus = bus or Bus(BusConfig(connect=settings.connect, lease_ms=settings.lease_ms,
                                        extra=dict(settings.bus_extra)))
        self.inbox: queue.Queue[_Ev] = queue.Queue()
        # CLI requests (status, submit, kill) jump the queue: a farm's backlog of uploads and
        # fitness must not make `angel status` wait; worker events keep their order among themselves
        self.urgent: queue.SimpleQueue[_Ev] = queue.SimpleQueue()
        self.runs: dict[str, RunCtx] = {}
        self.ex = ExecutorState(move_cost=settings.move_cost, start_timeout=settings.start_timeout)
        self.jobs: dict[str, tuple[str, str]] = {}  # job key -> (run id, bundle id)
        self.workers: dict[str, P.WorkerStatus] = {}
        self.heard: dict[str, float] = {}  # worker -> when its last status arrived (our clock, not its)
        # (worker, superseded attempt) -> when we last told that worker to kill it
        self._killed: dict[tuple[str, str], float] = {}
        self.paused: dict[str, _Paused] = {}  # runs whose store failed, until it can be written again
        self.unresumable: dict[str, str] = {}  # runs this start could not resume -> why (shown as failed)
        self.trainers: set[tuple[str, str]] = set()  # (worker, job id) alive
        self.pool = concurrent.futures.ThreadPoolExecutor(8, thread_name_prefix="coord-io")
        # data is read, generated and harvested here, never on the event loop
        self.prep = concurrent.futures.ThreadPoolExecutor(2, thread_name_prefix="coord-data")
        self._checking = threading.BoundedSemaphore(2)  # submitted descriptors checked at once
        self._refused: dict[tuple[str, str], float] = {}  # (what, sender) -> last logged refusal
        self.stopping = threading.Event()
        self.started = time.time()
        self.messages = 0
        self._advanced = 0.0

    # -- lifecycle -------------------------------------------------------------------------
    def start(self) -> None:
        b = self.bus
        # several at once: a descriptor being checked (seconds, for a large data file) must not
        # hold up `angel status` behind it
        b.serve(P.K_COORD_RPC, self._serve_rpc, threads=4)
        b.serve(P.K_COORD_REPORT, lambda r: self._ask("report", r, timeout=120))
        b.serve(P.K_COORD_DATA, self._serve_data)
        b.serve(P.K_COORD_CKPT, self._serve_ckpt)
        b.subscribe(P.K_WORKER_STATUS, lambda m: self.inbox.put(_Ev("status", m)))
        b.subscribe(P.K_JOB_FITNESS, lambda m: self.inbox.put(_Ev("fitness", m)))
        self._recover()
        b.watch(P.K_ALIVE_WORKER, lambda k, a: self.inbox.put(_Ev("worker_alive", (k, a))))
        b.watch(P.K_ALIVE_TRAINER, lambda k, a: self.inbox.put(_Ev("trainer_alive", (k, a))))
        b.announce(P.K_ALIVE_COORDINATOR)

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
        for ctx in self.runs.values():
            try:
                ctx.handle.close()
            except AngelError:
                pass
        self.pool.shutdown(wait=False, cancel_futures=True)
        self.prep.shutdown(wait=False, cancel_futures=True)
        self.bus.close()

    def _dispatch(self, ev: _Ev) -> None:
        try:
            out = getattr(self, f"_on_{ev.kind}")(ev.data)
            if ev.reply is not None:
                ev.reply.set_result(out if isinstance(out, bytes) else b"")
        except Exception as e:  # one bad message must not stop the coordinator
            if ev.reply is not None:
                ev.reply.set_exception(e)
            elif not isinstance(e, StoreError):  # a failed store pauses its run at the next tick
                log.exception("while handling %s", ev.kind)

    # -- a run whose store cannot be written (disk full, I/O error) ------------------------
    def _check_stores(self) -> None:
        for ctx in list(self.runs.values()):
            why = ctx.handle.failure
            if why is not None:
                self._pause_run(ctx, why)

    def _pause_run(self, ctx: RunCtx, why: str) -> None:
        """Stop deciding anything for the run; its Trainers go on, their uploads are refused (they
        retry); every few seconds the run is reopened from what is on disk, as after a restart."""
        log.error("run %s paused: its store cannot be written: %s (retrying every %g s)", ctx.run_id, why,
                  self.s.store_retry)
        self._forget(ctx)
        self.paused[ctx.run_id] = _Paused(ctx, why, time.time() + self.s.store_retry)

    def _retry_paused(self, now: float) -> None:
        for run_id, p in list(self.paused.items()):
            if now < p.retry_at:
                continue
            try:
                self._resume_run(run_id, self.store.state(run_id))
            except (AngelError, MammothError, OSError, MemoryError) as e:
                ctx = self.runs.get(run_id)
                if ctx is not None:
                    self._forget(ctx)
                p.why, p.retry_at = str(e) or type(e).__name__, now + self.s.store_retry
                continue
            del self.paused[run_id]
            log.info("run %s resumed: its store can be written again", run_id)

    def _ask(self, kind: str, data: object, timeout: float = 60, urgent: bool = False) -> bytes:
        """Handle ``data`` on the loop thread (``_on_<kind>``) and answer with its result."""
        fut: concurrent.futures.Future[bytes] = concurrent.futures.Future()
        if urgent:
            self.urgent.put(_Ev(kind, data, fut))
            self.inbox.put(_Ev("wake"))  # the loop may be waiting on the main queue
        else:
            self.inbox.put(_Ev(kind, data, fut))
        return fut.result(timeout)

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
    def _serve_data(self, req: Request) -> tuple[bytes, bytes]:
        h = P.key_hash(req.key, "angel/coord/data")
        if h is None:
            raise StoreError("not a data set key: angel/coord/data/<sha256>")
        blob = self.data.blob(h)
        return blob, P.BlobMeta(sha256=P.sha256(blob), size=len(blob), kind="dataset").model_dump_json().encode()

    def _serve_ckpt(self, req: Request) -> tuple[bytes, bytes]:
        """A checkpoint by (run, hash), read from that run's own files (two runs of one descriptor
        make identical checkpoints, and each run prunes its own)."""
        found = P.key_ckpt(req.key)
        if found is None:
            raise StoreError("not a checkpoint key: angel/coord/ckpt/<run>/<sha256>")
        run_id, h = found
        ctx = self.runs.get(run_id)
        for f in reversed(list(ctx.blobs.get(h, ())) if ctx is not None else []):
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

    def _on_rpc(self, msg: object) -> bytes:
        if isinstance(msg, P.StatusRequest):
            return self._status(msg).model_dump_json().encode()
        if isinstance(msg, P.Kill):
            return self._kill(msg).model_dump_json().encode()
        if isinstance(msg, P.Restart):
            return self._restart(msg).model_dump_json().encode()
        if isinstance(msg, P.Shutdown):
            self.stop()
            return P.SimpleReply(ok=True, message="coordinator stopping").model_dump_json().encode()
        return self._status(P.StatusRequest(nets=False)).model_dump_json().encode()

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
                        state = self._reused_fenn(src.reuse.run, src.reuse.net)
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
        (self.s.runs / "runs" / run_id / "submit.json").write_text(json.dumps(meta))
        self.runs[run_id] = RunCtx(run_id, loaded, handle)
        log.info("run %s submitted (%s)", run_id, loaded.name)
        self._advance(self.runs[run_id])
        handle.flush()
        return P.SubmitReply(ok=True, run_id=run_id).model_dump_json().encode()

    def _data_roots(self) -> tuple[Path, ...]:
        return self.s.data_roots or (Path.cwd(),)

    def _find_net(self, net_id: str, run_id: str | None) -> tuple[RunCtx, NetEntry] | None:
        for ctx in self.runs.values():
            if run_id is not None and ctx.run_id != run_id:
                continue
            if net_id in ctx.nets:
                return ctx, ctx.nets[net_id]
        return None

    def _kill(self, msg: P.Kill) -> P.SimpleReply:
        found = self._find_net(msg.net_id, msg.run_id)
        if found is None:
            return P.SimpleReply(ok=False, message=f"no net {msg.net_id}")
        ctx, net = found
        if net.state in ("queued",) and net.job is not None:
            job = ctx.jobs[net.job]
            job.nets.remove(msg.net_id)
            self._end_net(ctx, net, "killed", None, by="user")
            if not job.nets:
                self._job_done(ctx, job)
            return P.SimpleReply(ok=True, message=f"{msg.net_id} killed before it started")
        if net.state == "running" and net.job is not None:
            job = ctx.jobs[net.job]
            if job.worker:
                self._send_control(job.worker, P.Control(job_id=job.job_id, action="stop_nets",
                                                         net_ids=[msg.net_id], reason="killed by user"))
            return P.SimpleReply(ok=True, message=f"stopping {msg.net_id} on {job.worker}")
        return P.SimpleReply(ok=False, message=f"{msg.net_id} is {net.state}")

    def _restart(self, msg: P.Restart) -> P.SimpleReply:
        found = self._find_net(msg.net_id, msg.run_id)
        if found is None:
            return P.SimpleReply(ok=False, message=f"no net {msg.net_id}")
        ctx, net = found
        if net.state in ("queued", "running"):
            return P.SimpleReply(ok=False, message=f"{msg.net_id} is {net.state}")
        resume = net.resume_file if net.state in ("killed", "failed") else None
        ctx.handle.log(E.NetRestarted(run_id=ctx.run_id, net_ids=[msg.net_id], reason="restarted by user",
                                      by="user", checkpoint=resume))
        net.state, net.final = "queued", None
        ctx.history = ctx.history.without_results([net.made.choice])
        if resume is None:
            net.epoch = 0
        self._new_job(ctx, [net], resume, suffix="r")
        ctx.finished = False
        return P.SimpleReply(ok=True, message=f"{msg.net_id} queued again"
                             + (f" from {resume}" if resume else " from scratch"))

    def _status(self, msg: P.StatusRequest) -> P.StatusReply:
        runs: list[P.RunRow] = []
        rows: list[tuple[RunCtx, NetEntry]] = []
        shown = [(ctx, None) for ctx in self.runs.values()] + [(p.ctx, p.why) for p in self.paused.values()]
        for ctx, why in shown:
            if msg.run_id is not None and ctx.run_id != msg.run_id:
                continue
            counts = {k: 0 for k in ("done", "running", "queued", "failed")}
            best: tuple[float, str] | None = None
            for n in ctx.nets.values():
                key = {"queued": "queued", "running": "running", "failed": "failed"}.get(n.state, "done")
                counts[key] += 1
                if n.best_test_error is not None and (best is None or n.best_test_error < best[0]):
                    best = (n.best_test_error, n.made.net_id)
                if msg.nets:
                    rows.append((ctx, n))
            state = ("paused" if why is not None else "failed" if ctx.failed is not None
                     else "finished" if ctx.finished else "running")
            runs.append(P.RunRow(run_id=ctx.run_id, name=ctx.loaded.name, state=state, message=why or ctx.failed or "",
                                 nets=len(ctx.nets), done=counts["done"], running=counts["running"],
                                 queued=counts["queued"], failed=counts["failed"],
                                 best=best[1] if best else None, best_test_error=best[0] if best else None,
                                 created=ctx.created))
        for run_id, why in self.unresumable.items():
            if msg.run_id is None or msg.run_id == run_id:
                runs.append(P.RunRow(run_id=run_id, name="", state="failed", message=why, nets=0, done=0, running=0,
                                     queued=0, failed=0, best=None, best_test_error=None, created=0.0))
        total = len(rows)
        if msg.limit is not None and total > msg.limit:  # the rows worth a look, in O(nets log limit)
            rows = heapq.nsmallest(msg.limit, rows, key=lambda r: (r[1].state != "running", -(r[1].updated or 0.0)))
        nets = [P.NetRow(net_id=n.made.net_id, run_id=c.run_id, stage=n.made.stage, state=n.state, epoch=n.epoch,
                         best_test_error=n.best_test_error, best_epoch=n.best_epoch, test_error=n.test_error,
                         worker=n.worker, updated=n.updated, moves=n.moves) for c, n in rows]
        workers = [P.WorkerRow(worker_id=w.worker_id, host=w.host, speed=w.speed, available=w.available, action=w.action,
                               reason=w.reason, slots=w.slots, jobs=[j.job_id for j in w.jobs], seen=self.heard.get(w.worker_id, w.sent))
                   for w in self.workers.values()]
        coord: dict[str, float | int | str] = {"pid": os.getpid(), "host": socket.gethostname(), "uptime": time.time() - self.started,
                 "runs_dir": str(self.s.runs), "queued_jobs": len(self.ex.queue), "messages": self.messages,
                 "preparing_jobs": sum(1 for c in self.runs.values() for j in c.jobs.values()
                                       if j.preparing and j.state != "done")}
        return P.StatusReply(coordinator=coord, runs=runs, workers=workers, nets=nets, nets_total=total)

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
        self.workers[st.worker_id] = st
        self.heard[st.worker_id] = now
        self.ex.worker_status(st.worker_id, st.speed, st.slots, st.available, now)
        for j in st.jobs:  # attempts superseded while this worker was out of touch (hung, cut off)
            self._kill_if_superseded(st.worker_id, j.job_id, now)

    def _kill_if_superseded(self, wid: str, job_id: str, now: float) -> None:
        """An attempt given up on (its machine hung, its start timed out) that is alive after all
        holds a slot and would train nets that run elsewhere now: tell its worker to kill it (at
        most every 10 s, as statuses keep listing it until it is gone)."""
        found = self._job(job_id.rpartition("~")[0])
        if found is None or _attempt(job_id) >= found[1].attempt or now - self._killed.get((wid, job_id), 0.0) < 10:
            return
        if len(self._killed) > 10_000:
            self._killed.clear()
        self._killed[(wid, job_id)] = now
        self._send_control(wid, P.Control(job_id=job_id, action="kill", reason="superseded"))

    def _on_worker_alive(self, data: tuple[str, bool]) -> None:
        key, alive = data
        wid = P.key_worker(key, "angel/alive/worker")
        if alive or wid is None:
            return
        self.workers.pop(wid, None)
        self.heard.pop(wid, None)
        for bundle in self.ex.worker_gone(wid):
            found = self._job(bundle)
            if found is None:
                continue
            ctx, job = found
            if (wid, job.job_id) in self.trainers:
                continue  # its Trainer lives on (orphaned): it will hand the work back itself
            if job.state == "starting" and not job.accepted:  # offered, never taken: nothing ran there
                self._not_taken(ctx, job, f"worker {wid} vanished before it took the job")
                self._queue(ctx, job)
                continue
            self._lost(ctx, job, f"worker {wid} vanished")

    def _on_trainer_alive(self, data: tuple[str, bool]) -> None:
        key, alive = data
        parsed = P.key_trainer(key, "angel/alive/trainer")
        if parsed is None:
            return
        wid, job_id = parsed
        found = self._job(job_id.rpartition("~")[0])
        voice = found[1].voice(job_id, wid) if found is not None else Voice.STRANGER
        if alive:
            self.trainers.add((wid, job_id))
            if found is not None and voice is Voice.CURRENT:
                job = found[1]
                if job.state == "starting":  # its Trainer has the job: started
                    job.state = "running"
                    self.ex.started(job.key, wid, time.time())
            else:
                self._kill_if_superseded(wid, job_id, time.time())
            return
        self.trainers.discard((wid, job_id))
        if found is None or voice is not Voice.CURRENT:
            return  # a stale attempt's Trainer, or a token nobody was given the job for
        ctx, job = found
        if job.state in ("starting", "running"):
            self._lost(ctx, job, f"Trainer of {job_id} on {wid} vanished without handing back its work")

    def _job(self, key: str) -> tuple[RunCtx, JobEntry] | None:
        """The job of a key ``<run id>.<bundle id>`` (a job id without its ``~attempt``)."""
        ref = self.jobs.get(key)
        if ref is None:
            return None
        ctx = self.runs.get(ref[0])
        job = ctx.jobs.get(ref[1]) if ctx is not None else None
        return None if ctx is None or job is None else (ctx, job)

    # -- fitness stream --------------------------------------------------------------------
    def _on_fitness(self, m: Message) -> None:
        self.messages += 1
        parsed = P.key_trainer(m.key, "angel/fitness")
        try:
            f = P.Fitness.model_validate_json(m.payload)
        except ValueError:
            log.warning("dropped a malformed fitness message on %s", m.key[:200])
            return
        if parsed is None or parsed != (f.worker_id, f.job_id):  # angel/fitness/{wid}/{job}: about itself
            self._refuse("fitness", parsed[0] if parsed else m.key[:200], f"it is about {f.job_id} of {f.worker_id}")
            return
        heard = self._hear("fitness", f.job_id, f.worker_id)
        if heard is None or heard[2] is not Voice.CURRENT:
            return
        ctx, job, _ = heard
        given = job.attempts[f.job_id].nets
        now = time.time()
        for i, net_id in enumerate(f.net_ids):
            n = ctx.nets.get(net_id) if net_id in given else None
            if n is None or n.state not in ("queued", "running"):
                continue
            n.epoch = f.epochs[i]
            n.updated, n.worker = now, f.worker_id
            n.state = "running"
            te = f.test_error[i] if f.test_error is not None else None
            if te is not None:
                n.test_error = te
                if n.best_test_error is None or te < n.best_test_error:
                    n.best_test_error, n.best_epoch = te, n.epoch
        if job.state == "starting":
            job.state = "running"
            self.ex.started(job.key, f.worker_id, now)
        self.ex.progress(job.key, self._work_left(ctx, job))

    # -- uploads ---------------------------------------------------------------------------
    def _on_report(self, req: Request) -> bytes:
        msg = P.parse(P.ReportRequest, req.attachment or b"")
        assert isinstance(msg, (P.JobFailed, P.Upload))
        sender = P.key_worker(req.key, "angel/coord/report")  # with access control only it may ask there
        if sender is None or msg.worker_id != sender:
            self._refuse(msg.kind, sender or req.key[:200], f"it is about worker {msg.worker_id}")
            refusal = f"a report on {req.key[:200]} may only be about that worker"
            if isinstance(msg, P.JobFailed):
                return P.SimpleReply(ok=False, message=refusal).model_dump_json().encode()
            return P.UploadReply(stored=False, reason=refusal).model_dump_json().encode()
        if isinstance(msg, P.JobFailed):
            return self._job_failed(msg).model_dump_json().encode()
        reply = self._upload(msg, req.payload)
        if reply.stored:  # acknowledge only what is durable: a crash after this loses nothing
            found = self._job(msg.job_id.rpartition("~")[0])
            if found is not None:
                found[0].handle.flush()
        return reply.model_dump_json().encode()

    def _hear(self, what: str, job_id: str, sender: str) -> tuple[RunCtx, JobEntry, Voice] | None:
        """The job a message is about and who speaks about it (a stranger is logged as refused);
        None when the job is not one of this coordinator's."""
        found = self._job(job_id.rpartition("~")[0])
        if found is None:
            return None
        ctx, job = found
        voice = job.voice(job_id, sender)
        if voice is Voice.STRANGER:
            self._refuse(what, sender, f"{job_id} was not given to it")
        return ctx, job, voice

    def _job_failed(self, msg: P.JobFailed) -> P.SimpleReply:
        heard = self._hear("a job failure", msg.job_id, msg.worker_id)
        if heard is None:
            return P.SimpleReply(ok=True, message="unknown job: ignored")
        ctx, job, voice = heard
        if voice is Voice.STRANGER:
            return P.SimpleReply(ok=False, message=f"{msg.job_id} was not given to {msg.worker_id}")
        if msg.exit_code is not None and msg.exit_code > 0:
            # counted whichever of its attempts it was: the Trainer's liveliness token often
            # vanishes (and the job is requeued as the next attempt) before the daemon's report arrives
            job.crashed.add(msg.job_id)
        if voice is Voice.CURRENT:
            self._lost(ctx, job, f"{msg.reason} on {msg.worker_id}")
        elif job.crashes >= self.s.max_crashes and job.state == "queued":
            self._give_up(ctx, job, f"{msg.reason} on {msg.worker_id}: {job.crashes} crashes")
        return P.SimpleReply(ok=True)

    def _upload(self, u: P.Upload, blob: bytes) -> P.UploadReply:
        if P.sha256(blob) != u.sha256 or len(blob) != u.size:
            return P.UploadReply(stored=False, reason="checkpoint damaged in transit (sha256 mismatch); send it again",
                                 resend=True)
        heard = self._hear("an upload", u.job_id, u.worker_id)
        if heard is None and u.run_id in self.paused:  # keep it: it is stored once the run resumes
            return P.UploadReply(stored=False, reason=f"run {u.run_id} is paused: {self.paused[u.run_id].why}")
        if heard is None:
            return P.UploadReply(stored=True, reason="unknown job: ignored")
        ctx, job, voice = heard
        if voice is Voice.STRANGER:
            return P.UploadReply(stored=False, reason=f"refused: {u.job_id} was not given to {u.worker_id}")
        if voice is Voice.STALE:  # its Trainer may stop: the job runs on as a newer attempt
            return P.UploadReply(stored=True, reason="stale attempt: ignored")
        if job.state == "done":  # a retry of an upload whose reply was lost or late
            return P.UploadReply(stored=True, reason="already stored")
        try:
            states = states_from_bytes(blob, f"upload from {u.worker_id}")
        except MammothError as e:
            return P.UploadReply(stored=False, reason=str(e))
        wrong = self._not_given(ctx, job.attempts[u.job_id], states, complete=u.reason in ("result", "release"))
        if wrong:
            self._refuse("an upload", u.worker_id, wrong)
            return P.UploadReply(stored=False, reason=f"refused: {wrong}")
        purpose = {"snapshot": "snapshot", "release": "pause", "requested": "pause", "result": "best"}[u.reason]
        try:
            ev = ctx.handle.put_checkpoint(blob, bundle_id=job.bundle_id, purpose=purpose, states=states)
        except StoreError as e:  # disk full: the run pauses, the Trainer keeps its states and tries again
            self._pause_run(ctx, str(e))
            return P.UploadReply(stored=False, reason=f"cannot store the checkpoint: {e}")
        ctx.remember(u.sha256, ev.file)
        for s in states:
            n = ctx.nets.get(s.net_id)
            if n is not None and purpose != "best" and not s.status.is_finished():
                n.resume_file, n.resume_epoch = ev.file, s.epoch
        if u.reason == "snapshot":
            self._finish_ended(ctx, job, states, ev.file)  # nets that ended since the last upload
        if u.reason == "result":
            self._results(ctx, job, states, ev.file, u.worker_id)
        elif u.reason == "release":
            job.state = "queued"
            job.resume_file = ev.file
            job.moved_from = u.worker_id
            job.nets = [s.net_id for s in states if not s.status.is_finished() and s.net_id in job.nets]
            self._finish_ended(ctx, job, states, ev.file)
            job.next_attempt()
            if job.nets:
                for nid in job.nets:
                    ctx.nets[nid].state = "queued"
                self.ex.enqueue(job.key, self._work_left(ctx, job), time.time(), front=True)
            else:
                self._job_done(ctx, job)
        return P.UploadReply(stored=True)

    @staticmethod
    def _not_given(ctx: RunCtx, given: Attempt, states: list[NetState], complete: bool) -> str:
        """Why these uploaded states are not the attempt's to give (empty when they are): every
        net must be one the attempt was given, with its architecture; a result or a release
        must hold every net the attempt was given."""
        ids = [s.net_id for s in states]
        if len(set(ids)) != len(ids):
            return "the checkpoint holds a net twice"
        for s in states:
            n = ctx.nets.get(s.net_id)
            if s.net_id not in given.nets or n is None:
                return f"net {s.net_id} is not one of this attempt's"
            if tuple(s.spec.layers) != tuple(n.made.spec.layers):
                return f"net {s.net_id} is {s.spec}, not {n.made.spec}"
        if complete and not given.adopted and set(ids) != given.nets:
            return f"the checkpoint holds {len(ids)} of the attempt's {len(given.nets)} nets"
        return ""

    def _results(self, ctx: RunCtx, job: JobEntry, states: list[NetState], file: str, worker: str) -> None:
        self._finish_ended(ctx, job, states, file, final=True)
        left = [ctx.nets[n] for n in job.nets if ctx.nets[n].state in ("queued", "running")]
        self._job_done(ctx, job)
        if left:  # an adopted attempt's result without them: each trains on as a job of its own
            ctx.handle.log(E.NetRestarted(run_id=ctx.run_id, net_ids=[n.made.net_id for n in left],
                                          reason=f"not in the result of {job.job_id}"))
            for n in left:
                self._new_job(ctx, [n], n.resume_file, suffix="x")
        self._advance(ctx)

    def _finish_ended(self, ctx: RunCtx, job: JobEntry, states: list[NetState], file: str, final: bool = False) -> None:
        """Record every net of these states that has ended (all of them for a final upload)."""
        ended = [s for s in states if s.net_id in ctx.nets and ctx.nets[s.net_id].state in ("queued", "running")
                 and (final or s.status.is_finished())]
        if not ended:
            return
        # the complete fitness curves, from the states themselves (exactly once per net): rows of
        # (net, epoch), net by net, a few thousand to an event
        rows: list[tuple[str, int, float, float | None, int]] = []
        for s in ended:
            c = s.spec.connections
            rows += [(s.net_id, e, tr, None if math.isnan(te) else te, c * e)
                     for e, (tr, te) in enumerate(zip(s.train_error, s.test_error))]
        for i in range(0, len(rows), FITNESS_ROWS_PER_EVENT):
            net_ids, epochs, train, test, wa = zip(*rows[i:i + FITNESS_ROWS_PER_EVENT])
            ctx.handle.log(E.Fitness(run_id=ctx.run_id, net_ids=list(net_ids), bundle_id=job.bundle_id,
                                     epochs=list(epochs), train_error=list(train), test_error=list(test),
                                     weight_adjustments=list(wa)))
        results, stopped, diverged = [], [], []
        for s in ended:
            n = ctx.nets[s.net_id]
            status = s.status.value if s.status.is_finished() else "killed"
            outcome = {"finished": "finished", "stopped": "stopped", "diverged": "diverged"}.get(status, "killed")
            results.append(E.NetResult(net_id=s.net_id, outcome=outcome, epochs=s.epoch,  # type: ignore[arg-type]
                                       best_epoch=s.best_epoch,
                                       best_test_error=s.best_test_error if math.isfinite(s.best_test_error) else None,
                                       weight_adjustments=s.weight_adjustments, best_checkpoint=file))
            if status == "stopped":
                stopped.append(s)
            if status == "diverged":
                diverged.append(s)
            n.state, n.epoch = status, s.epoch
            n.final = s if n.made.stage in ctx.feeds else None
            n.best_test_error = s.best_test_error if math.isfinite(s.best_test_error) else None
            n.best_epoch = s.best_epoch
            if s.net_id in job.nets:
                job.nets.remove(s.net_id)
        if stopped:
            ctx.handle.log(E.NetStopped(run_id=ctx.run_id, net_ids=[s.net_id for s in stopped], reason="patience",
                                        by="trainer", epochs=[s.epoch for s in stopped]))
        if diverged:
            ctx.handle.log(E.NetDiverged(run_id=ctx.run_id, net_ids=[s.net_id for s in diverged], bundle_id=job.bundle_id,
                                         epochs=[s.diverged_epoch or s.epoch for s in diverged],
                                         values=["nan"] * len(diverged)))
        ctx.handle.log(E.NetFinished(run_id=ctx.run_id, results=results))
        ctx.history = ctx.history.with_results([self._net_result(ctx, s) for s in ended])

    def _net_result(self, ctx: RunCtx, s: NetState) -> NetResult:
        n = ctx.nets[s.net_id]
        status = s.status.value if s.status.is_finished() else "killed"
        values: dict[str, float] = {}
        if status in SUCCESS:
            values["sse"] = s.best_test_error
            others = [f for f in n.made.fitness if f != "sse"]
            if others:
                try:
                    data = self._job_data(n.made, self._fenn_finals(ctx, n.made))
                    w, b = s.best_model()
                    y = forward(w, b, s.spec.activations, data.test_inputs).numpy()
                    values.update(evaluate(others, y, data.test_targets.numpy()))
                except (AngelError, MammothError, ValueError) as e:
                    log.warning("fitness of %s: %s", s.net_id, e)
        return NetResult(n.made.choice, status=status, fitness=values, best_epoch=s.best_epoch,  # type: ignore[arg-type]
                         epochs=s.epoch, weight_adjustments=s.weight_adjustments)

    # -- losing and ending work ------------------------------------------------------------
    def _lost(self, ctx: RunCtx, job: JobEntry, reason: str) -> None:
        if job.state in ("queued", "done"):
            return
        old = job.worker
        self.ex.finished(job.key)
        job.restarts += 1
        job.next_attempt()
        job.worker, job.state = None, "queued"
        nets = [ctx.nets[n] for n in job.nets]
        resume = self._common_resume(nets)
        epoch = ctx.nets[job.nets[0]].resume_epoch if job.nets and resume else None
        ctx.handle.log(E.NetFailed(run_id=ctx.run_id, net_ids=list(job.nets), reason=reason, epoch=epoch,
                                   worker_id=old or "", bundle_id=job.bundle_id))
        if job.crashes >= self.s.max_crashes or job.restarts > self.s.max_restarts:
            self._give_up(ctx, job, reason, logged=True)
            return
        if resume is None and len({n.resume_file for n in nets}) > 1:
            # the nets' latest checkpoints differ: each group continues from its own
            groups: dict[str | None, list[NetEntry]] = {}
            for n in nets:
                groups.setdefault(n.resume_file, []).append(n)
            (resume, keep), *rest = sorted(groups.items(), key=lambda kv: -len(kv[1]))
            job.nets = [n.made.net_id for n in keep]
            for file, group in rest:
                ctx.handle.log(E.NetRestarted(run_id=ctx.run_id, net_ids=[n.made.net_id for n in group],
                                              reason=f"{reason}; restarting", checkpoint=file))
                self._new_job(ctx, group, file, suffix="s")
            nets = keep
        job.resume_file = resume
        ctx.handle.log(E.NetRestarted(run_id=ctx.run_id, net_ids=list(job.nets), reason=f"{reason}; restarting",
                                      checkpoint=resume))
        job.moved_from = old
        job.move_reason = reason
        for n in nets:
            n.state, n.worker = "queued", None
        self._queue(ctx, job)

    def _give_up(self, ctx: RunCtx, job: JobEntry, reason: str, logged: bool = False) -> None:
        """Too many crashes or restarts: the job's nets fail (``angel restart`` can try them again)."""
        log.warning("giving up on %s after %d restarts, %d crashes: %s", job.key, job.restarts, job.crashes, reason)
        if not logged:
            ctx.handle.log(E.NetFailed(run_id=ctx.run_id, net_ids=list(job.nets), reason=f"gave up: {reason}",
                                       worker_id="", bundle_id=job.bundle_id))
        for nid in job.nets:
            ctx.nets[nid].state = "failed"
        ctx.history = ctx.history.with_results([NetResult(ctx.nets[nid].made.choice, status="failed",
                                                          epochs=ctx.nets[nid].epoch, reason=reason)
                                                for nid in job.nets])
        self._job_done(ctx, job)
        self._advance(ctx)

    @staticmethod
    def _common_resume(nets: list[NetEntry]) -> str | None:
        files = {n.resume_file for n in nets}
        return files.pop() if len(files) == 1 else None

    def _end_net(self, ctx: RunCtx, net: NetEntry, state: str, file: str | None, by: str) -> None:
        net.state = state
        ctx.handle.log(E.NetStopped(run_id=ctx.run_id, net_ids=[net.made.net_id], reason="killed", by=by,
                                    epochs=[net.epoch]))
        ctx.handle.log(E.NetFinished(run_id=ctx.run_id, results=[E.NetResult(
            net_id=net.made.net_id, outcome="killed", epochs=net.epoch, best_epoch=net.best_epoch,
            best_test_error=net.best_test_error, weight_adjustments=net.made.spec.connections * net.epoch)]))
        ctx.history = ctx.history.with_results([NetResult(net.made.choice, status="killed", epochs=net.epoch)])

    def _job_done(self, ctx: RunCtx, job: JobEntry) -> None:
        job.state = "done"
        self.ex.finished(job.key)

    def _kill_attempt(self, job: JobEntry, reason: str = "superseded") -> None:
        """Tell the worker running the job's current attempt to kill it."""
        if job.worker:
            self._send_control(job.worker, P.Control(job_id=job.job_id, action="kill", reason=reason))

    # -- the NetMaker: choose, make, bundle, queue -----------------------------------------
    def _advance(self, ctx: RunCtx) -> None:
        if ctx.finished:
            return
        live = ctx.history.pending_count()  # nets queued or running: chosen, no result yet
        room = ctx.loaded.descriptor.concurrency - live
        if room > 0:
            choices = ctx.chooser.propose(ctx.history, room)
            if choices:
                ctx.history = ctx.history.with_chosen(choices)
                made = ctx.maker.make_all(choices)
                ctx.handle.log(E.NetsChosen(run_id=ctx.run_id, chooser=ctx.loaded.descriptor.chooser.kind, nets=[
                    E.ChosenNet(net_id=m.net_id, spec=E.NetSpec(layers=list(m.spec.layers),
                                                                activations=list(m.spec.activations)),
                                seed=m.job.seed, stage=m.stage_index,
                                hyperparameters={"choice": choice_to_json(m.choice), "stage_name": m.stage,
                                                 "learning_rate": m.job.config.learning_rate,
                                                 "momentum": m.job.config.momentum},
                                parents=[w.net_id for w in m.choice.winners]) for m in made]))
                for bundle in ctx.maker.bundles(made):
                    entries = []
                    for m in bundle.nets:
                        ctx.nets[m.net_id] = NetEntry(m)
                        entries.append(ctx.nets[m.net_id])
                    self._new_job(ctx, entries, None, bundle=bundle)
        if not ctx.history.has_pending() and ctx.chooser.done(ctx.history):
            ctx.finished = True
            ctx.handle.log(E.RunFinished(run_id=ctx.run_id, reason="every chosen net has a result"))
            ctx.handle.flush()
            log.info("run %s finished", ctx.run_id)

    def _new_job(self, ctx: RunCtx, nets: list[NetEntry], resume: str | None, bundle: Bundle | None = None,
                 suffix: str = "", bundle_id: str | None = None, adopt: tuple[int, Attempt] | None = None) -> JobEntry:
        """A job for ``nets``: queued once its data is ready (prepared on a data thread). ``adopt``:
        the attempt number and record of a Trainer found running it (a restarted coordinator)."""
        made0 = nets[0].made
        bid = bundle_id or (bundle.bundle_id if bundle is not None else f"{made0.data.name}-{os.urandom(4).hex()}{suffix}")
        # attempts of a resumed run start above any a previous coordinator handed out
        job = JobEntry(ctx.run_id, bid, None, 0, 0, [n.made.net_id for n in nets],
                       attempt=self._floor(ctx), floor=self._floor(ctx), resume_file=resume)
        ctx.jobs[bid] = job
        self.jobs[job.key] = (ctx.run_id, bid)
        if adopt is not None:  # its Trainer is at work
            job.attempt, job.state, job.worker = adopt[0], "running", adopt[1].worker
            job.attempts[job.job_id] = adopt[1]
            for n in nets:
                n.job, n.state, n.worker = bid, "running", job.worker
            self.ex.adopt(job.key, job.worker, self._work_left(ctx, job), time.time())
        else:
            for n in nets:
                n.job, n.state = bid, "queued"
            ctx.handle.log(E.NetQueued(run_id=ctx.run_id, net_ids=list(job.nets), reason="chosen"))
        fenns = self._fenn_finals(ctx, made0)
        self.prep.submit(self._prepare, ctx.run_id, bid, made0, fenns)
        return job

    def _fenn_finals(self, ctx: RunCtx, made: MadeNet) -> dict[str, NetState]:
        """The final states of this run's FeNNs a Task Net reads (looked up on the loop; the data
        thread reads earlier runs' from their stores)."""
        out = {}
        for f in made.features:
            if not f.source.startswith("run:"):
                n = ctx.nets.get(f.net_id)
                if n is not None and n.final is not None:
                    out[f.net_id] = n.final
        return out

    def _prepare(self, run_id: str, bundle_id: str, made: MadeNet, fenns: dict[str, NetState]) -> None:
        """On a data thread: materialise a job's data set (read, generate or harvest; stored by
        content hash), then hand the result, or why it failed, to the loop."""
        try:
            ds = self._job_data(made, fenns)
            h = self.data.put(ds)
            result: tuple[str, int, int] | str = (h, ds.n_inputs, ds.n_outputs)
        except (AngelError, MammothError) as e:
            result = str(e)
        except MemoryError:
            result = "not enough memory to prepare its data"
        except Exception as e:  # a bug must fail the run with its reason, not leave it waiting
            log.exception("preparing data for %s", bundle_id)
            result = f"{type(e).__name__}: {e}"
        self.inbox.put(_Ev("prepared", (run_id, bundle_id, result)))

    def _on_prepared(self, data: tuple[str, str, tuple[str, int, int] | str]) -> None:
        run_id, bundle_id, result = data
        found = self._job(_job_key(run_id, bundle_id))
        if found is None:
            return  # the run was paused or has ended meanwhile
        ctx, job = found
        if isinstance(result, str):
            self._fail_run(ctx, f"the data of {bundle_id} cannot be prepared: {result}")
            return
        job.data_hash, job.n_inputs, job.n_outputs = result
        if job.state == "queued" and job.nets:
            self.ex.enqueue(job.key, self._work_left(ctx, job), time.time())

    def _queue(self, ctx: RunCtx, job: JobEntry) -> None:
        """Back to the front of the Executor's queue (once its data is ready: see _on_prepared)."""
        if not job.preparing:
            self.ex.enqueue(job.key, self._work_left(ctx, job), time.time(), front=True)

    def _fail_run(self, ctx: RunCtx, reason: str) -> None:
        """The run cannot go on (its data is bad): its work stops, its unfinished nets fail, and
        the run ends as failed with ``reason``. Other runs go on."""
        log.error("run %s failed: %s", ctx.run_id, reason)
        for job in ctx.jobs.values():
            if job.state in ("starting", "running"):
                self._kill_attempt(job, "its run failed")
            if job.state != "done":
                left = [n for n in job.nets if ctx.nets[n].state in ("queued", "running")]
                if left:
                    ctx.handle.log(E.NetFailed(run_id=ctx.run_id, net_ids=left, reason=reason, worker_id="",
                                               bundle_id=job.bundle_id))
                    for n in left:
                        ctx.nets[n].state = "failed"
                self._job_done(ctx, job)
        ctx.failed, ctx.finished = reason, True
        ctx.handle.log(E.RunFinished(run_id=ctx.run_id, reason=reason, outcome="failed"))
        ctx.handle.flush()

    @staticmethod
    def _floor(ctx: RunCtx) -> int:
        return ATTEMPTS_PER_SEGMENT * (ctx.handle.segment - 1)

    def _job_data(self, made: MadeNet, fenns: dict[str, NetState]) -> Dataset:
        """A net's data set: its data's modalities, or (a Task Net) its FeNNs' hidden activations
        and additional inputs. ``fenns``: final states of this run's FeNNs by net id."""
        raw = self.data.raw(made.data)
        if not made.features:
            return raw.select(list(made.data.modalities)) if made.data.modalities else raw
        frozen = []
        for f in made.features:
            if f.source.startswith("run:"):
                state = self._reused_fenn(f.source[4:], f.net_id)
            elif f.net_id in fenns:
                state = fenns[f.net_id]
            else:
                raise StoreError(f"FeNN {f.net_id} has no final state yet")
            frozen.append(FrozenNet.from_state(state, f.modalities, name=f.net_id.replace("/", ":")))
        with self.data.harvesting:
            return task_dataset(frozen, raw, additional=list(made.data.modalities), cache=self.data.harvests)

    def _reused_fenn(self, run_id: str, net_id: str) -> NetState:
        """The final state of net ``net_id`` of an earlier run (a reused FeNN)."""
        if run_id not in self.store.runs():
            raise StoreError(f"there is no run {run_id} in this coordinator's store")
        rec = self.store.state(run_id).nets.get(net_id)
        files = [c.file for c in (rec.checkpoints if rec else []) if c.purpose == "best"]
        if not files:
            raise StoreError(f"run {run_id} has no finished net {net_id} to reuse")
        states = {s.net_id: s for s in self.store.load_checkpoint(run_id, files[-1])}
        if net_id not in states:
            raise StoreError(f"the best checkpoint of run {run_id} does not hold net {net_id}")
        return states[net_id]

    def _work_left(self, ctx: RunCtx, job: JobEntry) -> float:
        total = 0.0
        for nid in job.nets:
            n = ctx.nets[nid]
            total += n.made.spec.connections * max(0, n.made.job.config.max_epochs - n.epoch)
        return total

    # -- placing work ----------------------------------------------------------------------
    def _on_tick(self, _: object) -> None:
        now = time.time()
        self._check_stores()
        if self.paused:
            self._retry_paused(now)
        if now - self._advanced > 1.0:
            self._advanced = now
            for ctx in list(self.runs.values()):
                self._advance(ctx)
        for wid in list(self.workers):
            if now - self.heard.get(wid, now) > self.s.worker_silence:
                self._on_worker_alive((P.alive_worker(wid), False))
        for cmd in self.ex.tick(now):
            if isinstance(cmd, StartJob):
                self._start(cmd)
            elif isinstance(cmd, ReleaseJob):
                found = self._job(cmd.job_id)
                if found is not None:
                    ctx, job = found
                    job.move_reason = cmd.reason
                    self._send_control(cmd.worker_id, P.Control(job_id=job.job_id, action="release", reason=cmd.reason))
            elif isinstance(cmd, ProbeWorker):
                self.pool.submit(self._probe, cmd.worker_id)

    def _start(self, cmd: StartJob) -> None:
        found = self._job(cmd.job_id)
        if found is None:
            self.ex.finished(cmd.job_id)
            return
        ctx, job = found
        if job.state == "starting" and job.worker is not None:  # the last start was never confirmed
            self._kill_attempt(job, "start timed out")
            job.next_attempt()
        if job.data_hash is None:  # never placed before its data is ready (see _on_prepared)
            self.ex.finished(cmd.job_id)
            return
        job.state = "starting"
        job.give(cmd.worker_id)
        nets = [ctx.nets[n] for n in job.nets]
        resume_hash = None
        if job.resume_file is not None:
            resume_hash = ctx.sha.get(job.resume_file)
            if resume_hash is None:  # after a restart: hash the stored file
                resume_hash = P.sha256(self.store.checkpoint_bytes(ctx.run_id, job.resume_file))
                ctx.remember(resume_hash, job.resume_file)
        specs = [P.NetJobSpec(net_id=n.made.net_id, layers=list(n.made.spec.layers),
                              activations=list(n.made.spec.activations), seed=n.made.job.seed,
                              config=self._config(n)) for n in nets]
        assign = P.Assign(run_id=ctx.run_id, job_id=job.job_id, nets=specs,
                          data=P.DataRef(hash=job.data_hash, name=nets[0].made.data.name, n_inputs=job.n_inputs,
                                         n_outputs=job.n_outputs),
                          resume=resume_hash, queued=len(self.ex.queue))
        self.pool.submit(self._send_assign, cmd.worker_id, assign)

    def _config(self, n: NetEntry) -> dict[str, float | int | str | None]:
        c = n.made.job.config
        every = c.checkpoint_every or self.s.snapshot_every
        return {"max_epochs": c.max_epochs, "learning_rate": c.learning_rate, "momentum": c.momentum,
                "lr_scale": c.lr_scale, "eval_every": c.eval_every, "checkpoint_every": every,
                "patience": c.patience, "init_scale": c.init_scale, "center_inputs": c.center_inputs}

    def _send_assign(self, wid: str, assign: P.Assign) -> None:
        try:
            reply = P.AssignReply.model_validate_json(
                self.bus.ask(P.worker_rpc(wid), assign.model_dump_json().encode(), timeout=15))
            ok, reason, busy = reply.accepted, reply.reason, reply.busy
        except (BusError, ValueError) as e:
            ok, reason, busy = False, str(e), False
        self.inbox.put(_Ev("assigned", (assign.job_id, wid, ok, reason, busy)))

    def _on_assigned(self, data: tuple[str, str, bool, str, bool]) -> None:
        job_id, wid, ok, reason, busy = data
        found = self._job(job_id.rpartition("~")[0])
        if found is None:
            return
        ctx, job = found
        if job.job_id != job_id:
            return
        if ok:  # the worker took it: now it has started (and perhaps moved)
            job.accepted = True
            nets = [ctx.nets[n] for n in job.nets]
            from_epochs = [n.resume_epoch if job.resume_file else 0 for n in nets]
            ctx.handle.log(E.NetStarted(run_id=ctx.run_id, net_ids=list(job.nets), bundle_id=job.bundle_id,
                                        worker_id=wid, from_epoch=from_epochs, checkpoint=job.resume_file))
            if job.moved_from is not None and job.moved_from != wid:
                ctx.handle.log(E.NetMoved(run_id=ctx.run_id, net_ids=list(job.nets), bundle_id=job.bundle_id,
                                          from_worker=job.moved_from, to_worker=wid,
                                          reason=job.move_reason or "released", checkpoint=job.resume_file))
                for n in nets:
                    n.moves += 1
            job.moved_from = None
            for n in nets:
                n.worker, n.state = wid, "running"
            return
        log.info("%s refused %s: %s", wid, job_id, reason)
        self._not_taken(ctx, job, f"{wid} refused: {reason}")
        self.ex.refused(job.key, wid, time.time(), busy=busy)

    def _not_taken(self, ctx: RunCtx, job: JobEntry, reason: str) -> None:
        """The worker offered the current attempt never took it (it refused, or vanished before
        it answered): nothing ran there, so it is no restart. The job waits for its next attempt
        (the caller puts it back in the Executor's queue)."""
        job.attempts.pop(job.job_id, None)  # nothing about it may come from anyone now
        job.state, job.worker = "queued", None
        job.next_attempt()
        for nid in job.nets:
            ctx.nets[nid].state = "queued"
        ctx.handle.log(E.NetQueued(run_id=ctx.run_id, net_ids=list(job.nets), reason=reason))

    def _send_control(self, wid: str, c: P.Control) -> None:
        def send() -> None:
            try:
                self.bus.ask(P.worker_rpc(wid), c.model_dump_json().encode(), timeout=10)
            except BusError as e:
                log.warning("control %s to %s: %s", c.action, wid, e)

        self.pool.submit(send)

    def _probe(self, wid: str) -> None:
        try:
            st = P.WorkerStatus.model_validate_json(
                self.bus.ask(P.worker_rpc(wid), P.WorkerStatusRequest().model_dump_json().encode(), timeout=5))
            self.inbox.put(_Ev("status", Message(P.worker_status(wid), st.model_dump_json().encode(), None)))
        except (BusError, ValueError):
            pass

    # -- recovery --------------------------------------------------------------------------
    def _recover(self) -> None:
        """Reopen every unfinished run from the store and re-derive its nets, jobs and history.
        A run that cannot be resumed is shown as failed with its reason (and tried again at the
        next start); it never stops the others, nor the coordinator."""
        alive = set()
        try:
            for key in self.bus.alive(P.K_ALIVE_TRAINER, timeout=2):
                parsed = P.key_trainer(key, "angel/alive/trainer")
                if parsed is not None:
                    alive.add(parsed)
        except BusError:
            pass
        self.trainers = alive
        for run_id in self.store.runs():
            try:
                state = self.store.state(run_id)
                if state.status.is_over():
                    continue
                self._resume_run(run_id, state)
            except Exception as e:  # whatever one run's record holds, the others resume
                why = "not enough memory" if isinstance(e, MemoryError) else str(e) or type(e).__name__
                if not isinstance(e, (AngelError, MammothError, OSError, MemoryError)):
                    log.exception("cannot resume run %s", run_id)
                log.error("cannot resume run %s: %s", run_id, why)
                ctx = self.runs.get(run_id)
                if ctx is not None:
                    self._forget(ctx)
                self.unresumable[run_id] = (f"cannot resume: {why}; once the cause is fixed, restart "
                                            "the coordinator to try again")

    def _forget(self, ctx: RunCtx) -> None:
        """Stop tracking a run in this coordinator (paused, or it cannot be resumed)."""
        self.runs.pop(ctx.run_id, None)
        for job in ctx.jobs.values():
            self.jobs.pop(job.key, None)
            self.ex.finished(job.key)
        try:
            ctx.handle.close()
        except AngelError:
            pass

    def _resume_run(self, run_id: str, state: Any) -> None:
        meta_path = self.s.runs / "runs" / run_id / "submit.json"
        meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
        text = self.store.descriptor(run_id)
        loaded = loads(text, file=meta.get("filename"), base_dir=meta.get("base_dir"), data_roots=self._data_roots())
        handle = self.store.open(run_id)
        ctx = RunCtx(run_id, loaded, handle)
        if state.created_ns:
            ctx.created = state.created_ns / 1e9
        self.runs[run_id] = ctx
        chosen = self.store.nets(run_id)
        choices = [choice_from_json(str(c.hyperparameters["choice"])) for c in chosen]
        ctx.history = History(choices)
        made = ctx.maker.make_all(choices)
        # the bundles as first made: one Maker call per NetsChosen batch, so compositions (and
        # so every net's trajectory, bit for bit) are exactly those of an uninterrupted run
        by_id = {m.net_id: m for m in made}
        original: dict[str, Bundle] = {}
        for ev in self.store.replay(run_id):
            if isinstance(ev, E.NetsChosen):
                for b in ctx.maker.bundles([by_id[c.net_id] for c in ev.nets if c.net_id in by_id]):
                    for m in b.nets:
                        original[m.net_id] = b
        results: list[NetResult] = []
        by_bundle: dict[str, list[NetEntry]] = {}
        loaded_files: dict[str, dict[str, NetState]] = {}  # a bundle's result file, read once
        for m in made:
            rec = state.nets.get(m.net_id)
            n = NetEntry(m)
            ctx.nets[m.net_id] = n
            if rec is None:
                continue
            n.epoch, n.best_epoch, n.best_test_error = rec.epoch, rec.best_epoch, rec.best_test_error
            point = rec.resume_point()
            if point is not None:
                n.resume_file, n.resume_epoch = point.file, point.epoch
            if rec.phase.is_finished() or rec.phase in (NetPhase.FAILED,):
                n.state = {NetPhase.FINISHED: rec.outcome or "finished", NetPhase.STOPPED: "stopped",
                           NetPhase.DIVERGED: "diverged", NetPhase.FAILED: "failed"}.get(rec.phase, "finished")
                best = [c.file for c in rec.checkpoints if c.purpose == "best"]
                if best:
                    if best[-1] not in loaded_files:
                        if len(loaded_files) >= 16:
                            loaded_files.pop(next(iter(loaded_files)))
                        loaded_files[best[-1]] = {s.net_id: s for s in self.store.load_checkpoint(run_id, best[-1])}
                    n.final = loaded_files[best[-1]].get(m.net_id)
                if n.final is not None:
                    results.append(self._net_result(ctx, n.final))
                    if m.stage not in ctx.feeds:
                        n.final = None
                else:
                    results.append(NetResult(m.choice, status="failed" if n.state == "failed" else "killed",
                                             epochs=rec.epoch))
            else:
                bid = rec.bundle_id or (original[m.net_id].bundle_id if m.net_id in original
                                        else f"{m.data.name}-{os.urandom(4).hex()}")
                by_bundle.setdefault(bid, []).append(n)
        ctx.history = ctx.history.with_results(results)
        in_bundle: dict[str, set[str]] = {}  # every net the log says each bundle has held
        for net_id, rec in state.nets.items():
            if rec.bundle_id is not None:
                in_bundle.setdefault(rec.bundle_id, set()).add(net_id)
        for bid, nets in by_bundle.items():
            key = _job_key(run_id, bid)
            running_here = sorted(((_attempt(j), w) for (w, j) in self.trainers if j.rpartition("~")[0] == key),
                                  reverse=True)
            resume = self._common_resume(nets)
            if running_here:  # its Trainer is still at work: adopt the latest (older ones are killed when seen)
                attempt, w = running_here[0]  # it holds whichever nets of its bundle it was given
                given = frozenset(in_bundle.get(bid, set()) | {n.made.net_id for n in nets})
                self._new_job(ctx, nets, resume, bundle_id=bid, adopt=(attempt, Attempt(w, given, adopted=True)))
            else:
                for n in nets:
                    n.state = "queued"
                if resume is None and any(n.resume_file for n in nets):
                    for n in nets:  # different checkpoints: one job each
                        self._new_job(ctx, [n], n.resume_file, suffix="x")
                    continue
                ctx.handle.log(E.NetRestarted(run_id=run_id, net_ids=[n.made.net_id for n in nets],
                                              reason="coordinator restarted", checkpoint=resume))
                first = original.get(nets[0].made.net_id)
                if first is not None and first.bundle_id == bid:
                    order = {m.net_id: i for i, m in enumerate(first.nets)}  # the original order too
                    nets.sort(key=lambda n: order.get(n.made.net_id, len(order)))
                self._new_job(ctx, nets, resume, bundle_id=bid)
        log.info("resumed run %s: %d nets, %d finished", run_id, len(ctx.nets),
                 sum(1 for n in ctx.nets.values() if n.state not in ("queued", "running")))
        self._advance(ctx)

