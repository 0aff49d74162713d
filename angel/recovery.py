"""How the Monitor reopens runs: every unfinished run at start, a run another writer still held,
and a run paused because its store could not be written.

The run store's event log is the durable truth: a reopened run gets a new log segment, the
NetMaker re-makes its recorded choices (their ids, seeds and data follow from the descriptor and
the choice alone) and the Monitor gets back every net and job from the record
(:class:`~angel.monitor.RunRecovered`), adopting the Trainers still at work. A run that cannot be
resumed is shown as failed with its reason and never stops the others, nor the Monitor.

:class:`RunRecovery` is a part of :class:`~angel.coordinator.Coordinator` (the Monitor's server),
kept apart because it is the one place that reads a run back from its store.
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING

from angel import monitor as M
from angel import protocol as P
from angel.bus import Bus
from angel.exceptions import AngelError, BusError, StoreError
from angel.monitor_store import recorded_run
from angel.netmaker.maker import Maker
from angel.netmaker_link import NetMakerLink
from angel.store import FileRunStore, RunHandle, RunState
from mammoth_core.exceptions import MammothError

if TYPE_CHECKING:
    from pathlib import Path

    from angel.coordinator import CoordinatorSettings

__all__ = ["HELD_RETRY", "RunRecovery"]

log = logging.getLogger("angel.coordinator")

HELD_RETRY = 1.0  # seconds between tries to open a run another writer holds
HELD_TOLD = 30.0  # seconds between log lines saying a run is still held


class RunRecovery:
    # what it uses of the Monitor's server
    s: CoordinatorSettings
    bus: Bus
    store: FileRunStore
    monitor: M.MonitorState
    netmaker: NetMakerLink
    handles: dict[str, RunHandle]
    _held: dict[str, float]  # runs another writer still held at recovery -> next try
    _held_since: dict[str, float]  # those runs -> when last said to be held

    if TYPE_CHECKING:
        def _feed(self, *events: M.MonitorEvent) -> bytes: ...
        def _close_run(self, run_id: str) -> None: ...
        def _data_roots(self) -> tuple[Path, ...]: ...

    def _recover(self) -> None:
        """Reopen every unfinished run from the store. A run that cannot be resumed is shown as
        failed with its reason (and tried again at the next start); it never stops the others,
        nor the coordinator."""
        try:
            for key in self.bus.alive(P.K_ALIVE_TRAINER, timeout=2):
                parsed = P.key_trainer(key, "angel/alive/trainer")
                if parsed is not None:
                    self.monitor.trainers.add(parsed)
        except BusError:
            pass
        for run_id in self.store.runs():
            try:
                state = self.store.state(run_id)
                if state.status.is_over():
                    continue
                self._resume_run(run_id, state)
            except StoreError as e:
                if e.holder_pid is None:
                    self._unresumable(run_id, e)
                    continue
                # a Monitor that has just lost the lease to this one closes its runs within a tick
                log.warning("run %s: %s; trying again every %g s", run_id, e, HELD_RETRY)
                self._held[run_id] = time.time() + HELD_RETRY
                self._held_since[run_id] = time.time()
                self._close_run(run_id)
                self._feed(M.Unresumable(run_id, f"{e}: trying again every {HELD_RETRY:g} s"))
            except Exception as e:  # whatever one run's record holds, the others resume
                self._unresumable(run_id, e)

    def _unresumable(self, run_id: str, e: Exception) -> None:
        """Called while ``e`` is being handled."""
        why = "not enough memory" if isinstance(e, MemoryError) else str(e) or type(e).__name__
        if not isinstance(e, (AngelError, MammothError, OSError, MemoryError)):
            log.exception("cannot resume run %s", run_id)
        log.error("cannot resume run %s: %s", run_id, why)
        self._close_run(run_id)
        self._feed(M.Unresumable(run_id, f"cannot resume: {why}; once the cause is fixed, restart "
                                         "the coordinator to try again"))

    def _retry_held(self, now: float) -> None:
        """Runs another writer held at recovery: resumed once it lets them go."""
        for run_id, at in list(self._held.items()):
            if now < at:
                continue
            since = self._held_since.get(run_id, now)
            try:
                self._resume_run(run_id, self.store.state(run_id))
            except StoreError as e:
                self._close_run(run_id)
                if e.holder_pid is not None:
                    self._held[run_id] = now + HELD_RETRY
                    if now - since >= HELD_TOLD:  # said again now and then: a stuck holder is seen
                        self._held_since[run_id] = now
                        log.warning("run %s: %s, still after %.0f s", run_id, e, now - since)
                    continue
                self._forget_held(run_id)
                self._unresumable(run_id, e)
                continue
            except Exception as e:
                self._forget_held(run_id)
                self._unresumable(run_id, e)
                continue
            self._forget_held(run_id)
            log.info("run %s resumed: its store was let go by the writer that held it", run_id)

    def _forget_held(self, run_id: str) -> None:
        self._held.pop(run_id, None)
        self._held_since.pop(run_id, None)

    def _resume_run(self, run_id: str, state: RunState) -> None:
        """Reopen a run (a new log segment): the NetMaker re-makes its recorded choices, the
        Monitor gets back every net and job from the record."""
        rec = recorded_run(self.store, run_id, self._data_roots())
        handle = self.handles[run_id] = self.store.open(run_id)
        maker = Maker(rec.loaded)
        made, original = maker.remake(rec.choices, rec.batches)
        self.netmaker.open(run_id, maker, rec.text)
        created = state.created_ns / 1e9 if state.created_ns else time.time()
        self._feed(M.RunRecovered(run_id, rec.loaded, created, handle.segment, tuple(made), original,
                                  dict(state.nets), frozenset(self.monitor.trainers), tuple(state.judgements)))
        self.netmaker.resume(self.monitor.runs[run_id])  # with the results known so far

    # -- a run whose store cannot be written (disk full, I/O error) ------------------------
    def _check_stores(self, now: float) -> None:
        for run_id, handle in list(self.handles.items()):
            why = handle.failure
            if why is not None:
                log.error("run %s: its store cannot be written: %s (retrying every %g s)", run_id, why,
                          self.s.store_retry)
                self._feed(M.RunPaused(run_id, why, now + self.s.store_retry))

    def _retry_paused(self, now: float) -> None:
        for run_id, p in list(self.monitor.paused.items()):
            if now < p.retry_at:
                continue
            try:
                self._resume_run(run_id, self.store.state(run_id))
            except (AngelError, MammothError, OSError, MemoryError) as e:
                self._close_run(run_id)
                self._feed(M.ResumeFailed(run_id, str(e) or type(e).__name__, now + self.s.store_retry))
                continue
            log.info("run %s resumed: its store can be written again", run_id)
