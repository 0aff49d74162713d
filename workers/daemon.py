"""The worker daemon: ``angel worker --connect ...`` on a spare machine.

It announces itself (liveliness), measures its speed in weight adjustments per second on a
reference bundle at start and now and then, reports its availability under the owner's policy,
and runs each job it is given in a Trainer child process it supervises:

* Trainers start with ``subprocess`` in their own process group (never ``fork`` after zenoh
  opened); their stdin carries the assignment and control messages, their stdout progress lines.
* When the policy says the owner is back the Trainers are suspended between epochs (a fused
  epoch takes milliseconds, so the owner gets the CPU back at once; unlike SIGSTOP this keeps
  their bus sessions alive, so they are not taken for dead); if the owner stays, they
  checkpoint, upload and release their work, which the coordinator restarts elsewhere; if the
  owner leaves again in time they resume.
* It offers each device it has as slots of their own, with their own measured speeds: the CPU
  (``--slots``) and each CUDA GPU (one slot each), or the ``--device`` list it is given; the
  Executor places each job on one of them (``Assign.device``).
* A Trainer that has delivered its job's result says it is ready again and waits as the
  worker's next Trainer (see :mod:`workers.trainer`), so back-to-back jobs pay no process start;
  one waits at most (a second one returning is told to exit), and one started with another
  torch thread count than the worker's current one is not kept.
* The data sets the jobs next in the queue train on (``Assign.prefetch``) are fetched into the
  cache while the job just started trains, one at a time, so a job on another data set starts
  without waiting for its data (``--no-prefetch``: not on a metered link).
* A Trainer that dies is reported to the coordinator as an event with its reason ("Trainer
  exited with signal 9 after epoch 41"); the daemon outlives it.
* On SIGTERM/SIGINT the daemon releases its jobs (checkpoint and upload), waits for the Trainers,
  kills stragglers by PID, and leaves the bus.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from angel import protocol as P
from angel.bus import Bus, BusConfig, BusError, Request
from workers.blobs import data_cache_path, fetch_blob

__all__ = ["WorkerSettings", "WorkerDaemon", "measure_speed", "default_cache_dir", "state_dir"]

log = logging.getLogger("angel.worker")

_HASH = re.compile(r"[0-9a-f]{64}")


def default_cache_dir() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "angel"


def state_dir(worker_id: str, root: Path | None = None) -> Path:
    """Where a worker keeps its pause flag and cache; ``angel worker pause`` writes here."""
    return (root or default_cache_dir()) / "workers" / worker_id


@dataclass(frozen=True)
class WorkerSettings:
    """Everything a worker daemon is told at start-up (read once, passed down)."""

    connect: tuple[str, ...]
    worker_id: str
    slots: int = 1
    threads: int = 0  # torch threads per Trainer; 0 = chosen from the cores other processes leave free
    threads_every: float = 10.0  # with threads=0: look again at the free cores this often
    policy: str = "always"
    cache_dir: Path = field(default_factory=default_cache_dir)
    status_every: float = 2.0
    policy_every: float = 2.0
    speed_every: float = 900.0  # re-measure speed when idle at most this often
    speed: float | None = None  # declared speed (simulated fleets, tests) instead of measuring
    lease_ms: int = 3000
    release_timeout: float = 60.0
    bus_extra: dict[str, object] = field(default_factory=dict)  # zenoh config: TLS, credentials (passed to Trainers)
    trainer_jobs: int = 100  # jobs one Trainer process takes before a fresh one replaces it
    devices: tuple[str, ...] = ()  # torch devices to offer (cpu, cuda:0, ...); () = the CPU and every CUDA GPU
    # tests and simulations: extra slots that train on the CPU under a name and a declared speed,
    # so placement by device can be tested on machines without a GPU
    fake_devices: tuple[tuple[str, float], ...] = ()
    prefetch: bool = True  # fetch the data sets the next jobs want (Assign.prefetch) while a job trains


@dataclass
class Device:
    """One device slot group this worker offers."""

    name: str  # as offered on the wire (Assign.device)
    torch: str  # what the Trainer trains on
    slots: int
    speed: float
    memory: int | None = None
    declared: bool = False  # speed given, not measured


RETURN_WAIT = 2.0  # seconds an assignment waits for a Trainer that has handed in its result to come back


def measure_speed(threads: int = 0, device: str = "cpu") -> float:
    """Weight adjustments per second of the fused engine on a reference bundle (1024-H-11, H=2,4,6,8)."""
    import mammoth_core._numerics  # noqa: F401  (flush denormals before torch starts its threads)
    import torch

    from mammoth_core.data.dataset import Dataset
    from mammoth_core.spec import MLPSpec
    from mammoth_core.state import NetJob, TrainConfig
    from mammoth_core.train import train

    before = torch.get_num_threads()
    if threads > 0:
        torch.set_num_threads(threads)
    try:
        g = torch.Generator().manual_seed(0)
        x = torch.rand(1000, 1024, generator=g)
        t = torch.rand(1000, 11, generator=g)
        data = Dataset(x[:500], t[:500], x[500:], t[500:], name="speed-probe")
        cfg = TrainConfig(max_epochs=40)
        jobs = [NetJob(f"probe{h}", MLPSpec((1024, h, 11)), h, cfg) for h in (2, 4, 6, 8)]
        train(jobs[:1], data, device=device)  # warm-up
        t0 = time.perf_counter()
        states = train(jobs, data, device=device)  # (its states come back to the CPU: the device is done)
        seconds = time.perf_counter() - t0
        return sum(s.weight_adjustments for s in states) / seconds
    finally:
        torch.set_num_threads(before)


@dataclass
class _Job:
    assign: P.Assign
    proc: subprocess.Popen[str]
    started: float
    epoch: int = 0
    suspended: bool = False
    released: bool = False
    done: bool = False
    threads: int = 0  # its Trainer's torch threads
    nth: int = 1  # this is its Trainer's nth job (it retires after WorkerSettings.trainer_jobs)
    device: str = "cpu"


def choose_threads(free: float | None, cores: int, slots: int) -> int:
    """Torch threads per Trainer: the cores other processes leave free, shared by the slots
    (oversubscribed, torch's threads wait on each other: 5-23x slower measured on a busy 2-core
    machine). A core counts as free when at least three quarters of it is."""
    usable = cores if free is None else min(cores, int(free + 0.25))
    return max(1, usable // max(1, slots))


_SAY = {"run": "work may run", "suspend": "work suspended", "release": "work handed back, nothing new starts"}


class WorkerDaemon:
    def __init__(self, settings: WorkerSettings, bus: Bus | None = None,
                 observe: Callable[[list[int], bool], object] | None = None) -> None:
        self.s = settings
        self.bus = bus or Bus(BusConfig(connect=settings.connect, lease_ms=settings.lease_ms,
                                        extra=dict(settings.bus_extra)))
        self.jobs: dict[str, _Job] = {}
        self.lock = threading.RLock()
        self.stopping = threading.Event()
        self.state_dir = state_dir(settings.worker_id, settings.cache_dir)
        self.state_dir.mkdir(parents=True, exist_ok=True)
        # a Trainer not running a job (the waiting one, or one being started): pid -> (its torch
        # threads, jobs it has taken)
        self._idle_trainers: dict[int, tuple[int, int]] = {}
        self._back = threading.Condition(self.lock)  # a Trainer came back (or its job ended)
        self._warm: subprocess.Popen[str] | None = None
        self._fetching: set[str] = set()  # data sets being fetched ahead
        self.threads = settings.threads or self._free_threads()
        self.threads_at = time.monotonic()
        self.speed = settings.speed if settings.speed is not None else measure_speed(self.threads)
        self.devices = self._find_devices()
        self.speed_at = time.monotonic()
        from workers import idle

        self._idle = idle
        self.policy = idle.parse_policy(settings.policy)
        self.policy_state = self.policy.initial(time.time())
        self._observe = observe

    # -- lifecycle -------------------------------------------------------------------------
    def run(self) -> None:
        """Serve until SIGTERM/SIGINT (or :meth:`stop`)."""
        b = self.bus
        b.serve(P.worker_rpc(self.s.worker_id), self._rpc)
        # the Executor's probe of an unavailable machine: a key of its own, so that the access list
        # can let the Executor ask for a status without letting it assign or control work
        b.serve(P.worker_probe(self.s.worker_id), self._probe)
        b.announce(P.alive_worker(self.s.worker_id))
        log.info("worker %s ready at %s: %d slot%s x %d torch thread%s, speed %.1f M weight adjustments/s (%s), "
                 "policy %s, cache %s", self.s.worker_id, ", ".join(self.s.connect), self.s.slots,
                 "s" if self.s.slots != 1 else "", self.threads, "s" if self.threads != 1 else "", self.speed / 1e6,
                 "declared" if self.s.speed is not None else "measured", self.s.policy, self.s.cache_dir)
        if list(self.devices) != ["cpu"]:
            log.info("devices offered: %s", ", ".join(f"{d.name} ({d.slots} slot{'s' if d.slots != 1 else ''}, "
                                                      f"{d.speed / 1e6:.1f} M/s)" for d in self.devices.values()))
        self._keep_warm()
        self._publish_status()
        next_status = next_policy = time.monotonic()
        while not self.stopping.wait(0.2):
            t = time.monotonic()
            if t >= next_policy:
                self._apply_policy()
                next_policy = t + self.s.policy_every
            if t >= next_status:
                self._publish_status()
                next_status = t + self.s.status_every
            if self._spare_wanted():
                self._keep_warm()
            if not self.s.threads and t - self.threads_at > self.s.threads_every:
                self._rethink_threads()
                self.threads_at = time.monotonic()
            if (not self.jobs and self.s.speed is None and t - self.speed_at > self.s.speed_every):
                self.speed, self.speed_at = measure_speed(self.threads), t
                for d in self.devices.values():
                    if not d.declared:
                        d.speed = self.speed if d.torch == "cpu" else measure_speed(self.threads, d.torch)
        self._shutdown()

    def stop(self) -> None:
        self.stopping.set()

    def _find_devices(self) -> dict[str, Device]:
        """The devices offered: the CPU (``slots``, this worker's speed), each GPU (one slot,
        measured), the fakes (one slot each, declared)."""
        names = list(self.s.devices)
        if not names:
            names = ["cpu"]
            try:
                import torch

                names += [f"cuda:{i}" for i in range(torch.cuda.device_count())]
            except (ImportError, RuntimeError):
                pass
        out: dict[str, Device] = {}
        for name in names:
            if name == "cpu":
                out[name] = Device(name, "cpu", self.s.slots, self.speed, declared=self.s.speed is not None)
                continue
            import torch

            try:
                dev = torch.device(name)
                memory = torch.cuda.get_device_properties(dev).total_memory if dev.type == "cuda" else None
                speed = self.s.speed if self.s.speed is not None else measure_speed(self.threads, name)
            except (RuntimeError, AssertionError, ValueError) as e:
                raise ValueError(f"--device {name}: cannot train on it ({e})") from None
            out[name] = Device(name, name, 1, speed, memory, declared=self.s.speed is not None)
        for name, speed in self.s.fake_devices:
            out[name] = Device(name, "cpu", 1, speed, declared=True)
        return out

    # -- threads ---------------------------------------------------------------------------
    def _own_pids(self) -> list[int]:
        with self.lock:
            pids = [j.proc.pid for j in self.jobs.values()]
            if self._warm is not None:
                pids.append(self._warm.pid)
        return pids

    def _free_threads(self) -> int:
        from workers.probes import free_cores

        return choose_threads(free_cores(self._own_pids()), os.cpu_count() or 1, self.s.slots)

    def _rethink_threads(self) -> None:
        """Follow the machine's load: fewer threads per Trainer when other work took cores, more
        when it left. The waiting Trainer is replaced (it was started with the old count); the
        speed is measured again when no job runs (the Executor divides work by it)."""
        new = self._free_threads()
        if new == self.threads:
            return
        log.info("torch threads per Trainer: %d -> %d (the cores other processes leave free, over %d slot%s)",
                 self.threads, new, self.s.slots, "s" if self.s.slots != 1 else "")
        self.threads = new
        with self.lock:
            warm, self._warm = self._warm, None
        if warm is not None:
            self._idle_trainers.pop(warm.pid, None)  # it will take no job
            if warm.poll() is None:
                _kill(warm)
        self.speed_at = -math.inf  # measured again once idle

    def _shutdown(self) -> None:
        with self.lock:
            jobs = list(self.jobs.values())
            warm, self._warm = self._warm, None
        if warm is not None:
            _retire(warm)
        for j in jobs:
            self._control(j, P.Control(job_id=j.assign.job_id, action="release", reason="worker stopping"))
            _close_stdin(j.proc)  # no job follows: the Trainer exits once it has handed this one back
        deadline = time.monotonic() + self.s.release_timeout
        for j in jobs:
            try:
                j.proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                _kill(j.proc)
        self.bus.close()

    # -- requests from the coordinator -----------------------------------------------------
    def _rpc(self, req: Request) -> bytes:
        msg = P.parse(P.WorkerRequest, req.payload)
        if isinstance(msg, P.Assign):
            return self._assign(msg).model_dump_json().encode()
        if isinstance(msg, P.Control):
            with self.lock:
                job = self.jobs.get(msg.job_id)
            if job is None:
                return P.ControlReply(ok=False, reason=f"no job {msg.job_id} here").model_dump_json().encode()
            self._control(job, msg)
            return P.ControlReply(ok=True).model_dump_json().encode()
        return self._status().model_dump_json().encode()

    def _probe(self, req: Request) -> bytes:
        P.parse(P.WorkerStatusRequest, req.payload)  # nothing else is answered here
        return self._status().model_dump_json().encode()

    def _assign(self, a: P.Assign) -> P.AssignReply:
        with self.lock:
            if a.job_id in self.jobs:
                return P.AssignReply(accepted=True, reason="already running")
            device = self.devices.get(a.device)
            if device is None:
                return P.AssignReply(accepted=False, reason=f"no device {a.device} here: {', '.join(self.devices)}")
            if self._slots_busy(a.device) >= device.slots:
                return P.AssignReply(accepted=False, reason=f"all {device.slots} {a.device} slots busy", busy=True)
            self._apply_policy()  # double-check availability just before starting
            if not self.policy_state.may_start:
                return P.AssignReply(accepted=False, reason=f"unavailable: {self.policy_state.reason}")
            proc = self._take_warm()
            line = a.model_copy(update={"device": device.torch}).model_dump_json() + "\n"  # what it trains on
            try:
                assert proc.stdin is not None
                proc.stdin.write(line)
                proc.stdin.flush()
            except (BrokenPipeError, OSError):  # the waiting Trainer died: start a fresh one
                proc = self._spawn_trainer()
                assert proc.stdin is not None
                proc.stdin.write(line)
                proc.stdin.flush()
            threads, taken = self._idle_trainers.pop(proc.pid, (self.threads, 0))
            nth = taken + 1
            job = _Job(a, proc, time.time(), threads=threads, nth=nth, device=a.device)
            self.jobs[a.job_id] = job
        cached = data_cache_path(self.s.cache_dir, a.data.hash).exists()
        log.info("job %s of run %s started: %d net%s%s, data set %s %s", a.job_id, a.run_id, len(a.nets),
                 "s" if len(a.nets) != 1 else "", ", resuming from a checkpoint" if a.resume is not None else "",
                 a.data.hash[:12], "cached" if cached else "to fetch")
        self._fetch_ahead(a.prefetch)
        threading.Thread(target=self._supervise, args=(job,), daemon=True, name=f"job {a.job_id}").start()
        if a.queued and nth >= self.s.trainer_jobs:
            # more work waits and this Trainer retires after this job: have a fresh one ready by then
            threading.Thread(target=self._keep_warm, args=(True,), daemon=True).start()
        self._publish_status()
        return P.AssignReply(accepted=True)

    def _fetch_ahead(self, hashes: list[str]) -> None:
        """Fetch into the cache, on a thread of its own and one at a time, the data sets named
        that the cache lacks: the jobs next in the queue want them, and one may come here next.
        A failure costs nothing (the Trainer fetches what it needs when its job comes)."""
        if not self.s.prefetch:
            return
        with self.lock:
            todo = [h for h in hashes if _HASH.fullmatch(h) and h not in self._fetching
                    and not data_cache_path(self.s.cache_dir, h).exists()]
            self._fetching.update(todo)
        if todo:
            threading.Thread(target=self._fetch_all, args=(todo,), daemon=True, name="prefetch").start()

    def _fetch_all(self, hashes: list[str]) -> None:
        for h in hashes:
            start = time.monotonic()
            try:
                blob = fetch_blob(self.bus, P.coord_data(h), None, data_cache_path(self.s.cache_dir, h), timeout=30)
                log.info("data set %s fetched ahead: %.1f MB in %.2f s", h[:12], len(blob) / 1e6,
                         time.monotonic() - start)
            except (BusError, OSError, ValueError) as e:
                log.info("data set %s not fetched ahead: %s", h[:12], e)
            finally:
                with self.lock:
                    self._fetching.discard(h)

    def _spawn_trainer(self) -> subprocess.Popen[str]:
        proc = subprocess.Popen(
            [sys.executable, "-m", "workers.trainer", *sum((["--connect", c] for c in self.s.connect), []),
             "--worker", self.s.worker_id, "--cache", str(self.s.cache_dir), "--threads", str(self.threads),
             "--lease-ms", str(self.s.lease_ms), "--parent", str(os.getpid()), "--max-jobs", str(self.s.trainer_jobs)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, start_new_session=True,
            # credentials go through the environment, not argv (which every user can read in ps)
            env={**os.environ, "ANGEL_BUS_EXTRA": json.dumps(self.s.bus_extra)},
        )
        self._idle_trainers[proc.pid] = (self.threads, 0)
        return proc

    def _take_warm(self) -> subprocess.Popen[str]:
        """The Trainer waiting with its imports done and its session open, or a new one. One that
        has just handed in its result is waited for (briefly): the next job often arrives first."""
        with self.lock:
            deadline = time.monotonic() + RETURN_WAIT
            while ((self._warm is None or self._warm.poll() is not None)
                   and any(j.done for j in self.jobs.values()) and time.monotonic() < deadline):
                self._back.wait(max(0.0, deadline - time.monotonic()))
            warm, self._warm = self._warm, None
        if warm is not None and warm.poll() is None:
            return warm
        if warm is not None:
            self._idle_trainers.pop(warm.pid, None)  # it died waiting
        return self._spawn_trainer()

    def _spare_wanted(self) -> bool:
        """Whether a Trainer should be waiting now: while a slot is free and no Trainer that has
        just handed in its result is about to come back as the waiting one.

        Starting one costs about 1.2 CPU-seconds (Python, torch, a Zenoh session). Started while
        every slot trains, it takes them from the running jobs: a 12-net Figure 4 bundle took
        0.8 s longer on 2 cores. A busy worker needs none: the Trainer finishing a job comes back
        as the waiting one, unless it retires then (see ``_assign``, where ``Assign.queued`` says
        more work follows).
        """
        with self.lock:
            return (self._slots_busy() < sum(d.slots for d in self.devices.values())
                    and not any(j.done for j in self.jobs.values()))

    def _slots_busy(self, device: str | None = None) -> int:
        """Slots (of ``device``, or all) held by Trainers that have not handed in their result
        (call with the lock held)."""
        return sum(1 for j in self.jobs.values() if not j.done and device in (None, j.device))

    def _keep_warm(self, even_if_busy: bool = False) -> None:
        """Have one Trainer waiting for the next job (started in the background)."""
        with self.lock:
            if self._warm is not None and self._warm.poll() is None or self.stopping.is_set():
                return
            if not even_if_busy and not self._spare_wanted():
                return  # a Trainer came back meanwhile
            self._warm = self._spawn_trainer()

    def _control(self, job: _Job, c: P.Control) -> None:
        if c.action == "kill":
            _kill(job.proc)
            return
        if c.action == "release":
            job.released = True
            job.suspended = False
        try:
            assert job.proc.stdin is not None
            job.proc.stdin.write(c.model_dump_json() + "\n")
            job.proc.stdin.flush()
        except (BrokenPipeError, ValueError, OSError):
            pass  # the Trainer is gone; supervision reports it

    def _supervise(self, job: _Job) -> None:
        assert job.proc.stdout is not None
        while line := job.proc.stdout.readline():  # the same pipe carries the next job's lines: read no further
            try:
                msg = json.loads(line)
                if msg.get("done"):
                    job.done = True  # its result is stored: the slot is free while it exits or returns
                elif msg.get("ready"):
                    if job.done:
                        self._returned(job)
                        return
                else:
                    job.epoch = int(msg["epoch"])
            except (ValueError, KeyError, TypeError, AttributeError):
                continue
        code = job.proc.wait()
        with self.lock:
            self.jobs.pop(job.assign.job_id, None)
            self._back.notify_all()
        if code == 0:
            log.info("job %s %s at epoch %d", job.assign.job_id, "released" if job.released else "done", job.epoch)
        else:
            how = f"signal {-code}" if code < 0 else f"code {code}"
            reason = f"Trainer exited with {how} after epoch {job.epoch}"
            log.warning("job %s failed: %s", job.assign.job_id, reason)
            failed = P.JobFailed(run_id=job.assign.run_id, job_id=job.assign.job_id, worker_id=self.s.worker_id,
                                 reason=reason, last_epoch=job.epoch, exit_code=code)
            self._report(failed)
        self._publish_status()

    def _returned(self, job: _Job) -> None:
        """The job's Trainer handed in its work and waits for more: keep it as the waiting
        Trainer, unless one is waiting already, its thread count is stale, or we are stopping."""
        proc = job.proc
        with self.lock:
            self.jobs.pop(job.assign.job_id, None)
            keep = (not self.stopping.is_set() and job.threads == self.threads
                    and (self._warm is None or self._warm.poll() is not None))
            if keep:
                self._warm = proc
                self._idle_trainers[proc.pid] = (job.threads, job.nth)
            self._back.notify_all()
        log.info("job %s %s at epoch %d; its Trainer %s", job.assign.job_id, "released" if job.released else "done",
                 job.epoch, "waits for the next job" if keep else "exits")
        if not keep:
            threading.Thread(target=_retire, args=(proc,), daemon=True).start()
        self._publish_status()

    def _report(self, msg: P.JobFailed) -> None:
        for delay in (0.2, 0.5, 1, 2, 5, 5, 5, 10, 10, 10):
            try:
                self.bus.ask(P.coord_report(self.s.worker_id), b"", attachment=msg.model_dump_json().encode(), timeout=10)
                return
            except BusError:
                if self.stopping.wait(delay):
                    return
        log.error("could not report %s", msg.reason)

    # -- availability ----------------------------------------------------------------------
    def _apply_policy(self) -> None:
        paused = (self.state_dir / "paused").exists()
        with self.lock:
            pids = [j.proc.pid for j in self.jobs.values()]
        if self._observe is not None:
            obs = self._observe(pids, paused)
        else:
            from workers.probes import read_observation

            obs = read_observation(pids, paused)
        before = self.policy_state.action
        self.policy_state = self.policy.decide(obs, self.policy_state)  # type: ignore[arg-type]
        action = self.policy_state.action
        if action != before:
            log.info("policy %s: %s%s", self.s.policy, _SAY[action.value],
                     f" ({self.policy_state.reason})" if self.policy_state.reason else "")
        Action = self._idle.Action
        with self.lock:
            for job in self.jobs.values():
                if action == Action.SUSPEND and not job.suspended and not job.released:
                    self._control(job, P.Control(job_id=job.assign.job_id, action="suspend",
                                                 reason=self.policy_state.reason))
                    job.suspended = True
                elif action == Action.RUN and job.suspended:
                    self._control(job, P.Control(job_id=job.assign.job_id, action="resume"))
                    job.suspended = False
                elif action == Action.RELEASE and not job.released:
                    self._control(job, P.Control(job_id=job.assign.job_id, action="release",
                                                 reason=self.policy_state.reason))
        if action != before:
            self._publish_status()

    def _status(self) -> P.WorkerStatus:
        with self.lock:
            jobs = [P.JobInfo(job_id=j.assign.job_id, run_id=j.assign.run_id, pid=j.proc.pid, epoch=j.epoch,
                              nets=len(j.assign.nets), suspended=j.suspended, started=j.started, threads=j.threads,
                              device=j.device)
                    for j in self.jobs.values()]
        data_dir = self.s.cache_dir / "data"
        # data sets are cached by content hash: anything else in the folder is not ours to list
        cached = sorted(p.stem for p in data_dir.glob("*.npz") if _HASH.fullmatch(p.stem)) if data_dir.exists() else []
        st = self.policy_state
        return P.WorkerStatus(worker_id=self.s.worker_id, host=socket.gethostname(), pid=os.getpid(),
                              slots=self.s.slots, threads=self.threads, speed=self.speed, available=bool(st.may_start),
                              action=st.action.value, reason=st.reason, jobs=jobs, cached_data=cached[:1000],
                              devices=[] if list(self.devices) == ["cpu"] else  # a CPU alone: as before
                              [P.DeviceSlot(device=d.name, speed=d.speed, slots=d.slots, memory=d.memory)
                               for d in self.devices.values()])

    def _publish_status(self) -> None:
        try:
            self.bus.put(P.worker_status(self.s.worker_id), self._status().model_dump_json().encode())
        except BusError as e:
            log.warning("status not published: %s", e)


def _signal(proc: subprocess.Popen[str], sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        pass


def _close_stdin(proc: subprocess.Popen[str]) -> None:
    try:
        assert proc.stdin is not None
        proc.stdin.close()
    except (OSError, ValueError):
        pass


def _retire(proc: subprocess.Popen[str], patience: float = 5.0) -> None:
    """End a waiting Trainer: EOF on its stdin (it leaves its session cleanly), else SIGKILL."""
    _close_stdin(proc)
    try:
        proc.wait(patience)
    except subprocess.TimeoutExpired:
        _kill(proc)


def _kill(proc: subprocess.Popen[str]) -> None:
    _signal(proc, signal.SIGKILL)
    try:
        proc.wait(5)
    except subprocess.TimeoutExpired:
        pass


def main(settings: WorkerSettings) -> None:
    """Run a worker daemon in this process until SIGTERM/SIGINT."""
    daemon = WorkerDaemon(settings)
    signal.signal(signal.SIGTERM, lambda *_: daemon.stop())
    signal.signal(signal.SIGINT, lambda *_: daemon.stop())
    daemon.run()

