"""The Trainer: a child process that trains jobs (bundles of nets), one at a time, and reports as it goes.

Started by the worker daemon with ``subprocess`` (never ``fork`` after zenoh opened)::

    python -m workers.trainer --connect tcp/127.0.0.1:7447 --worker WID --cache DIR [--threads N]

It opens its bus session, wakes torch and says ``{"ready": true}`` on stdout; then each
:class:`~angel.protocol.Assign` line on stdin is a job, and :class:`~angel.protocol.Control` lines
relayed by the daemon steer the job they name (stop some nets, checkpoint, release, kill). Its
stdout carries progress lines for the daemon (``{"epoch": e}``), ``{"done": true}`` once a job's
result or release is stored, and ``{"ready": true}`` again when it waits for the next job: a
*warm* Trainer, its imports done and its session open, so back-to-back jobs pay no process start.
Every job is a fresh :class:`_Trainer` (its own controls, liveliness token and upload keys, the
job id naming the attempt). A Trainer retires (exits 0 after a job) after ``--max-jobs`` jobs, when
its resident memory has grown ``MAX_GROWTH`` bytes past what it had when first ready, after a
SIGTERM, or once its daemon is gone; EOF on stdin ends a waiting Trainer.

It fetches the data set (and the checkpoint to resume from) by content hash from the coordinator,
checks the hashes, trains with the fused engine, publishes fitness every evaluated epoch, uploads
snapshots at the configured interval (nets that name none: every ``Assign.snapshot_seconds`` of
training) and on request, and the final states at the end. Uploads
are queries the coordinator acknowledges only once stored; they are retried while the
coordinator is away, and after a few tries in a row that nobody answered
(:class:`~angel.bus.Unanswered`) the Trainer opens a fresh bus session (its liveliness token declared on the new one before the old one
closes, so it never vanishes): a farm once had a Trainer whose queries the router delivered to
every queryable but the coordinator's, for ten minutes, while a fresh session's were answered at
once. Between epochs it obeys stop / checkpoint / release. SIGTERM ends it cleanly: at the next
epoch it uploads what it has and releases the job; its liveliness token vanishes with its session.
It runs at a lower priority (nice 10), so the owner's programs come first.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from collections.abc import Callable
from typing import Any
from pathlib import Path

import mammoth_core._numerics  # noqa: F401  (flush denormals before torch starts its threads)
import torch

from angel import protocol as P
from angel.bus import Bus, BusConfig, BusError, NoReply, Unanswered, swap_session
from workers.blobs import data_cache_path, fetch_blob
from mammoth_core.checkpoint import states_from_bytes, states_to_bytes
from mammoth_core.data.dataset import Dataset
from mammoth_core.data.npz import load_npz
from mammoth_core.exceptions import DataError
from mammoth_core.spec import MLPSpec
from mammoth_core.state import Directive, EpochReport, NetJob, NetState, NetStatus, TrainConfig, init_state
from mammoth_core.train import train

__all__ = ["Controls", "job_from_spec", "fetch_blob", "main"]

log = logging.getLogger("workers.trainer")

UPLOAD_PATIENCE_S = 600.0  # keep retrying an upload this long while the coordinator is away
UPLOAD_TOLD_S = 30.0  # a failing upload is said in the worker's log at its first try and this often after
MAX_GROWTH = 1 << 30  # bytes of resident memory gained since first ready, past which it retires
FITNESS_EVERY_S = 0.1  # live fitness messages at most this often per job


class _Link:
    """The Trainer's bus session and its liveliness token; :meth:`reopen` swaps in a fresh session."""

    def __init__(self, config: BusConfig) -> None:
        self.config = config
        self.bus = Bus(config)
        self._token: Any = None
        self._key: str | None = None
        self.reopened = 0
        self.unanswered = Unanswered()

    def announce(self, key: str) -> None:
        self._key, self._token = key, self.bus.announce(key)

    def withdraw(self) -> None:
        if self._token is not None:
            self.bus.withdraw(self._token)
        self._key = self._token = None

    def reopen(self, why: str) -> bool:
        """A fresh session: the token declared on it first, so the key stays alive, then the old
        one closed. False when none could be opened now."""
        key = self._key
        try:
            self.bus, self._token = swap_session(self.bus, replace(self.config, connect_timeout_ms=5000),
                                                 None if key is None else lambda new: new.announce(key))
        except BusError as e:
            log.warning("cannot open a fresh bus session (%s): keeping the old one", e)
            return False
        self.reopened += 1
        log.warning("opened a fresh bus session (%s)", why)
        return True

    def close(self) -> None:
        self.bus.close()


