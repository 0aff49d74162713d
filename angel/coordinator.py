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
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mammoth_core  # noqa: F401  (flush denormals before torch starts its threads)

from angel import events as E
from angel import protocol as P
from angel.bus import Bus, BusConfig, Message, Request
from angel.descriptor import LoadedDescriptor, loads
from angel.exceptions import AngelError, BusError, DescriptorError, StoreError
from angel.executor import ExecutorState, ProbeWorker, ReleaseJob, StartJob
from angel.fitness import evaluate
from angel.netmaker import History, NetChoice, NetResult, StagedChooser, Winner
from angel.netmaker.maker import Bundle, DataRef, MadeNet, Maker
from angel.store import FileRunStore, NetPhase, RunHandle, RunStatus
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


def _attempt(job_id: str) -> int:
    """The attempt number of a job id ``<run>.<bundle>~<attempt>`` (-1 when it has none)."""
    tail = job_id.rpartition("~")[2]
    return int(tail) if tail.isdigit() else -1


# ----------------------------------------------------------------------------------------------
# data: materialised once, stored by content hash, served to workers
# ----------------------------------------------------------------------------------------------
class DataService:
    def __init__(self, root: Path) -> None:
        self.root = root / "data"
        self.root.mkdir(parents=True, exist_ok=True)
        self._raw: dict[str, Dataset] = {}  # generator/file key -> all modalities
        self._blobs: dict[str, bytes] = {}
        self.harvests = ActivationCache(root / "harvests")

    def raw(self, ref: DataRef) -> Dataset:
        base = ref.key.split("[")[0]
        if base not in self._raw:
            if ref.source == "npz":
                assert ref.path is not None
                self._raw[base] = load_npz(ref.path)
            elif ref.scenario == "edges":
                from mammoth_core.data.edges import make_edges

                n = ref.exemplars or 900
                self._raw[base] = make_edges(n, n, seed=ref.seed or 0)
            else:
                from mammoth_core.sim.data import make_dataset

                assert ref.scenario is not None
                self._raw[base] = make_dataset(ref.scenario, exemplars=ref.exemplars or 1000, seed=ref.seed or 0)
        return self._raw[base]

    def put(self, ds: Dataset) -> str:
        h = ds.content_hash()
        path = self.root / f"{h}.npz"
        if not path.exists():
            save_npz(ds, path)
        return h

    def blob(self, h: str) -> bytes:
        if h not in self._blobs:
            path = self.root / f"{h}.npz"
            if not path.exists():
                raise StoreError(f"no data set {h[:12]}")
            self._blobs[h] = path.read_bytes()
            if len(self._blobs) > 32:  # keep a few recent ones in memory
                self._blobs.pop(next(iter(self._blobs)))
        return self._blobs[h]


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


