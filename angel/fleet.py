"""A simulated fleet: hundreds of worker daemons that speak the real protocol but do not train.

It exists to measure the coordinator at scale (``bench/fleet.py``) and to test it with many
machines on one small computer (``tests/system/test_fleet.py``). A simulated worker looks, on
the bus, like ``angel worker`` (:mod:`workers.daemon`) with one Trainer child per job
(:mod:`workers.trainer`):

* it declares ``angel/alive/worker/{wid}``, serves ``angel/worker/{wid}/rpc`` (``Assign`` is
  accepted when a slot is free and refused ``all N slots busy`` otherwise, ``Control`` and
  ``WorkerStatusRequest`` as the daemon answers them), and puts its ``WorkerStatus`` every
  ``status_every`` seconds and at once on a change. Its first status says ``no observation yet``
  and is unavailable, the next (0.2 s later) available, as the daemon's ``always`` policy does;
* each accepted ``Assign`` becomes a simulated Trainer on a **Zenoh session of its own**, as a
  Trainer process has: it declares ``angel/alive/trainer/{wid}/{job}``, fetches the data set by
  hash once per worker (``BlobMeta`` checked), resumes from ``Assign.resume`` when set, and then
  walks the bundle's epochs at ``epochs_per_second``, with the bundle engine's rules: the test
  set evaluated at epoch 0, every ``eval_every`` epochs and at the last; a net ends at
  ``max_epochs`` (``finished``) or after ``patience`` epochs without improvement (``stopped``).
  It puts ``FitnessReport`` on ``angel/fitness/{wid}/{job}`` on evaluated epochs at most every
  ``fitness_every`` seconds (and on every epoch in which a net ends), uploads snapshots every
  ``checkpoint_every`` epochs, obeys ``stop_nets``, ``release``, ``checkpoint``, ``suspend``,
  ``resume`` and ``kill``, and at the end uploads the final states (``reason: "result"``) as a
  real checkpoint blob (:func:`mammoth_core.checkpoint.states_to_bytes`) of
  :class:`~mammoth_core.state.NetState` with initial weights and synthetic error histories.
  Its slot is free once the result is acknowledged; then its session closes and its token
  vanishes. A killed one vanishes without uploading, and its worker reports ``JobFailed``
  ("Trainer exited with signal 9 after epoch N"), as the daemon does.

Why sessions are shared this way: a real farm has one Zenoh session per daemon and one per
Trainer. Five hundred Python processes (about 230 MB each with torch imported) do not fit on a
2-core machine, so many simulated workers share one process and one session for their worker
keys and tokens (``per_process``, 50 by default), while each running simulated Trainer opens its
own short-lived session (about 4 ms on loopback) so that its liveliness token appears and
vanishes with its work exactly as a Trainer's does. :class:`Fleet` spreads the workers over
several such processes (``python -m angel.fleet``), started in their own process groups and
stopped by PID (SIGINT, then SIGKILL).

Not simulated: the content-hash check of the data set (only the blob's SHA-256 is checked, the
NPZ is not loaded), training itself, divergence, the owner's availability policy (always
available), speed measurement (``speed`` is declared) and snapshots by training time
(``Assign.snapshot_seconds``, for nets that set no ``checkpoint_every``: bench/fleet.py sets one).
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import mammoth_core._numerics  # noqa: F401  (flush denormals before torch starts its threads)
import torch

from angel import protocol as P
from angel.bus import Bus, BusConfig, BusError, Request
from mammoth_core.checkpoint import states_from_bytes, states_to_bytes
from mammoth_core.spec import MLPSpec
from mammoth_core.state import NetJob, NetState, NetStatus, TrainConfig, init_state
from workers.trainer import Controls

__all__ = ["Fleet", "FleetSettings", "SimFleet", "SimWorker", "main", "synthetic_errors", "worker_ids"]

log = logging.getLogger("angel.fleet")

UPLOAD_PATIENCE_S = 600.0  # as workers/trainer.py: retry an upload this long while the coordinator is away
WAKE_EVERY_S = 0.1  # a simulated Trainer looks at its controls at least this often (simulated time)


def worker_ids(count: int, first: int = 0, prefix: str = "sim") -> list[str]:
    """``sim-0000``, ``sim-0001``, ...: single key chunks, as worker ids must be."""
    return [f"{prefix}-{i:04d}" for i in range(first, first + count)]


@dataclass(frozen=True)
class FleetSettings:
    """One fleet process: which workers it hosts and how fast its simulated Trainers go."""

    connect: tuple[str, ...]
    workers: tuple[str, ...]
    slots: int = 1
    speed: float = 1e7  # declared weight adjustments per second (every simulated worker the same)
    epochs_per_second: float = 50.0  # simulated training pace of every bundle
    status_every: float = 2.0  # as the daemon's default
    fitness_every: float = 0.1  # as workers/trainer.py FITNESS_EVERY_S
    lease_ms: int = 3000
    release_timeout: float = 60.0  # on stop: how long running jobs get to hand their work back
    bus_extra: dict[str, object] = field(default_factory=dict)


# ----------------------------------------------------------------------------------------------
# synthetic training: plausible error curves, no arithmetic on weights
# ----------------------------------------------------------------------------------------------
def synthetic_errors(seed: int, hidden: int, outputs: int, max_epochs: int, epoch: int) -> tuple[float, float]:
    """(train SSE, test SSE) of a simulated net at ``epoch``: a pure function of its seed.

    Both fall exponentially from the constant-output error towards a floor that is lower for
    more hidden units; the test error sits above the training error and creeps up again after
    about three time constants (over-training), so ``patience`` has something to stop.
    """
    u = [((seed >> (8 * k)) & 0xFF) / 255.0 for k in range(4)]  # four numbers in [0, 1] from the seed
    start = 100.0 * outputs
    floor = start * (0.04 + 0.3 / (hidden + 1)) * (0.8 + 0.4 * u[0])
    tau = 1.0 + max(1, max_epochs) * (0.05 + 0.25 * u[1])
    wiggle = 0.01 * start * math.sin(0.7 * epoch + 6.0 * u[2]) * math.exp(-epoch / (3 * tau))
    train = floor + (start - floor) * math.exp(-epoch / tau) + wiggle
    overfit = floor * (0.5 * u[3]) * max(0.0, epoch - 3 * tau) / max(1, max_epochs)
    test = train * (1.05 + 0.2 * u[3]) + overfit
    return train, test


@dataclass
class _SimNet:
    """One net of a simulated bundle, with the bundle engine's bookkeeping (see mammoth_core.bundle)."""

    spec: P.NetJobSpec
    epoch: int = 0
    train_error: list[float] = field(default_factory=list)
    test_error: list[float] = field(default_factory=list)
    best_epoch: int | None = None
    best_error: float = math.inf
    status: str = "running"

    @property
    def net_id(self) -> str:
        return self.spec.net_id

    def cfg(self, key: str, default: int) -> int:
        v = self.spec.config.get(key)
        return default if v is None or isinstance(v, str) else int(v)

    @property
    def max_epochs(self) -> int:
        return self.cfg("max_epochs", 1000)

    @property
    def eval_every(self) -> int:
        return max(1, self.cfg("eval_every", 1))

    @property
    def checkpoint_every(self) -> int:
        return self.cfg("checkpoint_every", 0)

    @property
    def patience(self) -> int | None:
        p = self.spec.config.get("patience")
        return None if p is None or isinstance(p, str) else int(p)

    def due(self) -> bool:
        return self.epoch % self.eval_every == 0 or self.epoch >= self.max_epochs

    def evaluate(self) -> tuple[float, float | None]:
        """This epoch's errors (test only when due), appended to the history."""
        train, test = synthetic_errors(self.spec.seed, self.spec.layers[1], self.spec.layers[-1],
                                       self.max_epochs, self.epoch)
        due = self.due()
        self.train_error.append(train)
        self.test_error.append(test if due else math.nan)
        if due and test < self.best_error:
            self.best_error, self.best_epoch = test, self.epoch
        return train, (test if due else None)

    def end_rule(self) -> str | None:
        """``finished`` at max epochs, ``stopped`` by patience, else None (bundle engine's order)."""
        if self.epoch >= self.max_epochs:
            return "finished"
        p = self.patience
        if p is not None and self.due() and self.best_epoch is not None and self.epoch - self.best_epoch >= p:
            return "stopped"
        return None