def job_from_spec(n: P.NetJobSpec) -> NetJob:
    fields = tuple(tuple((a, b) for a, b in f) for f in n.fields)
    return NetJob(n.net_id, MLPSpec(tuple(n.layers), tuple(n.activations), fields), n.seed,
                  TrainConfig(**n.config))  # type: ignore[arg-type]


@dataclass
class Controls:
    """Requests from the daemon, read on a thread from stdin, consumed between epochs."""

    stop: set[str] = field(default_factory=set)
    prune: set[str] = field(default_factory=set)
    release: bool = False
    checkpoint: bool = False
    running: threading.Event = field(default_factory=threading.Event)  # cleared while suspended
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        self.running.set()

    def apply(self, c: P.Control) -> None:
        """Note a control (all but ``kill``, which its receiver carries out itself)."""
        with self.lock:
            if c.action == "stop_nets":
                self.stop.update(c.net_ids)
            elif c.action == "prune_nets":
                self.prune.update(c.net_ids)
            elif c.action == "release":
                self.release = True
                self.running.set()
            elif c.action == "checkpoint":
                self.checkpoint = True
            elif c.action == "suspend":
                self.running.clear()
            elif c.action == "resume":
                self.running.set()

    @property
    def suspended(self) -> bool:
        return not self.running.is_set()

    @property
    def pending(self) -> bool:
        """A control waits to be taken at the next epoch boundary."""
        return bool(self.stop) or bool(self.prune) or self.release or self.checkpoint

    def take(self) -> tuple[frozenset[str], frozenset[str], bool, bool]:
        """(nets to stop, nets to prune, release, checkpoint), cleared."""
        with self.lock:
            out = (frozenset(self.stop), frozenset(self.prune), self.release, self.checkpoint)
            self.stop.clear()
            self.prune.clear()
            self.checkpoint = False
            return out


class _Stdin:
    """Every stdin line, read on one thread: an assignment is given its controls at once (so a
    control that follows it before its training starts is kept) and queued for the main loop, a
    control goes to the job it names (one for a job already over is dropped), ``kill`` ends the
    process, and EOF queues None (no more work)."""

    def __init__(self) -> None:
        self.assigns: queue.Queue[tuple[P.Assign, Controls] | str | None] = queue.Queue()
        self.lock = threading.Lock()
        self.job: tuple[str, Controls] | None = None  # the job training now and its controls

    def attach(self, job_id: str, controls: Controls) -> None:
        with self.lock:
            self.job = (job_id, controls)

    def detach(self, job_id: str) -> None:
        """The job is over: later controls naming it are dropped."""
        with self.lock:
            if self.job is not None and self.job[0] == job_id:
                self.job = None

    def read(self) -> None:
        for line in sys.stdin:
            try:
                msg = P.parse(P.WorkerRequest, line.encode())
            except ValueError as e:
                with self.lock:
                    idle = self.job is None
                if idle:
                    self.assigns.put(str(e))  # garbage where work was due: the main loop says so
                continue
            if isinstance(msg, P.Assign):
                controls = Controls(prune=set(msg.prune_nets))  # pruned already: end them at the first epoch
                self.attach(msg.job_id, controls)
                self.assigns.put((msg, controls))
            elif isinstance(msg, P.Control):
                if msg.action == "kill":
                    os._exit(3)
                with self.lock:
                    job = self.job
                if job is not None and job[0] == msg.job_id:
                    job[1].apply(msg)
        self.assigns.put(None)


def _resident_bytes() -> int:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0  # not Linux: the job cap alone retires Trainers


_DATA: dict[str, Dataset] = {}  # the last data set, by content hash: the next job often wants it again


