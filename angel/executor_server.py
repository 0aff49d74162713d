"""The Executor as its own process (``angel executor``): :class:`~angel.executor.ExecutorState` behind Zenoh.

It hears every worker's status and liveliness (the machine queue: speed, slots, availability),
takes the Monitor's orders on ``angel/executor/orders`` (jobs to place, jobs started, refused,
ended), ticks its state machine five times a second (and as soon as orders bring new work and
those waiting are in), and publishes what it decided on
``angel/executor/decisions``: start this job on that machine, release that one for a move, this
machine is gone (with the jobs it had). It probes unavailable machines itself. Its state is soft:
a restarted Executor rebuilds the machines from liveliness and statuses, and the jobs from the
Monitor's resync.

Several copies may run by mistake or on purpose (a stand-by): each declares
``angel/alive/module/executor/{instance}``; the lowest live instance serves, the others only
listen, and the Monitor heeds decisions from the serving one alone.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import logging
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any

from angel import protocol as P
from angel.bus import Message
from angel.exceptions import BusError
from angel.executor import ExecutorState, ProbeWorker, ReleaseJob, StartJob
from angel.module_server import ModuleServer, module_main

__all__ = ["ExecutorSettings", "ExecutorServer"]

log = logging.getLogger("angel.executor")


@dataclass(frozen=True)
class ExecutorSettings:
    connect: tuple[str, ...]
    lease_ms: int = 3000
    tick: float = 0.2
    move_cost: float = 10.0
    start_timeout: float = 60.0  # a start neither confirmed nor refused by then is placed again
    worker_silence: float = 30.0  # a worker with no status for this long is treated as gone
    heartbeat: float = 1.0
    bus_extra: Any = None  # zenoh config entries: TLS, credentials


class ExecutorServer(ModuleServer):
    name = "executor"
    log = log

    def __init__(self, settings: ExecutorSettings) -> None:
        super().__init__(settings.connect, settings.lease_ms, settings.bus_extra, settings.tick, settings.heartbeat)
        self.s = settings
        self.state = ExecutorState(move_cost=settings.move_cost, start_timeout=settings.start_timeout)
        self.heard: dict[str, float] = {}  # worker -> when its last status arrived (our clock)
        self.pool = concurrent.futures.ThreadPoolExecutor(4, thread_name_prefix="executor-io")
        self._out: list[P.Decision] = []

    def listen(self) -> None:
        b = self.bus
        b.subscribe(P.K_WORKER_STATUS, lambda m: self.inbox.put(("status", m)))
        b.subscribe(P.K_EXECUTOR_ORDERS, lambda m: self.inbox.put(("orders", m)))
        b.watch(P.K_ALIVE_WORKER, lambda k, a: self.inbox.put(("worker_alive", (k, a))))

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)

    # -- what arrives ----------------------------------------------------------------------
    def _on_status(self, m: Message) -> None:
        wid = P.key_worker(m.key, "angel/worker", "/status")
        try:
            st = P.WorkerStatus.model_validate_json(m.payload)
        except ValueError:
            return
        if st.worker_id != wid:  # only about itself (the Monitor logs the refusal)
            return
        now = time.time()
        self.heard[wid] = now
        self.state.worker_status(wid, st.speed, st.slots, st.available, now,
                                 [(d.device, d.speed, d.slots) for d in st.devices])

    def _on_worker_alive(self, data: tuple[str, bool]) -> None:
        key, alive = data
        wid = P.key_worker(key, "angel/alive/worker")
        if not alive and wid is not None:
            self._gone(wid)

    def _gone(self, wid: str) -> None:
        self.heard.pop(wid, None)
        jobs = self.state.worker_gone(wid)
        self._out.append(P.Decision(op="worker_gone", worker=wid, jobs=jobs))

    def _on_orders(self, m: Message) -> None:
        try:
            msg = P.ExecutorOrders.model_validate_json(m.payload)
        except ValueError:
            log.warning("dropped malformed orders")
            return
        if not self.serving:
            return  # a stand-by: the Monitor resyncs whoever serves next
        now = time.time()
        st = self.state
        if msg.resync:  # the Monitor's whole job table: what was placed before is its to say
            for job in list(st.jobs):
                st.finished(job)
        for o in msg.orders:
            if o.op == "enqueue":
                st.enqueue(o.job, o.work, now, front=o.front, data=o.data)
                self.tick_soon()  # new work: place it once the orders waiting now are in
            elif o.op == "unplace":
                st.finished(o.job)
            elif o.op == "started" and o.worker is not None:
                st.started(o.job, o.worker, now)
            elif o.op == "progress":
                st.progress(o.job, o.work)
            elif o.op == "refused" and o.worker is not None:
                st.refused(o.job, o.worker, now, busy=o.busy)
            elif o.op == "adopt" and o.worker is not None:
                st.adopt(o.job, o.worker, o.work, now)
                self.heard.setdefault(o.worker, now)  # a machine never heard from falls silent in time

    # -- deciding --------------------------------------------------------------------------
    def tick(self, now: float) -> None:
        for wid in [w for w, t in self.heard.items() if now - t > self.s.worker_silence]:
            self._gone(wid)
        if not self.serving:
            return
        commands = self.state.tick(now)
        for cmd in commands:
            if isinstance(cmd, StartJob):  # with the queue as it is after this tick's placements
                self._out.append(P.Decision(op="place", worker=cmd.worker_id, device=cmd.device, job=cmd.job_id,
                                            queued=len(self.state.queue), prefetch=list(cmd.prefetch)))
            elif isinstance(cmd, ReleaseJob):
                self._out.append(P.Decision(op="release", worker=cmd.worker_id, job=cmd.job_id, reason=cmd.reason))
            elif isinstance(cmd, ProbeWorker):
                self.pool.submit(self._probe, cmd.worker_id)

    def _probe(self, wid: str) -> None:
        try:
            st = P.WorkerStatus.model_validate_json(
                self.bus.ask(P.worker_probe(wid), P.WorkerStatusRequest().model_dump_json().encode(), timeout=5))
            self.inbox.put(("status", Message(P.worker_status(wid), st.model_dump_json().encode(), None)))
        except (BusError, ValueError):
            pass

    def publish(self) -> None:
        if not self._out:
            return
        out, self._out = self._out, []
        if self.serving:
            msg = P.ExecutorDecisions(executor=self.instance, decisions=out)
            try:
                self.bus.put(P.K_EXECUTOR_DECISIONS, msg.model_dump_json().encode())
            except BusError as e:
                log.warning("decisions not sent: %s", e)

    def status(self) -> tuple[dict[str, int], str]:
        st = self.state
        placements = Counter(p.state for p in st.jobs.values())
        queues = {"machines": len(st.machines), "available": sum(1 for m in st.machines.values() if m.available),
                  "queued": len(st.queue), **{k: placements[k] for k in ("starting", "running", "releasing")}}
        return queues, f"{placements['running']} jobs running on {len(st.machines)} machines, {len(st.queue)} queued"


def main(argv: list[str] | None = None) -> int:
    """``python -m angel.executor_server``: how ``angel up`` starts its Executor."""
    def options(ap: argparse.ArgumentParser) -> None:
        ap.add_argument("--start-timeout", type=float, default=60.0)
        ap.add_argument("--worker-silence", type=float, default=30.0)
        ap.add_argument("--move-cost", type=float, default=10.0)

    return module_main("angel.executor_server", argv, options, lambda args, extra: ExecutorServer(ExecutorSettings(
        connect=tuple(args.connect), lease_ms=args.lease_ms, start_timeout=args.start_timeout,
        worker_silence=args.worker_silence, move_cost=args.move_cost, bus_extra=extra)))


if __name__ == "__main__":
    raise SystemExit(main())