def _to_state(n: _SimNet, base: NetState) -> NetState:
    """A :class:`~mammoth_core.state.NetState` holding ``n``'s history, with ``base``'s weights."""
    return replace(base, epoch=n.epoch, train_error=list(n.train_error), test_error=list(n.test_error),
                   best_epoch=n.best_epoch, best_test_error=n.best_error, status=NetStatus(n.status))


_TEMPLATES: dict[tuple[tuple[int, ...], tuple[str, ...], bool], NetState] = {}


def _base_state(spec: P.NetJobSpec) -> NetState:
    """A net's starting state: weights of the right shapes, shared by every net of its
    architecture (a simulated Trainer never trains them; making each net's own was most of the
    simulator's cost per bundle), with the net's own job."""
    cfg = dict(spec.config)
    cfg["center_inputs"] = bool(cfg.get("center_inputs", True))
    job = NetJob(spec.net_id, MLPSpec(tuple(spec.layers), tuple(spec.activations)), spec.seed,
                 TrainConfig(**cfg))  # type: ignore[arg-type]
    key = (tuple(spec.layers), tuple(spec.activations), job.config.center_inputs)
    template = _TEMPLATES.get(key)
    if template is None:
        template = init_state(job)
        if job.config.center_inputs:
            template.input_offset = torch.zeros(spec.layers[0])  # a real Trainer keeps its inputs' mean here
        _TEMPLATES[key] = template
    return replace(template, job=job)