class _Trainer:
    """One job (one attempt of a bundle) in this process."""

    def __init__(self, link: _Link, assign: P.Assign, worker: str, cache: Path, parent: int, controls: Controls) -> None:
        self.link, self.a, self.worker, self.cache = link, assign, worker, cache
        self.controls = controls  # made when its Assign was read (_Stdin)
        self.released = False
        self.leaving = False  # told to stop (SIGTERM) or orphaned: no further job after this one
        self.last_epoch = 0
        self.parent = parent  # the worker daemon's PID; if it dies we are re-parented
        self.last_fitness = -1e9
        self.last_progress = -1e9
        # nets that ask for no epoch interval are snapshotted by training time (Assign.snapshot_seconds)
        self.timed = any(not n.config.get("checkpoint_every") for n in assign.nets)
        self.snapshot_at = math.inf  # when the next timed snapshot is due (set once training starts)
        self.asked = False  # the coordinator asked for a checkpoint: the pause's upload says so
        self.judged = frozenset(assign.judge_epochs)  # epochs its stage's pruner judges nets at

    @property
    def bus(self) -> Bus:
        return self.link.bus  # the current session (see _Link.reopen)

    def upload(self, states: list[NetState], reason: str, epoch: int) -> None:
        blob = states_to_bytes(states)
        meta = P.Upload(run_id=self.a.run_id, job_id=self.a.job_id, worker_id=self.worker, reason=reason,  # type: ignore[arg-type]
                        epoch=epoch, sha256=P.sha256(blob), size=len(blob))
        start = time.monotonic()
        deadline, told = start + UPLOAD_PATIENCE_S, start
        delay, tries = 0.2, 0
        while True:
            tries += 1
            try:
                reply = P.UploadReply.model_validate_json(
                    self.bus.ask(P.coord_report(self.worker), blob, attachment=meta.model_dump_json().encode(), timeout=30))
                if reply.stored:
                    if tries > 1:
                        log.warning("%s of %s stored after %d tries (%.0f s)", reason, self.a.job_id, tries,
                                    time.monotonic() - start)
                    return
                err = reply.reason
                if reason == "snapshot" and not reply.resend:
                    # refused (the run is paused, the disk full): training goes on, the next
                    # snapshot tries again; a release or a result is kept until it is stored
                    log.warning("snapshot at epoch %d not stored: %s", epoch, err)
                    return
                self.link.unanswered.answered()
            except NoReply as e:  # nobody answered: the coordinator is away, or this session cannot reach it
                err = str(e)
                if self.link.unanswered.missed(time.monotonic()):
                    self.link.reopen(f"tries of the {reason} upload of {self.a.job_id} unanswered")
            except (BusError, ValueError) as e:
                err = str(e)
                self.link.unanswered.answered()
            now = time.monotonic()
            if now > deadline:
                raise BusError(f"upload of {reason} for {self.a.job_id} never acknowledged: {err}")
            if tries == 1 or now - told >= UPLOAD_TOLD_S:  # said, not each try: the worker's log stays readable
                told = now
                log.warning("%s of %s not stored yet (try %d, %.0f s): %s; trying again for up to %.0f s", reason,
                            self.a.job_id, tries, now - start, err, deadline - now)
            time.sleep(delay)
            delay = min(delay * 2, 5.0)

    def _fetch(self, key: str, expect_sha: str | None, cache: Path | None, timeout: float = 60.0) -> bytes:
        """:func:`fetch_blob` on the current session, opening a fresh one when rounds go unheard
        (the same rule as uploads: :class:`angel.bus.Unanswered`)."""

        def unheard() -> None:
            if self.link.unanswered.missed(time.monotonic()):
                self.link.reopen(f"asks for {key} of {self.a.job_id} unanswered")

        blob = fetch_blob(lambda: self.bus, key, expect_sha, cache, timeout, unheard)
        self.link.unanswered.answered()
        return blob

    def fetch_data(self) -> Dataset:
        """The job's data set by content hash: the worker's cache, else the coordinator (re-fetched if damaged)."""
        ref = self.a.data
        if ref.hash in _DATA:
            return _DATA[ref.hash]
        path = data_cache_path(self.cache, ref.hash)
        for _ in range(2):
            self._fetch(P.coord_data(ref.hash), None, path)
            try:
                data = load_npz(path)
                if data.content_hash() == ref.hash:
                    _DATA.clear()
                    _DATA[ref.hash] = data
                    return data
            except DataError:
                pass
            path.unlink(missing_ok=True)  # a damaged or stale cache entry: fetch again
        raise BusError(f"data set {ref.hash[:12]} does not match its content hash")

    def on_epoch(self, report: EpochReport) -> Directive | None:
        self.last_epoch = report.epoch
        now = time.monotonic()
        if now - self.last_progress >= FITNESS_EVERY_S or report.ended:
            # the daemon's view of our epoch (its status, a failure report): a few times a second
            # is plenty, and every line wakes it up, taking a core from this epoch's threads
            self.last_progress = now
            try:
                sys.stdout.write(f'{{"epoch": {report.epoch}}}\n')
                sys.stdout.flush()
            except (BrokenPipeError, OSError):
                pass  # our daemon is gone: the parent check below hands the work back
        # live fitness is for people watching: at most every FITNESS_EVERY_S (and whenever nets end);
        # the complete curves travel with the snapshots and the result
        due = report.test_error is not None and now - self.last_fitness >= FITNESS_EVERY_S
        # an epoch the stage's pruner judges at: its nets' best errors, exactly, whatever the rate
        judged = bool(self.judged) and any(e in self.judged for e in report.epochs)
        if due or report.ended or judged:
            self.last_fitness = now
            msg = P.FitnessReport(
                run_id=self.a.run_id, job_id=self.a.job_id, worker_id=self.worker, epoch=report.epoch,
                net_ids=list(report.net_ids), epochs=list(report.epochs),
                train_error=[_finite(v) for v in report.train_error],
                test_error=None if report.test_error is None else [_finite(v) for v in report.test_error],
                validation_error=None if report.validation_error is None
                else [_finite(v) for v in report.validation_error],
                ended=[(n, s.value) for n, s in report.ended],
                best_test_error=[_finite(v) for v in report.best_test_error] if judged else None,
                best_validation_error=[_finite(v) for v in report.best_validation_error]
                if judged and report.best_validation_error else None,
                curves={k: [_finite(v) for v in values] for k, values in report.curves.items()} or None,
            )
            try:
                self.bus.put(P.job_fitness(self.worker, self.a.job_id), msg.model_dump_json().encode())
            except BusError:
                pass  # live fitness is best effort; results and checkpoints carry the full history
        while not self.controls.running.wait(0.1):  # suspended: the owner is using the machine
            if os.getppid() != self.parent:
                break  # the daemon died while we were suspended: carry on and release below
        if os.getppid() != self.parent and not self.released:
            self.controls.release = True  # orphaned: our worker daemon is gone, hand the work back
            self.leaving = True
        stop, prune, release, checkpoint = self.controls.take()
        if release:
            self.released = True
        self.asked |= checkpoint
        return Directive(stop=stop, prune=prune, pause=release or checkpoint or (self.timed and now >= self.snapshot_at))

    def on_checkpoint(self, states: list[NetState]) -> None:
        self.upload(states, "snapshot", states[0].epoch)

    def run(self) -> int:
        a = self.a
        data = self.fetch_data()
        jobs = [job_from_spec(n) for n in a.nets]
        states: list[NetState]
        dtype = torch.float64 if a.precision == "fp64" else torch.float32
        if a.resume:
            ck = self._fetch(P.coord_ckpt(a.run_id, a.resume), a.resume, None)
            by_id = {s.net_id: s for s in states_from_bytes(ck, f"checkpoint {a.resume[:12]}")}
            states = [by_id.get(j.net_id) or init_state(j, dtype) for j in jobs]
        else:
            states = [init_state(j, dtype) for j in jobs]
        self.snapshot_at = time.monotonic() + self.a.snapshot_seconds
        while True:
            running = [s for s in states if not s.status.is_finished()]
            if not running:
                break
            out = train(running, data, on_epoch=self.on_epoch, on_checkpoint=self.on_checkpoint,
                        precision=a.precision, engine=a.engine, device=a.device, routines=a.routines,
                        memory=device_memory(a.device))
            by_id = {s.net_id: s for s in out}
            states = [by_id.get(s.net_id, s) for s in states]
            if any(s.status is NetStatus.RUNNING for s in states):  # paused: a checkpoint, a release, or time
                reason = "release" if self.released else "requested" if self.asked else "snapshot"
                self.upload(states, reason, max(s.epoch for s in states))
                self.asked, self.snapshot_at = False, time.monotonic() + self.a.snapshot_seconds
                if self.released:
                    try:
                        sys.stdout.write('{"done": true}\n')
                        sys.stdout.flush()
                    except (BrokenPipeError, OSError):
                        pass
                    return 0
        self.upload(states, "result", max(s.epoch for s in states))
        try:
            sys.stdout.write('{"done": true}\n')  # the daemon may give our slot away now
            sys.stdout.flush()
        except (BrokenPipeError, OSError):
            pass
        return 0


