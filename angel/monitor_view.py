"""What ``angel status`` shows of the Monitor process: its module row, the workers' rows, and how
long messages waited in its queue.

The Monitor's loop copies what a reply needs (:meth:`~angel.monitor.MonitorState.status`, the
workers' latest statuses, which are replaced and never changed) and the reply is made from those
copies on the asking thread: a status request costs the loop a copy, not a serialisation.
"""

from __future__ import annotations

import collections
import time

import pydantic_core

from angel import monitor as M
from angel import protocol as P
from angel.module_server import ServingModule

__all__ = ["LAG_WINDOW", "QueueWaits", "TIMED", "monitor_row", "status_json", "worker_rows"]

Row = dict[str, object]

LAG_WINDOW = 10.0  # seconds of queue waits ModuleRow.waited_ms summarises
TIMED = ("fitness", "report", "rpc")  # the kinds of message whose wait in the queue is measured (rpc: CLI requests)


class QueueWaits:
    """How long messages of each timed kind waited in the loop's queue, over the last LAG_WINDOW s."""

    def __init__(self) -> None:
        self.seen: dict[str, collections.deque[tuple[float, float]]] = {k: collections.deque() for k in TIMED}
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


def monitor_row(mon: M.MonitorState, *, host: str, pid: int, started: float, beat: float, messages: int,
                waits: QueueWaits, others: tuple[ServingModule, ...], now: float) -> P.ModuleRow:
    """The Monitor's own row: its heartbeat is the time since its loop last handled an event
    (``beat``); ``others`` are the modules it hears from, named in ``doing`` while none serves."""
    jobs = [j for b in mon.runs.values() for j in b.jobs.values() if j.state != "done"]
    live = sum(b.live() for b in mon.runs.values())
    missing = [m.name for m in others if m.status is None]
    return P.ModuleRow(name="monitor", host=host, pid=pid, uptime=now - started, heartbeat_age=max(0.0, now - beat),
                       queues={"runs": len(mon.runs), "paused": len(mon.paused), "nets_live": live,
                               "jobs_waiting": sum(1 for j in jobs if j.state == "waiting"),
                               "jobs_given": sum(1 for j in jobs if j.state == "given"),
                               "preparing": mon.preparing_jobs(), "messages": messages},
                       doing=f"{live} nets queued or running in {len(mon.runs)} runs"
                             + "".join(f"; no {n} heard from" for n in missing),
                       waited_ms=waits.summary(time.monotonic()))


def status_json(reply: P.StatusReply, workers: list[Row], nets: list[M.NetValues]) -> bytes:
    """``reply`` (made without worker and net rows) as JSON, with ``workers`` (:func:`worker_rows`)
    and ``nets`` as its rows.

    The rows go straight to JSON, without a validated model each: for 50,000 nets that cost the
    Monitor ~0.4 s of its interpreter lock per request, this ~0.1 s; for 500 workers, models made
    on a busy Monitor's RPC thread took up to half a second to get the lock often enough. What a
    client reads is the same reply (``protocol.StatusReply`` parses it; a test checks the two ways
    agree)."""
    head = reply.model_dump_json(exclude={"workers", "nets"})
    rows = (pydantic_core.to_json(workers, inf_nan_mode="null"),  # as pydantic writes them
            pydantic_core.to_json([dict(zip(M.NET_ROW_FIELDS, v)) for v in nets], inf_nan_mode="null"))
    return b"".join((head[:-1].encode(), b',"workers":', rows[0], b',"nets":', rows[1], b"}"))


def worker_rows(statuses: list[P.WorkerStatus], heard: dict[str, float]) -> list[Row]:
    """The status table's workers (``protocol.WorkerRow``'s fields), each seen when its last
    status arrived (our clock, not its)."""
    return [{"worker_id": w.worker_id, "host": w.host, "speed": w.speed, "available": w.available, "action": w.action,
             "reason": w.reason, "slots": w.slots, "jobs": [j.job_id for j in w.jobs],
             "seen": heard.get(w.worker_id, w.sent), "threads": w.threads,
             "job_threads": {j.job_id: j.threads for j in w.jobs if j.threads},
             "devices": [d.model_dump() for d in w.devices],
             "job_devices": {j.job_id: j.device for j in w.jobs if j.device != "cpu"}}
            for w in statuses]