# ----------------------------------------------------------------------------------------------
# a simulated Trainer: one job attempt on its own session
# ----------------------------------------------------------------------------------------------
class _Killed(Exception):
    pass


class _SimJob:
    def __init__(self, worker: SimWorker, assign: P.Assign) -> None:
        self.worker = worker
        self.a = assign
        self.started = time.time()
        self.epoch = 0
        self.done = False  # its result is stored: the slot is free
        self.controls = Controls()  # the Trainer's own: the same controls, the same epoch rules
        self.killed = False
        self.wake = threading.Event()  # set by controls, so a sleeping Trainer looks at once
        self.thread = threading.Thread(target=self._run, name=f"sim {assign.job_id}", daemon=True)

    def control(self, c: P.Control) -> None:
        if c.action == "kill":
            self.killed = True
            self.controls.running.set()
        else:
            self.controls.apply(c)
        self.wake.set()

    # -- the Trainer's life ----------------------------------------------------------------
    def _run(self) -> None:
        w = self.worker
        code = 0
        try:
            with Bus(BusConfig(connect=w.s.connect, lease_ms=w.s.lease_ms, extra=dict(w.s.bus_extra))) as bus:
                bus.announce(P.alive_trainer(w.wid, self.a.job_id))
                try:
                    self._train(bus)
                except _Killed:
                    code = -signal.SIGKILL  # vanishes without a word, as after SIGKILL
        except Exception as e:  # noqa: BLE001  (a real Trainer would exit 1: its daemon reports the crash)
            log.warning("simulated trainer %s on %s failed: %s", self.a.job_id, w.wid, e)
            code = 1
        w.job_ended(self, code)

    def _train(self, bus: Bus) -> None:
        w = self.worker
        if self.a.data.hash not in w.cached:
            self._fetch(bus, P.coord_data(self.a.data.hash), None)
            w.cached.add(self.a.data.hash)
        nets = [_SimNet(spec) for spec in self.a.nets]
        bases = {n.net_id: _base_state(n.spec) for n in nets}
        if self.a.resume:
            blob = self._fetch(bus, P.coord_ckpt(self.a.run_id, self.a.resume), self.a.resume)
            for s in states_from_bytes(blob, f"checkpoint {self.a.resume[:12]}"):
                for n in nets:
                    if n.net_id == s.net_id:
                        n.epoch, n.train_error, n.test_error = s.epoch, list(s.train_error), list(s.test_error)
                        n.best_epoch, n.best_error, n.status = s.best_epoch, s.best_test_error, s.status.value
        eps = max(1e-3, w.s.epochs_per_second)
        running = [n for n in nets if n.status == "running"]
        finished: list[_SimNet] = []
        t0 = time.monotonic()
        e0 = min((n.epoch for n in running), default=0)
        last_fitness = last_wake = -math.inf
        while running:
            epochs = [n.epoch for n in running]
            errors = [n.evaluate() for n in running]
            any_due = any(te is not None for _, te in errors)
            ended: list[tuple[str, str]] = []
            for n in running:
                rule = n.end_rule()
                if rule is not None:
                    n.status = rule
                    ended.append((n.net_id, rule))
            t_e = t0 + (max(epochs) - e0 + 1) / eps  # when this epoch's work would be done
            publish = bool(ended) or (any_due and t_e - last_fitness >= w.s.fitness_every)
            if publish or t_e - last_wake >= WAKE_EVERY_S:
                self._sleep_until(t_e)
                last_wake = t_e
                self.epoch = max(epochs)
                if publish:
                    last_fitness = t_e
                    msg = P.FitnessReport(run_id=self.a.run_id, job_id=self.a.job_id, worker_id=w.wid, epoch=max(epochs),
                                          net_ids=[n.net_id for n in running], epochs=epochs,
                                          train_error=[tr for tr, _ in errors],
                                          test_error=[te for _, te in errors] if any_due else None, ended=ended)
                    try:
                        bus.put(P.job_fitness(w.wid, self.a.job_id), msg.model_dump_json().encode())
                    except BusError:
                        pass  # live fitness is best effort, as the Trainer's
            stop, prune, release, checkpoint = self.controls.take()
            for n in running:
                if n.status == "running" and n.net_id in stop:
                    n.status = "killed"
                elif n.status == "running" and n.net_id in prune:
                    n.status = "pruned"
            finished += [n for n in running if n.status != "running"]
            running = [n for n in running if n.status == "running"]
            for n in running:
                n.epoch += 1
            snap = [n for n in running if n.checkpoint_every and n.epoch % n.checkpoint_every == 0]
            if snap and not release:
                self._upload(bus, [*snap, *finished], bases, "snapshot")
            if release and running:
                self._upload(bus, nets, bases, "release")
                return
            if checkpoint and running:
                self._upload(bus, nets, bases, "requested")
        self._upload(bus, nets, bases, "result")

    def _sleep_until(self, t: float) -> None:
        while True:
            if self.killed:
                raise _Killed
            if self.controls.suspended:  # suspended between epochs: the owner is back
                self.controls.running.wait(0.1)
                t = max(t, time.monotonic())
                continue
            left = t - time.monotonic()
            if left <= 0:
                return
            self.wake.wait(left)
            self.wake.clear()
            if self.controls.pending:
                return  # take the controls at this epoch boundary

    def _fetch(self, bus: Bus, key: str, expect: str | None) -> bytes:
        for r in bus.query(key, timeout=60):
            if not r.ok:
                raise BusError(f"{key}: {r.text}")
            meta = P.BlobMeta.model_validate_json(r.attachment or b"{}")
            if P.sha256(r.payload) != meta.sha256 or (expect is not None and meta.sha256 != expect):
                raise BusError(f"{key}: blob damaged in transit (sha256 mismatch)")
            return r.payload
        raise BusError(f"{key}: nobody served it within 60 s")

    def _upload(self, bus: Bus, nets: Sequence[_SimNet], bases: dict[str, NetState], reason: str) -> None:
        w = self.worker
        states = [_to_state(n, bases[n.net_id]) for n in nets]
        blob = states_to_bytes(states)
        meta = P.Upload(run_id=self.a.run_id, job_id=self.a.job_id, worker_id=w.wid, reason=reason,  # type: ignore[arg-type]
                        epoch=max(n.epoch for n in nets), sha256=P.sha256(blob), size=len(blob))
        deadline = time.monotonic() + UPLOAD_PATIENCE_S
        delay = 0.2
        while True:
            if self.killed:
                raise _Killed
            try:
                reply = P.UploadReply.model_validate_json(
                    bus.ask(P.coord_report(w.wid), blob, attachment=meta.model_dump_json().encode(), timeout=30))
                if reply.stored:
                    break
                err = reply.reason
                if reason == "snapshot" and not reply.resend:
                    return  # refused (run paused, disk full): as the Trainer, go on; the next snapshot tries again
            except (BusError, ValueError) as e:
                err = str(e)
            if time.monotonic() > deadline:
                raise BusError(f"upload of {reason} for {self.a.job_id} never acknowledged: {err}")
            time.sleep(delay)
            delay = min(delay * 2, 5.0)
        if reason in ("result", "release"):
            self.done = True  # as '{"done": true}' to the daemon: the slot is free from here
            w.publish_status()


