"""The Monitor (thesis B.2.1.4) as a pure state machine: the table of every net and job.

:class:`MonitorState` takes events and returns commands (``handle(*events) -> list[Command]``);
it reads no clock (``now`` is passed in), sends nothing, writes no file. The server around it
(:class:`~angel.coordinator.Coordinator`) turns Zenoh messages and store results into events and
carries the commands out: log an event to a run's store, send a control or an assignment to a
worker, queue a job with the Executor, ask the NetMaker for nets, answer a request.

What it decides:

* **Who may speak for a job.** Every attempt it hands out is recorded with the worker it went to
  and the nets it held (:class:`Attempt`). A message about an attempt counts only from that
  worker (:meth:`JobEntry.voice`): about the current attempt it changes the job, about an
  earlier one it is ignored, from anyone else it is refused.
* **The concurrency cap.** While fewer than the descriptor's ``concurrency`` nets are queued or
  running it asks the NetMaker for more (:class:`~angel.netmaker.state.WantNets`).
* **Lost work.** A job whose Trainer or machine vanished without handing its work back is logged
  as failed and queued again from the bundle's latest checkpoint, or split by checkpoint when its
  nets' differ; after too many restarts or crashes its nets fail (``angel restart`` can retry).
* **Pruning.** Each stage's pruner (:mod:`angel.pruning`) hears the best test errors its nets'
  Trainers report at the epochs it judges (logged as ``net_judged`` first) and their endings; the
  nets it ends are told to their Trainers (``prune_nets``, or in the next attempt's Assign when
  their job waits for a machine) and end ``pruned`` with their curves and best weights.
* **Endings.** A net's whole fitness curve and its outcome are logged from its final state,
  exactly once, whichever messages the live stream lost.
* **Recovery.** A run reopened from its record (:class:`RunRecovered`) gets back every net and
  job; a bundle whose Trainer is still alive is adopted, any other is queued again.
"""

from __future__ import annotations

from angel.monitor._messages import *  # noqa: F403
from angel.monitor._messages import __all__ as _messages
from angel.monitor._state import NET_ROW_FIELDS, MonitorState, NetValues
from angel.monitor._tables import *  # noqa: F403
from angel.monitor._tables import __all__ as _tables

__all__ = ["MonitorState", "NET_ROW_FIELDS", "NetValues", *_tables, *_messages]