def device_memory(device: str) -> int | None:
    """Bytes a bundle may take on ``device`` now: 90% of a GPU's free memory, half of what the
    machine says is available for a CPU (its owner's programs need the rest); None where it
    cannot be read. A bundle bigger than that trains as several, one after another
    (:func:`mammoth_core.train.bundle_size`), rather than failing for lack of memory."""
    dev = torch.device(device)
    if dev.type == "cuda":
        try:
            return int(0.9 * torch.cuda.mem_get_info(dev)[0])
        except (RuntimeError, AssertionError):
            return None
    if dev.type != "cpu":
        return None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024 // 2
    except (OSError, ValueError, IndexError):
        pass
    return None


def _finite(v: float) -> float | None:
    return v if v == v and abs(v) != float("inf") else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="workers.trainer")
    ap.add_argument("--connect", action="append", required=True)
    ap.add_argument("--worker", required=True)
    ap.add_argument("--cache", required=True)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--lease-ms", type=int, default=3000)
    ap.add_argument("--parent", type=int, default=0, help="the worker daemon's PID (default: our parent now)")
    ap.add_argument("--max-jobs", type=int, default=100, help="jobs to take before retiring (a fresh Trainer follows)")
    args = ap.parse_args(argv)
    # what goes wrong reaches the worker's log (our stderr is the daemon's), with the time it did
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    parent = args.parent or os.getppid()  # given by the daemon: it may die before we get here
    if args.threads > 0:
        torch.set_num_threads(args.threads)

    # Until work arrives SIGTERM keeps its default (end now): there is nothing to hand back, and
    # the main thread may sit inside zenoh's session open, where no Python handler would run.
    # A watchdog ends a waiting Trainer whose daemon died (its router may be gone for good).
    waiting = threading.Event()
    waiting.set()
    threading.Thread(target=_follow_parent, args=(parent, waiting), daemon=True).start()
    try:
        os.nice(10)  # the machine's owner comes first: Trainers yield the CPU to anything interactive
    except OSError:
        pass
    # Start warm: join the bus and wake torch's thread pool before the work arrives, so a job
    # starts in milliseconds once assigned (the daemon keeps one such Trainer waiting).
    extra = json.loads(os.environ.pop("ANGEL_BUS_EXTRA", "{}") or "{}")  # TLS, credentials (see daemon)
    link = _Link(BusConfig(connect=tuple(args.connect), lease_ms=args.lease_ms, extra=extra))
    try:
        x = torch.rand(256, 256)
        _ = x @ x
        stdin = _Stdin()
        threading.Thread(target=stdin.read, daemon=True, name="stdin").start()
        first = _resident_bytes()
        for _ in range(max(1, args.max_jobs)):
            print(json.dumps({"ready": True}), flush=True)
            got = stdin.assigns.get()
            if got is None:
                return 0  # the daemon closed our stdin: no more work
            if isinstance(got, str):
                print(f"trainer: bad assignment: {got}", file=sys.stderr)
                return 2
            assign, controls = got
            trainer = _Trainer(link, assign, args.worker, Path(args.cache), parent, controls)

            def _term(*_: object, trainer: _Trainer = trainer) -> None:
                # asked to stop: hand the work back (checkpoint, upload, exit) at the next epoch. No
                # lock: this runs on the main thread, which may hold it in Controls.take() right now;
                # a flag store and an Event.set() are safe without it
                trainer.controls.release = True
                trainer.controls.running.set()
                trainer.leaving = True

            signal.signal(signal.SIGTERM, _term)
            waiting.clear()  # from here an orphaned Trainer releases its job at the next epoch
            link.announce(P.alive_trainer(args.worker, assign.job_id))
            code = trainer.run()
            stdin.detach(assign.job_id)
            link.withdraw()  # the job is over (its result or release stored): its token goes
            signal.signal(signal.SIGTERM, signal.SIG_DFL)  # waiting again: nothing to hand back
            if code or trainer.leaving or os.getppid() != parent or _resident_bytes() - first > MAX_GROWTH:
                return code
            waiting.set()
        return 0  # served --max-jobs jobs: a fresh Trainer takes the next
    finally:
        link.close()


def _follow_parent(parent: int, waiting: threading.Event) -> None:
    """End a Trainer still waiting for work once its daemon is gone."""
    while waiting.is_set():
        if os.getppid() != parent:
            os._exit(0)
        time.sleep(0.5)


if __name__ == "__main__":
    sys.exit(main())