# ----------------------------------------------------------------------------------------------
# a simulated worker daemon: one worker id on its process's shared session
# ----------------------------------------------------------------------------------------------
class SimWorker:
    def __init__(self, wid: str, settings: FleetSettings, bus: Bus) -> None:
        self.wid = wid
        self.s = settings
        self.bus = bus
        self.jobs: dict[str, _SimJob] = {}
        self.cached: set[str] = set()
        self.observed = False  # the daemon's first status precedes its first policy decision
        self.lock = threading.Lock()
        self.next_status = 0.0

    def start(self) -> None:
        """Serve the RPC key, then declare the token, then say hello (the daemon's order)."""
        self.bus.serve(P.worker_rpc(self.wid), self._rpc)
        self.bus.serve(P.worker_probe(self.wid), self._probe)
        self.bus.announce(P.alive_worker(self.wid))
        self.publish_status()

    def _probe(self, req: Request) -> bytes:
        P.parse(P.WorkerStatusRequest, req.payload)  # as the daemon: nothing else is answered here
        return self.status().model_dump_json().encode()

    def _rpc(self, req: Request) -> bytes:
        msg = P.parse(P.WorkerRequest, req.payload)
        if isinstance(msg, P.Assign):
            return self._assign(msg).model_dump_json().encode()
        if isinstance(msg, P.Control):
            with self.lock:
                job = self.jobs.get(msg.job_id)
            if job is None:
                return P.ControlReply(ok=False, reason=f"no job {msg.job_id} here").model_dump_json().encode()
            job.control(msg)
            return P.ControlReply(ok=True).model_dump_json().encode()
        return self.status().model_dump_json().encode()

    def _assign(self, a: P.Assign) -> P.AssignReply:
        with self.lock:
            if a.job_id in self.jobs:
                return P.AssignReply(accepted=True, reason="already running")
            if sum(1 for j in self.jobs.values() if not j.done) >= self.s.slots:
                return P.AssignReply(accepted=False, reason=f"all {self.s.slots} slots busy", busy=True)
            if not self.observed:
                return P.AssignReply(accepted=False, reason="unavailable: no observation yet")
            job = self.jobs[a.job_id] = _SimJob(self, a)
        job.thread.start()
        self.publish_status()
        return P.AssignReply(accepted=True)

    def job_ended(self, job: _SimJob, code: int) -> None:
        with self.lock:
            self.jobs.pop(job.a.job_id, None)
        if code != 0:
            how = f"signal {-code}" if code < 0 else f"code {code}"
            failed = P.JobFailed(run_id=job.a.run_id, job_id=job.a.job_id, worker_id=self.wid,
                                 reason=f"Trainer exited with {how} after epoch {job.epoch}", last_epoch=job.epoch,
                                 exit_code=code)
            try:
                self.bus.ask(P.coord_report(self.wid), b"", attachment=failed.model_dump_json().encode(), timeout=10)
            except BusError as e:
                log.warning("could not report %s: %s", failed.reason, e)
        self.publish_status()

    def status(self) -> P.WorkerStatus:
        with self.lock:
            jobs = [P.JobInfo(job_id=j.a.job_id, run_id=j.a.run_id, pid=os.getpid(), epoch=j.epoch, nets=len(j.a.nets),
                              suspended=j.controls.suspended, started=j.started) for j in self.jobs.values()]
        if self.observed:
            available, action, reason = True, "run", "available: always available"
        else:
            available, action, reason = False, "release", "no observation yet"
        return P.WorkerStatus(worker_id=self.wid, host=socket.gethostname(), pid=os.getpid(), slots=self.s.slots,
                              speed=self.s.speed, available=available, action=action, reason=reason,  # type: ignore[arg-type]
                              jobs=jobs, cached_data=sorted(self.cached)[:1000])

    def publish_status(self) -> None:
        try:
            self.bus.put(P.worker_status(self.wid), self.status().model_dump_json().encode())
        except BusError as e:
            log.warning("status of %s not published: %s", self.wid, e)

    def stop(self) -> list[_SimJob]:
        """Ask every running job to hand its work back (as the daemon does on SIGTERM)."""
        with self.lock:
            jobs = list(self.jobs.values())
        for j in jobs:
            j.control(P.Control(job_id=j.a.job_id, action="release", reason="worker stopping"))
        return jobs


