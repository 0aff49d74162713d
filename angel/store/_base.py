"""The run store's contract: :class:`RunStore` (where runs live) and :class:`RunHandle` (the one
writer of one run). Every backend passes ``tests/angel/store/test_contract.py``."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from types import TracebackType
from typing import TYPE_CHECKING

from angel.events import ChosenNet, Event, NetCheckpointed
from angel.exceptions import StoreError
from angel.store._fitness import FitnessTable
from angel.store._state import RunState

if TYPE_CHECKING:
    from mammoth_core.state import NetState
    from mammoth_core.summary import NetSummary

__all__ = ["RunHandle", "RunStore"]


class RunHandle(ABC):
    """The single writer of one run, held from ``create``/``open`` until ``close``.

    Contract:

    * ``log`` may be called from any thread; events are written in the order ``log`` returned,
      and that order is the order of ``replay`` and of the live ``state()``.
    * ``log`` returns once the event is queued; ``flush`` waits until every event logged before
      it is on disk (state transitions fsynced); ``when_durable`` says so without waiting. ``close`` flushes, finishes the segment and
      releases the run; after it ``log`` raises StoreError.
    * A write that fails makes every later call raise StoreError (nothing is silently dropped).
    * A bundle's snapshot checkpoints beyond the newest few may be deleted once newer ones are
      durable, never one that is still a net's resume point; ``pause`` and ``best`` checkpoints
      are kept. Their ``net_checkpointed`` events stay in the log.
    * ``state()`` is the live :class:`RunState`: equal to folding ``replay`` of the same run.
    """

    run_id: str
    segment: int  # this writer's segment number (1 for the creating coordinator)

    @abstractmethod
    def log(self, event: Event) -> None: ...

    @abstractmethod
    def flush(self, timeout: float | None = None) -> None: ...

    def when_durable(self, callback: Callable[[str | None], None]) -> None:
        """Call ``callback(None)`` once every event logged before this is on disk, or
        ``callback(why)`` if writing failed; without waiting (a writer thread may call it). This
        default flushes first."""
        try:
            self.flush()
        except StoreError as e:
            callback(str(e))
        else:
            callback(None)

    @abstractmethod
    def state(self) -> RunState:
        """A copy of the live state (every event logged so far applied)."""

    @property
    def failure(self) -> str | None:
        """Why writing failed (disk full, I/O error), or None while the log is healthy. A failed
        handle accepts nothing more: close it and ``open`` the run again once the cause is gone."""
        return None

    @abstractmethod
    def put_checkpoint(self, blob: bytes, *, bundle_id: str, purpose: str = "snapshot",
                       states: Sequence[NetState | NetSummary] | None = None) -> NetCheckpointed:
        """Store a checkpoint (bytes of :func:`mammoth_core.checkpoint.states_to_bytes`, several
        nets), validated and durable before its ``net_checkpointed`` event is logged; return it.
        ``states``: what ``blob`` holds (its states, or their summaries), when the caller has read
        it already (not re-parsed)."""

    def save_checkpoint(
        self, states: Sequence[NetState], *, bundle_id: str, purpose: str = "snapshot"
    ) -> NetCheckpointed:
        """Store net states (one file for all of them) and log ``net_checkpointed``."""
        from mammoth_core.checkpoint import states_to_bytes

        return self.put_checkpoint(states_to_bytes(states), bundle_id=bundle_id, purpose=purpose)

    @abstractmethod
    def close(self) -> None: ...

    def __enter__(self) -> RunHandle:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class RunStore(ABC):
    """Where runs live. Reading needs no lock; writing goes through one :class:`RunHandle`.

    Contract:

    * ``create`` makes a new run and returns its writer, having logged ``run_created``; the run
      holds the descriptor text exactly as given. A run id that exists raises StoreError.
    * ``open`` reopens an existing run for writing (a restarted coordinator): it recovers what the
      previous writer left, even if it was killed mid-write, starts a new segment and logs
      ``run_resumed``. While another writer holds the run, StoreError names its pid.
    * ``replay`` yields every event logged to the run, in order, up to the last complete record;
      a torn tail is never an exception. ``state`` is the fold of ``replay``.
    * ``fitness`` equals the table built from the run's ``fitness`` events.
    """

    @abstractmethod
    def create(self, run_id: str, descriptor: str, *, descriptor_file: str = "descriptor.yaml") -> RunHandle: ...

    @abstractmethod
    def open(self, run_id: str) -> RunHandle: ...

    @abstractmethod
    def runs(self) -> list[str]: ...

    @abstractmethod
    def replay(self, run_id: str) -> Iterator[Event]: ...

    def state(self, run_id: str) -> RunState:
        return RunState.fold(self.replay(run_id))

    @abstractmethod
    def descriptor(self, run_id: str) -> str: ...

    @abstractmethod
    def nets(self, run_id: str) -> list[ChosenNet]:
        """Every chosen net (spec, seed, stage, hyperparameters), in the order chosen."""

    @abstractmethod
    def fitness(self, run_id: str) -> FitnessTable: ...

    @abstractmethod
    def checkpoint_bytes(self, run_id: str, file: str) -> bytes:
        """The bytes of a checkpoint named by a ``net_checkpointed`` event's ``file``."""

    def load_checkpoint(self, run_id: str, file: str) -> list[NetState]:
        from mammoth_core.checkpoint import states_from_bytes

        return states_from_bytes(self.checkpoint_bytes(run_id, file), f"{run_id}/{file}")