@dataclass
class JobEntry:
    run_id: str
    bundle_id: str
    data_hash: str
    n_inputs: int
    n_outputs: int
    nets: list[str]  # net ids still to train in this job
    attempt: int = 0
    state: str = "queued"  # queued | starting | running | releasing | done
    worker: str | None = None
    resume_file: str | None = None
    trainer_seen: bool = False
    restarts: int = 0
    moved_from: str | None = None
    move_reason: str = ""
    crashed: set[str] = field(default_factory=set)  # attempts whose Trainer exited with an error code
    floor: int = 0  # this coordinator's first attempt number: never reuse one an earlier start handed out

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
        self.created = time.time()
        self.files: dict[str, str] = {}  # checkpoint sha256 -> run-relative file
        # stages whose trained nets later stages read (FeNNs): only their final states stay in memory
        self.feeds = {src.stage for name in loaded.order for src in loaded.fenn_sources(name) if src.stage}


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
        self._killed: dict[str, float] = {}  # superseded attempt -> when we last told its worker to kill it
        self.paused: dict[str, _Paused] = {}  # runs whose store failed, until it can be written again
        self.trainers: set[tuple[str, str]] = set()  # (worker, job id) alive
        self.pool = concurrent.futures.ThreadPoolExecutor(8, thread_name_prefix="coord-io")
        self.stopping = threading.Event()
        self.started = time.time()
        self.messages = 0
        self._advanced = 0.0

    # -- lifecycle -------------------------------------------------------------------------
    def start(self) -> None:
        b = self.bus
        b.serve(P.K_COORD_RPC, lambda r: self._ask("rpc", r))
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
        self.runs.pop(ctx.run_id, None)
        for job in ctx.jobs.values():
            self.jobs.pop(job.key, None)
            self.ex.finished(job.key)
        try:
            ctx.handle.close()
        except AngelError:
            pass
        self.paused[ctx.run_id] = _Paused(ctx, why, time.time() + self.s.store_retry)

    def _retry_paused(self, now: float) -> None:
        for run_id, p in list(self.paused.items()):
            if now < p.retry_at:
                continue
            try:
                self._resume_run(run_id, self.store.state(run_id))
            except (AngelError, MammothError, OSError) as e:
                ctx = self.runs.pop(run_id, None)
                if ctx is not None:
                    try:
                        ctx.handle.close()
                    except AngelError:
                        pass
                p.why, p.retry_at = str(e), now + self.s.store_retry
                continue
            del self.paused[run_id]
            log.info("run %s resumed: its store can be written again", run_id)

    def _ask(self, kind: str, req: Request, timeout: float = 60) -> bytes:
        """Handle a query on the loop thread and answer with its result."""
        fut: concurrent.futures.Future[bytes] = concurrent.futures.Future()
        if kind == "rpc":
            self.urgent.put(_Ev(kind, req, fut))
            self.inbox.put(_Ev("wake"))  # the loop may be waiting on the main queue
        else:
            self.inbox.put(_Ev(kind, req, fut))
        return fut.result(timeout)

    # -- blobs -----------------------------------------------------------------------------
    def _serve_data(self, req: Request) -> tuple[bytes, bytes]:
        h = req.key.rsplit("/", 1)[-1]
        blob = self.data.blob(h)
        return blob, P.BlobMeta(sha256=P.sha256(blob), size=len(blob), kind="dataset").model_dump_json().encode()

    def _serve_ckpt(self, req: Request) -> tuple[bytes, bytes]:
        h = req.key.rsplit("/", 1)[-1]
        for ctx in list(self.runs.values()):
            f = ctx.files.get(h)
            if f is not None:
                blob = self.store.checkpoint_bytes(ctx.run_id, f)
                meta = P.BlobMeta(sha256=P.sha256(blob), size=len(blob), kind="checkpoint")
                return blob, meta.model_dump_json().encode()
        raise StoreError(f"no checkpoint {h[:12]}")

    # -- CLI requests ----------------------------------------------------------------------
    def _on_rpc(self, req: Request) -> bytes:
        msg = P.parse(P.CoordRequest, req.payload)
        if isinstance(msg, P.Submit):
            return self._submit(msg).model_dump_json().encode()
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

    def _submit(self, msg: P.Submit) -> P.SubmitReply:
        base = Path(msg.base_dir) if msg.base_dir else None
        try:
            loaded = loads(msg.descriptor, file=msg.filename, base_dir=base, data_roots=self._data_roots())
        except DescriptorError as e:
            return P.SubmitReply(ok=False, errors=[str(p) for p in e.problems] or [str(e)])
        stem = "".join(c if c.isalnum() or c in "-_" else "-" for c in loaded.name)[:40] or "run"
        run_id = f"{stem}-{time.strftime('%Y%m%d-%H%M%S')}-{os.urandom(2).hex()}"
        handle = self.store.create(run_id, msg.descriptor, descriptor_file=Path(msg.filename).name)
        meta = {"base_dir": str(base) if base else None, "filename": msg.filename}
        (self.s.runs / "runs" / run_id / "submit.json").write_text(json.dumps(meta))
        self.runs[run_id] = RunCtx(run_id, loaded, handle)
        log.info("run %s submitted (%s)", run_id, loaded.name)
        self._advance(self.runs[run_id])
        handle.flush()
        return P.SubmitReply(ok=True, run_id=run_id)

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
            state = "paused" if why is not None else "finished" if ctx.finished else "running"
            runs.append(P.RunRow(run_id=ctx.run_id, name=ctx.loaded.name, state=state, message=why or "",
                                 nets=len(ctx.nets), done=counts["done"], running=counts["running"],
                                 queued=counts["queued"], failed=counts["failed"],
                                 best=best[1] if best else None, best_test_error=best[0] if best else None,
                                 created=ctx.created))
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
                 "runs_dir": str(self.s.runs), "queued_jobs": len(self.ex.queue), "messages": self.messages}
        return P.StatusReply(coordinator=coord, runs=runs, workers=workers, nets=nets, nets_total=total)

    # -- workers and Trainers --------------------------------------------------------------
    def _on_status(self, m: Message) -> None:
        try:
            st = P.WorkerStatus.model_validate_json(m.payload)
        except ValueError:
            log.warning("dropped a malformed worker status on %s", m.key)
            return
        if m.key.split("/")[-2:-1] != [st.worker_id]:  # angel/worker/{wid}/status: only about itself
            log.warning("dropped a status about %s sent on %s", st.worker_id, m.key)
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
        if found is None or _attempt(job_id) >= found[1].attempt or now - self._killed.get(job_id, 0.0) < 10:
            return
        self._killed[job_id] = now
        self._send_control(wid, P.Control(job_id=job_id, action="kill", reason="superseded"))

    def _on_worker_alive(self, data: tuple[str, bool]) -> None:
        key, alive = data
        wid = key.rsplit("/", 1)[-1]
        if alive:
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
            self._lost(ctx, job, f"worker {wid} vanished")

    def _on_trainer_alive(self, data: tuple[str, bool]) -> None:
        key, alive = data
        parts = key.split("/")
        wid, job_id = parts[-2], parts[-1]
        bundle, _, attempt = job_id.rpartition("~")
        found = self._job(bundle)
        if alive:
            self.trainers.add((wid, job_id))
            if found is not None and found[1].job_id == job_id:
                job = found[1]
                job.trainer_seen = True
                if job.state == "starting" and job.worker == wid:  # its Trainer has the job: started
                    job.state = "running"
                    self.ex.started(job.key, wid, time.time())
            else:
                self._kill_if_superseded(wid, job_id, time.time())
            return
        self.trainers.discard((wid, job_id))
        if found is None:
            return
        ctx, job = found
        if job.job_id == job_id and job.state in ("starting", "running", "releasing"):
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
        try:
            f = P.Fitness.model_validate_json(m.payload)
        except ValueError:
            log.warning("dropped a malformed fitness message on %s", m.key)
            return
        found = self._job(f.job_id.rpartition("~")[0])
        if found is None or found[1].job_id != f.job_id:
            return
        ctx, job = found
        sender = m.key.split("/")[-2]  # angel/fitness/{wid}/{job}: only that worker may publish there
        if f.worker_id != sender or (job.worker is not None and job.worker != sender):
            log.warning("dropped fitness for %s from %s (the job runs on %s)", f.job_id, sender, job.worker)
            return
        now = time.time()
        for i, net_id in enumerate(f.net_ids):
            n = ctx.nets.get(net_id)
            if n is None:
                continue
            n.epoch = f.epochs[i] if i < len(f.epochs) else f.epoch
            n.updated, n.worker = now, f.worker_id
            if n.state == "queued":
                n.state = "running"
            te = f.test_error[i] if f.test_error is not None else None
            if te is not None:
                n.test_error = te
                if n.best_test_error is None or te < n.best_test_error:
                    n.best_test_error, n.best_epoch = te, n.epoch
        if job.state == "starting":
            job.state = "running"
            self.ex.started(job.key, job.worker or f.worker_id, now)
        self.ex.progress(job.key, self._work_left(ctx, job))

    # -- uploads ---------------------------------------------------------------------------
    def _on_report(self, req: Request) -> bytes:
        msg = P.parse(P.ReportRequest, req.attachment or b"")
        assert isinstance(msg, (P.JobFailed, P.Upload))
        sender = req.key.rsplit("/", 1)[-1]  # the key names the worker; with access control only it may ask there
        if msg.worker_id != sender:
            raise ValueError(f"a report from {sender!r} about worker {msg.worker_id!r}")
        if isinstance(msg, P.JobFailed):
            found = self._job(msg.job_id.rpartition("~")[0])
            if found is not None:
                ctx, job = found
                if msg.exit_code is not None and msg.exit_code > 0:
                    # counted whichever attempt it was: the Trainer's liveliness token often vanishes
                    # (and the job is requeued as the next attempt) before the daemon's report arrives
                    job.crashed.add(msg.job_id)
                if job.job_id == msg.job_id:
                    self._lost(ctx, job, f"{msg.reason} on {msg.worker_id}")
                elif job.crashes >= self.s.max_crashes and job.state == "queued":
                    self._give_up(ctx, job, f"{msg.reason} on {msg.worker_id}: {job.crashes} crashes")
            return P.SimpleReply(ok=True).model_dump_json().encode()
        reply = self._upload(msg, req.payload)
        if reply.stored:  # acknowledge only what is durable: a crash after this loses nothing
            found = self._job(msg.job_id.rpartition("~")[0])
            if found is not None:
                found[0].handle.flush()
        return reply.model_dump_json().encode()

    def _upload(self, u: P.Upload, blob: bytes) -> P.UploadReply:
        if P.sha256(blob) != u.sha256 or len(blob) != u.size:
            return P.UploadReply(stored=False, reason="checkpoint damaged in transit (sha256 mismatch); send it again",
                                 resend=True)
        bundle = u.job_id.rpartition("~")[0]
        found = self._job(bundle)
        if found is None and u.run_id in self.paused:  # keep it: it is stored once the run resumes
            return P.UploadReply(stored=False, reason=f"run {u.run_id} is paused: {self.paused[u.run_id].why}")
        if found is None:
            return P.UploadReply(stored=True, reason="unknown job: ignored")
        ctx, job = found
        current = job.job_id == u.job_id
        if current and job.worker is not None and job.worker != u.worker_id:
            return P.UploadReply(stored=False, reason=f"job {u.job_id} runs on {job.worker}, not {u.worker_id}")
        if not current and u.reason != "result":
            return P.UploadReply(stored=True, reason="stale attempt: ignored")
        if current and job.state == "done":  # a retry of an upload whose reply was lost or late
            return P.UploadReply(stored=True, reason="already stored")
        try:
            states = states_from_bytes(blob, f"upload from {u.worker_id}")
        except MammothError as e:
            return P.UploadReply(stored=False, reason=str(e))
        purpose = {"snapshot": "snapshot", "release": "pause", "requested": "pause", "result": "best"}[u.reason]
        try:
            ev = ctx.handle.put_checkpoint(blob, bundle_id=job.bundle_id, purpose=purpose, states=states)
        except StoreError as e:  # disk full: the run pauses, the Trainer keeps its states and tries again
            self._pause_run(ctx, str(e))
            return P.UploadReply(stored=False, reason=f"cannot store the checkpoint: {e}")
        ctx.files[u.sha256] = ev.file
        for s in states:
            n = ctx.nets.get(s.net_id)
            if n is not None and purpose != "best" and not s.status.is_finished():
                n.resume_file, n.resume_epoch = ev.file, s.epoch
        if u.reason == "snapshot":
            self._finish_ended(ctx, job, states, ev.file)  # nets that ended since the last upload
        if u.reason == "result":
            if not current:
                if all(ctx.nets[s.net_id].state in ("queued", "running") for s in states if s.net_id in ctx.nets):
                    self._kill_attempt(job)  # an old attempt finished after all: keep its result
                else:
                    return P.UploadReply(stored=True, reason="stale result: ignored")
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

    def _results(self, ctx: RunCtx, job: JobEntry, states: list[NetState], file: str, worker: str) -> None:
        self._finish_ended(ctx, job, states, file, final=True)
        self._job_done(ctx, job)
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
                    data = self._job_data(ctx, n.made)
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
        job.worker, job.state, job.trainer_seen = None, "queued", False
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
        self.ex.enqueue(job.key, self._work_left(ctx, job), time.time(), front=True)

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
                 suffix: str = "", bundle_id: str | None = None) -> None:
        made0 = nets[0].made
        ds = self._job_data(ctx, made0)
        h = self.data.put(ds)
        bid = bundle_id or (bundle.bundle_id if bundle is not None else f"{made0.data.name}-{os.urandom(4).hex()}{suffix}")
        # attempts of a resumed run start above any a previous coordinator handed out
        job = JobEntry(ctx.run_id, bid, h, ds.n_inputs, ds.n_outputs, [n.made.net_id for n in nets],
                       attempt=self._floor(ctx), floor=self._floor(ctx), resume_file=resume)
        ctx.jobs[bid] = job
        self.jobs[job.key] = (ctx.run_id, bid)
        for n in nets:
            n.job, n.state = bid, "queued"
        ctx.handle.log(E.NetQueued(run_id=ctx.run_id, net_ids=list(job.nets), reason="chosen"))
        self.ex.enqueue(job.key, self._work_left(ctx, job), time.time())

    @staticmethod
    def _floor(ctx: RunCtx) -> int:
        return ATTEMPTS_PER_SEGMENT * (ctx.handle.segment - 1)

    def _job_data(self, ctx: RunCtx, made: MadeNet) -> Dataset:
        raw = self.data.raw(made.data)
        if not made.features:
            return raw.select(list(made.data.modalities)) if made.data.modalities else raw
        fenns = []
        for f in made.features:
            state = self._fenn_state(ctx, f.source, f.net_id)
            fenns.append(FrozenNet.from_state(state, f.modalities, name=f.net_id.replace("/", ":")))
        return task_dataset(fenns, raw, additional=list(made.data.modalities), cache=self.data.harvests)

    def _fenn_state(self, ctx: RunCtx, source: str, net_id: str) -> NetState:
        if source.startswith("run:"):
            run_id = source[4:]
            rec = self.store.state(run_id).nets.get(net_id)
            files = [c.file for c in (rec.checkpoints if rec else []) if c.purpose == "best"]
            if not files:
                raise StoreError(f"run {run_id} has no finished net {net_id} to reuse")
            states = {s.net_id: s for s in self.store.load_checkpoint(run_id, files[-1])}
            return states[net_id]
        n = ctx.nets.get(net_id)
        if n is None or n.final is None:
            raise StoreError(f"FeNN {net_id} has no final state yet")
        return n.final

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
        job.state, job.worker = "starting", cmd.worker_id
        nets = [ctx.nets[n] for n in job.nets]
        resume_hash = None
        if job.resume_file is not None:
            resume_hash = next((h for h, f in ctx.files.items() if f == job.resume_file), None)
            if resume_hash is None:  # after a restart: hash the stored file
                blob = self.store.checkpoint_bytes(ctx.run_id, job.resume_file)
                resume_hash = P.sha256(blob)
                ctx.files[resume_hash] = job.resume_file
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
        job.state, job.worker = "queued", None
        job.next_attempt()
        for nid in job.nets:
            ctx.nets[nid].state = "queued"
        ctx.handle.log(E.NetQueued(run_id=ctx.run_id, net_ids=list(job.nets), reason=f"{wid} refused: {reason}"))
        self.ex.refused(job.key, wid, time.time(), busy=busy)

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
        """Reopen every unfinished run from the store and re-derive its nets, jobs and history."""
        alive = set()
        try:
            for key in self.bus.alive(P.K_ALIVE_TRAINER, timeout=2):
                parts = key.split("/")
                alive.add((parts[-2], parts[-1]))
        except BusError:
            pass
        self.trainers = alive
        for run_id in self.store.runs():
            try:
                state = self.store.state(run_id)
                if state.status is RunStatus.FINISHED:
                    continue
                self._resume_run(run_id, state)
            except (AngelError, MammothError, OSError) as e:
                log.error("cannot resume run %s: %s", run_id, e)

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
        for bid, nets in by_bundle.items():
            key = _job_key(run_id, bid)
            running_here = sorted(((_attempt(j), w) for (w, j) in self.trainers if j.rpartition("~")[0] == key),
                                  reverse=True)
            resume = self._common_resume(nets)
            if running_here:  # its Trainer is still at work: adopt the latest (older ones are killed when seen)
                attempt, w = running_here[0]
                made0 = nets[0].made
                ds = self._job_data(ctx, made0)
                job = JobEntry(run_id, bid, self.data.put(ds), ds.n_inputs, ds.n_outputs,
                               [n.made.net_id for n in nets], attempt=attempt, floor=self._floor(ctx), state="running", worker=w,
                               resume_file=resume, trainer_seen=True)
                ctx.jobs[bid] = job
                self.jobs[key] = (run_id, bid)
                for n in nets:
                    n.job, n.state, n.worker = bid, "running", w
                self.ex.adopt(key, w, self._work_left(ctx, job), time.time())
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