# ----------------------------------------------------------------------------------------------
# one fleet process: many simulated workers, one session
# ----------------------------------------------------------------------------------------------
class SimFleet:
    def __init__(self, settings: FleetSettings, bus: Bus | None = None) -> None:
        self.s = settings
        self.bus = bus or Bus(BusConfig(connect=settings.connect, lease_ms=settings.lease_ms,
                                        extra=dict(settings.bus_extra)))
        self.workers = [SimWorker(wid, settings, self.bus) for wid in settings.workers]
        self.stopping = threading.Event()

    def run(self) -> None:
        """Serve until :meth:`stop` (SIGINT/SIGTERM in ``main``)."""
        for w in self.workers:
            w.start()
        if self.stopping.wait(0.2):  # the daemon's policy looks at the machine 0.2 s after start
            return self._shutdown()
        now = time.monotonic()
        n = max(1, len(self.workers))
        for i, w in enumerate(self.workers):
            w.observed = True
            w.publish_status()
            w.next_status = now + self.s.status_every * (1 + i / n)  # spread the periodic puts
        log.info("fleet of %d simulated workers up (%s .. %s)", n, self.s.workers[0], self.s.workers[-1])
        while not self.stopping.wait(0.05):
            now = time.monotonic()
            for w in self.workers:
                if now >= w.next_status:
                    w.publish_status()
                    w.next_status = now + self.s.status_every
        self._shutdown()

    def stop(self) -> None:
        self.stopping.set()

    def _shutdown(self) -> None:
        jobs = [j for w in self.workers for j in w.stop()]
        deadline = time.monotonic() + self.s.release_timeout
        for j in jobs:
            j.thread.join(max(0.1, deadline - time.monotonic()))
        self.bus.close()


