"""The Executor (thesis B.2.1.2): a queue of jobs to start and the machines, fastest first.

Pure state: :class:`ExecutorState` takes what the coordinator observed (worker status reports,
workers and Trainers appearing and vanishing, jobs queued, started, refused, finished) and returns
the commands to carry out. It owns every placement decision:

* a *machine* is one device of a worker (its CPU, each GPU) with its own measured speed and
  slots: a worker with a GPU is two machines, placed and moved between like any others;
* start each queued job on the **fastest available** machine with a free slot, the biggest of
  the jobs placed in a tick on the fastest of the free machines; the worker double-checks its
  owner's availability just before starting and may refuse;
* machines that are unavailable are rechecked at **randomised intervals** (no thundering herd);
* when a machine faster than one running a job frees up, ask the slow one to **checkpoint and
  release** the job when the expected gain beats the cost of moving — the job then starts from
  its checkpoint on the faster machine, which is reserved for it meanwhile;
* a job whose machine vanished or released it goes back to the queue (its resume point is the
  Monitor's business);
* each start names the data sets the jobs at the front of the queue will train on
  (``StartJob.prefetch``): a worker fetches those it lacks while this job trains, so the next
  job on another data set does not wait for its data.

Time is passed in (``now``), never read, so every decision is reproducible in tests.
"""

from __future__ import annotations

import random
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

__all__ = ["DEFAULT_DEVICE", "PREFETCH", "machine_key", "Machine", "Placement", "StartJob", "ReleaseJob", "ProbeWorker",
           "Command", "ExecutorState"]

JobState = Literal["queued", "starting", "running", "releasing"]

DEFAULT_DEVICE = "cpu"  # a worker that names no devices offers this one
PREFETCH = 2  # data sets named in a start for its worker to fetch ahead, at most
PREFETCH_SCAN = 20  # queued jobs looked at for them (the front of the queue: what starts next)


def machine_key(worker_id: str, device: str = DEFAULT_DEVICE) -> str:
    """A machine's name: the worker's id for its CPU, ``worker@device`` for another device (worker
    ids have no ``@``)."""
    return worker_id if device == DEFAULT_DEVICE else f"{worker_id}@{device}"


@dataclass
class Machine:
    worker_id: str
    speed: float  # measured weight adjustments per second
    slots: int
    available: bool  # may start new work (the owner's policy)
    jobs: set[str] = field(default_factory=set)
    seen: float = 0.0
    next_probe: float | None = None  # when to recheck an unavailable machine
    reserved_for: str | None = None  # a job moving here
    hold_until: float = 0.0  # said its slots were full: no new start before then
    device: str = DEFAULT_DEVICE  # which of the worker's devices this is

    @property
    def free(self) -> int:
        return self.slots - len(self.jobs)

    @property
    def key(self) -> str:
        return machine_key(self.worker_id, self.device)


@dataclass
class Placement:
    job_id: str
    state: JobState
    worker_id: str | None  # the machine's key (see machine_key): the worker, and which of its devices
    since: float
    work_left: float  # weight adjustments still to do (an estimate: nets x connections x epochs left)
    prefer: str | None = None  # a faster machine reserved for this job's next start
    refused_by: set[str] = field(default_factory=set)  # workers (not devices) that turned it down
    no_move_before: float = 0.0  # after a move is called off, leave the job alone for a while
    data: str | None = None  # the content hash of the data set it trains on, where told


@dataclass(frozen=True)
class StartJob:
    job_id: str
    worker_id: str
    device: str = DEFAULT_DEVICE
    prefetch: tuple[str, ...] = ()  # data sets the jobs next in the queue want, other than this one's


@dataclass(frozen=True)
class ReleaseJob:
    job_id: str
    worker_id: str
    reason: str


@dataclass(frozen=True)
class ProbeWorker:
    worker_id: str


Command = StartJob | ReleaseJob | ProbeWorker


