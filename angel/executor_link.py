"""The Monitor's side of its conversation with the Executor process (``angel/executor/*``).

The Monitor owns the job table; the Executor keeps the machine queue and places bundles. This
link turns the Monitor's executor commands into ``ExecutorOrders`` messages and knows which
Executor serves. Rules that make the two agree:

* orders are gathered and sent once a tick, in order, keeping only each job's latest progress
  (every fitness message makes one: a fleet's worth would be a message each); new work goes as
  soon as the Monitor has no more events waiting (:meth:`ExecutorLink.flush_new_work`), so a
  submission is not held back for a tick, and a burst of events still makes one message;
* an Executor that begins to serve is sent the Monitor's whole table (``resync``): the jobs given
  to workers as ``adopt``, the jobs waiting for a worker as ``enqueue``; it replaces what it had,
  and the orders gathered before it are dropped (the table supersedes them);
* only the serving Executor's decisions are heeded (see :attr:`serving`).
"""

from __future__ import annotations

import logging

from angel import monitor as M
from angel import protocol as P
from angel.bus import Bus
from angel.exceptions import BusError
from angel.module_server import ServingModule

__all__ = ["ExecutorLink", "ORDERS_PER_MESSAGE", "order_to_wire"]

log = logging.getLogger("angel.coordinator")

ORDERS_PER_MESSAGE = 5000  # ~150 bytes each: well under protocol.MAX_MESSAGE_BYTES


def order_to_wire(c: M.ExecutorOrder) -> P.Order:
    """The Monitor's command to the Executor as its wire message."""
    if isinstance(c, M.Enqueue):
        return P.Order(op="enqueue", job=c.job, work=c.work, front=c.front, data=c.data)
    if isinstance(c, M.Unplace):
        return P.Order(op="unplace", job=c.job)
    if isinstance(c, M.Started):
        return P.Order(op="started", job=c.job, worker=c.worker_id)
    if isinstance(c, M.Progress):
        return P.Order(op="progress", job=c.job, work=c.work)
    if isinstance(c, M.Refusal):
        return P.Order(op="refused", job=c.job, worker=c.worker_id, busy=c.busy)
    return P.Order(op="adopt", job=c.job, worker=c.worker_id, work=c.work)


class ExecutorLink:
    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.module = ServingModule("executor", log, "nothing is placed")
        self.orders: list[M.ExecutorOrder] = []  # gathered since the last flush
        self.new_work = False  # an enqueue is among the orders gathered

    @property
    def serving(self) -> str | None:
        return self.module.serving

    def queued_jobs(self) -> int:
        """Jobs in the Executor's queue, as its last heartbeat said."""
        st = self.module.status
        return st.row.queues.get("queued", 0) if st is not None else 0

    def order(self, c: M.ExecutorOrder) -> None:
        self.orders.append(c)  # made into messages at the next flush
        self.new_work |= isinstance(c, M.Enqueue)

    def flush_new_work(self, idle: bool) -> None:
        """Flush now if work waits to be placed and the Monitor has nothing more to handle
        (``idle``); a Monitor never idle flushes at its tick, as it does the rest."""
        if self.new_work and idle:
            self.flush()

    def flush(self) -> None:
        """Send the orders gathered since the last flush, in order, with only the latest progress
        of each job."""
        self.new_work = False
        if not self.orders:
            return
        latest = {o.job: i for i, o in enumerate(self.orders) if isinstance(o, M.Progress)}
        orders = [order_to_wire(o) for i, o in enumerate(self.orders)
                  if not isinstance(o, M.Progress) or latest[o.job] == i]
        self.orders = []
        for i in range(0, len(orders), ORDERS_PER_MESSAGE):
            self._send(P.ExecutorOrders(orders=orders[i:i + ORDERS_PER_MESSAGE]))

    def resync(self, monitor: M.MonitorState) -> None:
        """The Monitor's whole job table to the Executor serving now (it replaces what it had)."""
        orders = []
        for book in monitor.runs.values():
            for job in book.jobs.values():
                work = monitor.work_left(book, job)
                if job.state == "given" and job.worker is not None:
                    orders.append(P.Order(op="adopt", job=job.key, worker=job.worker, work=work))
                elif job.state == "waiting" and not job.preparing and job.nets:
                    orders.append(P.Order(op="enqueue", job=job.key, work=work, data=job.data_hash))
        self.orders.clear()  # superseded by the table itself
        self.new_work = False
        for i in range(0, max(1, len(orders)), ORDERS_PER_MESSAGE):  # the first replaces, the rest add
            self._send(P.ExecutorOrders(orders=orders[i:i + ORDERS_PER_MESSAGE], resync=i == 0))

    def _send(self, msg: P.ExecutorOrders) -> None:
        try:
            self.bus.put(P.K_EXECUTOR_ORDERS, msg.model_dump_json().encode())
        except BusError as e:
            log.warning("orders to the executor not sent: %s", e)