# ----------------------------------------------------------------------------------------------
# the launcher: fleet processes spread over the workers
# ----------------------------------------------------------------------------------------------
class Fleet:
    """``workers`` simulated workers in processes of ``per_process`` each, on loopback.

    ``options`` are extra ``python -m angel.fleet`` flags (``--epochs-per-second 20``, ...).
    """

    def __init__(self, connect: str, workers: int, log_dir: Path, per_process: int = 50, prefix: str = "sim",
                 options: Sequence[str] = ()) -> None:
        self.connect = connect
        self.n_workers = workers
        self.per_process = max(1, per_process)
        self.prefix = prefix
        self.options = tuple(options)
        self.log_dir = log_dir
        self.procs: list[subprocess.Popen[bytes]] = []

    @property
    def worker_ids(self) -> list[str]:
        return worker_ids(self.n_workers, 0, self.prefix)

    def start(self) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        for k, first in enumerate(range(0, self.n_workers, self.per_process)):
            count = min(self.per_process, self.n_workers - first)
            with open(self.log_dir / f"fleet-{k + 1}.log", "ab") as out:
                self.procs.append(subprocess.Popen(
                    [sys.executable, "-m", "angel.fleet", "--connect", self.connect, "--first", str(first),
                     "--count", str(count), "--prefix", self.prefix, *self.options],
                    stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
                    env={**os.environ, "PYTHONUNBUFFERED": "1"}))

    def pids(self) -> list[int]:
        return [p.pid for p in self.procs]

    def alive(self) -> list[int]:
        return [p.pid for p in self.procs if p.poll() is None]

    def wait_ready(self, bus: Bus, timeout: float = 120.0) -> None:
        """Until every simulated worker's token is alive."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            dead = [p for p in self.procs if p.poll() is not None]
            if dead:
                raise BusError(f"a fleet process exited with code {dead[0].returncode}; logs in {self.log_dir}")
            if len(bus.alive(P.K_ALIVE_WORKER, timeout=2.0)) >= self.n_workers:
                return
            time.sleep(0.3)
        raise BusError(f"{self.n_workers} simulated workers did not come up within {timeout:g} s")

    def stop(self, timeout: float = 30.0) -> None:
        """SIGINT every fleet process (their jobs hand back their work), then SIGKILL by PID."""
        from angel.local import stop_processes

        stop_processes(self.procs, timeout)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="angel.fleet", description="Simulated ANGEL workers (no training).")
    ap.add_argument("--connect", action="append", required=True, help="router endpoint, e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--count", type=int, default=50, help="simulated workers in this process")
    ap.add_argument("--first", type=int, default=0, help="number of the first worker id")
    ap.add_argument("--prefix", default="sim", help="worker ids are PREFIX-NNNN")
    ap.add_argument("--slots", type=int, default=1)
    ap.add_argument("--speed", type=float, default=1e7, help="declared weight adjustments per second")
    ap.add_argument("--epochs-per-second", type=float, default=50.0)
    ap.add_argument("--status-every", type=float, default=2.0)
    ap.add_argument("--fitness-every", type=float, default=0.1)
    ap.add_argument("--lease-ms", type=int, default=3000)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    torch.set_num_threads(1)  # building checkpoints is all the arithmetic here; no OpenMP spinning
    settings = FleetSettings(connect=tuple(args.connect), workers=tuple(worker_ids(args.count, args.first, args.prefix)),
                             slots=args.slots, speed=args.speed, epochs_per_second=args.epochs_per_second,
                             status_every=args.status_every, fitness_every=args.fitness_every, lease_ms=args.lease_ms)
    fleet = SimFleet(settings)
    signal.signal(signal.SIGTERM, lambda *_: fleet.stop())
    signal.signal(signal.SIGINT, lambda *_: fleet.stop())
    fleet.run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