@dataclass
class ExecutorState:
    """Machines and job placements. ``move_cost`` is the seconds a move costs (checkpoint upload,
    data fetch, Trainer start); ``min_speedup`` the speed ratio below which moving is not worth it."""

    move_cost: float = 10.0
    min_speedup: float = 1.25
    probe_interval: tuple[float, float] = (5.0, 15.0)
    start_timeout: float = 60.0  # a start not confirmed by then is retried elsewhere
    release_timeout: float = 120.0  # a move whose release never came is called off
    busy_hold: float = 1.0  # a machine that said "all slots busy" gets no new start this long
    seed: int = 0
    machines: dict[str, Machine] = field(default_factory=dict)
    jobs: dict[str, Placement] = field(default_factory=dict)
    queue: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)
        self._queued: set[str] = set(self.queue)  # membership of ``queue``, in O(1)

    # -- observations ----------------------------------------------------------------------
    def worker_status(self, worker_id: str, speed: float, slots: int, available: bool, now: float,
                      devices: Sequence[tuple[str, float, int]] = ()) -> None:
        """A worker's report: its devices as (name, speed, slots), or none (one CPU of ``speed``
        and ``slots``). A device it no longer offers takes no new work; it is forgotten once idle."""
        offered = list(devices) or [(DEFAULT_DEVICE, speed, slots)]
        probe = None if available else now + self._rng.uniform(*self.probe_interval)
        keys = set()
        for device, dev_speed, dev_slots in offered:
            key = machine_key(worker_id, device)
            keys.add(key)
            m = self.machines.get(key)
            if m is None:
                m = self.machines[key] = Machine(worker_id, dev_speed, dev_slots, available, seen=now, device=device)
            m.speed, m.slots, m.available, m.seen, m.next_probe = dev_speed, dev_slots, available, now, probe
        for m in self._of(worker_id):
            if m.key not in keys:
                m.available, m.next_probe = False, None
                if not m.jobs:
                    self._forget(m.key)

    def _of(self, worker_id: str) -> list[Machine]:
        return [m for m in self.machines.values() if m.worker_id == worker_id]

    def _forget(self, key: str) -> list[str]:
        m = self.machines.pop(key, None)
        if m is None:
            return []
        lost = sorted(m.jobs)
        for j in lost:
            p = self.jobs.get(j)
            if p is not None and p.worker_id == key:
                p.worker_id, p.state = None, "queued"
        for p in self.jobs.values():
            if p.prefer == key:
                p.prefer = None
        return lost

    def worker_gone(self, worker_id: str) -> list[str]:
        """A worker vanished: forget its machines. Returns their jobs (the caller requeues them)."""
        return sorted(j for m in self._of(worker_id) for j in self._forget(m.key))

    def _on(self, p: Placement, worker_id: str) -> Machine | None:
        """The machine ``p`` is placed on if it is one of ``worker_id``'s (else None)."""
        m = self.machines.get(p.worker_id or "")
        return m if m is not None and m.worker_id == worker_id else None

    def enqueue(self, job_id: str, work_left: float, now: float, front: bool = False, data: str | None = None) -> None:
        """``data``: the content hash of the job's data set (for the prefetch hints of starts)."""
        p = self.jobs.get(job_id)
        if p is None:
            p = self.jobs[job_id] = Placement(job_id, "queued", None, now, work_left)
        else:
            if p.worker_id is not None:
                self._detach(p)
            p.state, p.since, p.work_left = "queued", now, work_left
        if data is not None:
            p.data = data
        if job_id in self._queued:
            self.queue.remove(job_id)
        self.queue.insert(0, job_id) if front else self.queue.append(job_id)
        self._queued.add(job_id)

    def adopt(self, job_id: str, worker_id: str, work_left: float, now: float, device: str = DEFAULT_DEVICE) -> None:
        """A job found running (a restarted coordinator adopting a live Trainer)."""
        key = machine_key(worker_id, device)
        if key not in self.machines:  # until its first status report says otherwise
            self.machines[key] = Machine(worker_id, 1.0, 1, True, seen=now, device=device)
        p = self.jobs[job_id] = Placement(job_id, "running", key, now, work_left)
        self.machines[key].jobs.add(p.job_id)

    def started(self, job_id: str, worker_id: str, now: float) -> None:
        p = self.jobs.get(job_id)
        if p is not None and p.state == "starting" and self._on(p, worker_id) is not None:
            p.state, p.since = "running", now

    def refused(self, job_id: str, worker_id: str, now: float, busy: bool = False) -> None:
        """The worker turned the job down: queue it again at the front. ``busy``: its slots were
        full (a result just acknowledged frees its slot a moment later on the worker): leave the
        machine alone for ``busy_hold`` seconds; otherwise (its owner is back) it is unavailable
        until its next status or probe."""
        p = self.jobs.get(job_id)
        if p is None:
            return
        m = self._on(p, worker_id)
        if m is None:
            if p.worker_id is None and job_id not in self._queued:
                # its worker vanished first (worker_gone forgot the placement and left the requeue to
                # the Monitor, which counts a refused job as waiting): queue it, or nothing ever places it
                self.enqueue(job_id, p.work_left, now, front=True)
            return  # else a stale refusal: the job is queued or placed elsewhere already
        if busy:
            m.hold_until = now + self.busy_hold
        else:
            p.refused_by.add(worker_id)
            probe = now + self._rng.uniform(*self.probe_interval)
            for other in self._of(worker_id):  # its owner is back: every device of it
                other.available, other.next_probe = False, probe
        self.enqueue(job_id, p.work_left, now, front=True)

    def progress(self, job_id: str, work_left: float) -> None:
        p = self.jobs.get(job_id)
        if p is not None:
            p.work_left = work_left

    def finished(self, job_id: str) -> None:
        """The job is done (or released and about to be requeued by the caller)."""
        p = self.jobs.pop(job_id, None)
        if p is not None and p.worker_id is not None:
            self._detach(p)
        if job_id in self._queued:
            self.queue.remove(job_id)
            self._queued.discard(job_id)
        if p is not None and p.prefer is not None:
            m = self.machines.get(p.prefer)
            if m is not None and m.reserved_for == job_id:
                m.reserved_for = None

    def _detach(self, p: Placement) -> None:
        m = self.machines.get(p.worker_id or "")
        if m is not None:
            m.jobs.discard(p.job_id)
        p.worker_id = None

    # -- decisions -------------------------------------------------------------------------
    def ranked(self) -> list[Machine]:
        """Machines fastest first (ties by name, for determinism)."""
        return sorted(self.machines.values(), key=lambda m: (-m.speed, m.key))

    def tick(self, now: float) -> list[Command]:
        cmds: list[Command] = []
        ranked = self.ranked()
        probed: dict[str, float] = {}  # worker -> its devices' next probe: one probe a worker, kept in step
        for m in ranked:
            if not m.available and m.next_probe is not None and now >= m.next_probe:
                if m.worker_id not in probed:
                    probed[m.worker_id] = now + self._rng.uniform(*self.probe_interval)
                    cmds.append(ProbeWorker(m.worker_id))
                m.next_probe = probed[m.worker_id]
        for p in list(self.jobs.values()):
            if p.state == "starting" and now - p.since > self.start_timeout and p.worker_id is not None:
                on = self.machines.get(p.worker_id)
                p.refused_by.add(on.worker_id if on is not None else p.worker_id)  # never confirmed: try elsewhere
                self.enqueue(p.job_id, p.work_left, now, front=True)
            elif p.state == "releasing" and now - p.since > self.release_timeout:
                p.state, p.since = "running", now  # the move never happened: call it off
                p.no_move_before = now + self.release_timeout
                for m in self.machines.values():
                    if m.reserved_for == p.job_id:
                        m.reserved_for = None
                p.prefer = None
        # one pass over the queue against the machines free now (fastest first), ending when none
        # is left: O(queue + machines) a tick, however long the queue
        free = [m for m in ranked if m.available and m.free > 0 and m.hold_until <= now]
        placed: set[str] = set()
        # the jobs at the front that this tick's free slots can take, biggest first, so the
        # biggest go to the fastest machines (a queue's order still says who starts first)
        room = sum(m.free for m in free)
        batch = sorted(self.queue[:room], key=lambda j: -self.jobs[j].work_left) if len(free) > 1 else self.queue
        starts: list[tuple[Placement, Machine]] = []
        for job_id in batch:
            if not free:
                break
            p = self.jobs[job_id]
            chosen = self._choose(p, free)
            if chosen is None:
                continue
            m = chosen
            placed.add(job_id)
            p.state, p.worker_id, p.since = "starting", m.key, now
            m.jobs.add(job_id)
            if m.free <= 0:
                free.remove(m)
            for r in (m, self.machines.get(p.prefer or "")):  # a reservation ends when the job starts
                if r is not None and r.reserved_for == job_id:
                    r.reserved_for = None
            p.prefer = None
            starts.append((p, m))
        if placed:
            self.queue = [j for j in self.queue if j not in placed]
            self._queued -= placed
        ahead = self._ahead()
        cmds += [StartJob(p.job_id, m.worker_id, m.device, tuple(h for h in ahead if h != p.data)[:PREFETCH])
                 for p, m in starts]
        cmds += self._moves(now)
        return cmds

    def _ahead(self) -> list[str]:
        """The data sets of the jobs at the front of the queue, first wanted first (distinct): the
        next machine to free up takes them, and any machine may be that one."""
        out: list[str] = []
        for job_id in self.queue[:PREFETCH_SCAN]:
            h = self.jobs[job_id].data
            if h is not None and h not in out:
                out.append(h)
                if len(out) > PREFETCH:  # one more than a start names: its own may be among them
                    break
        return out

    def _choose(self, p: Placement, candidates: list[Machine]) -> Machine | None:
        """The machine reserved for ``p`` if free, else the fastest free one that has not refused
        it, else the fastest free one; stops at the first fit (candidates are fastest first)."""
        if p.prefer is not None:
            m = self.machines.get(p.prefer)
            if m is not None and m in candidates and m.reserved_for in (None, p.job_id):
                return m
        fallback = None
        for m in candidates:
            if m.reserved_for is not None and m.reserved_for != p.job_id:
                continue
            if m.worker_id not in p.refused_by and m.key not in p.refused_by:
                return m
            fallback = fallback or m
        return fallback

    def _moves(self, now: float) -> list[Command]:
        """Release work from slow machines when a faster one sits idle and the gain beats the move."""
        cmds: list[Command] = []
        if self.queue:
            return cmds  # queued work takes idle machines first
        idle = [m for m in self.ranked() if m.available and m.free > 0 and m.reserved_for is None]
        for fast in idle:
            best: tuple[float, Placement, Machine] | None = None
            for p in self.jobs.values():
                if p.state != "running" or p.worker_id is None or p.prefer is not None or now < p.no_move_before:
                    continue
                slow = self.machines.get(p.worker_id)
                if slow is None or slow.speed <= 0 or fast.speed < self.min_speedup * slow.speed:
                    continue  # (a speed is positive on the wire; one never divides by zero here)
                gain = p.work_left / slow.speed - (p.work_left / fast.speed + self.move_cost)
                if gain > 0 and (best is None or gain > best[0]):
                    best = (gain, p, slow)
            if best is None:
                continue
            gain, p, slow = best
            p.state, p.prefer, p.since = "releasing", fast.key, now
            fast.reserved_for = p.job_id
            cmds.append(ReleaseJob(p.job_id, slow.worker_id,
                                   f"moving to {fast.key} ({fast.speed / slow.speed:.1f}x faster, "
                                   f"saves ~{gain:.0f} s)"))
        return cmds
