"""The run store: run directories, checkpoints, the fitness table and the MCAP event log.

The store is the only writer to a run directory (an exclusive ``flock``; a second writer gets a
:class:`~angel.exceptions.StoreError` naming the holder's pid). A run directory
(:class:`FileRunStore`)::

    <root>/<run_id>/
        descriptor.yaml          the descriptor as submitted, byte for byte
        nets.jsonl               one line per chosen net: id, spec, seed, stage, hyperparameters
        events-0001.mcap         the event log (MCAP, JSON + JSON schema, a channel per kind),
        events-0002.mcap ...     one segment per coordinator start
        fitness-0001.bin ...     the columnar fitness table (net x epoch), a segment per start
        checkpoints/             safetensors files of many nets each: per bundle and snapshot
                                 epoch, and a best-weights file per finished bundle
        lock                     the writer's flock; holds its pid and host

A lock alone is not enough where ``flock`` is unreliable (some network file systems) or its
file is deleted and made again: a store made with a ``fence`` (:data:`Fence`, the Monitor's
lease on the run store) checks it before every batch of events and every checkpoint file, and
refuses to write (:class:`FencedError`) once another process holds the lease.

Use::

    store = FileRunStore("runs")
    with store.create("sweep-1", descriptor_text) as run:   # or store.open(...) after a restart
        run.log(NetsChosen(run_id="sweep-1", nets=[...]))    # any thread; one writer thread
        run.save_checkpoint(states, bundle_id="b3")          # file first, then its event
    state = store.state("sweep-1")        # == RunState.fold(replay(...)) == the live state
    table = store.fitness("sweep-1")      # per-net arrays: table.curve("n7").test_error
"""

from __future__ import annotations

from angel.store._base import RunHandle, RunStore
from angel.store._files import Fence, FencedError, FileRunStore
from angel.store._fitness import FitnessTable, NetCurve
from angel.store._log import LogRecord, SegmentScan, iter_log, replay, scan_log
from angel.store._state import CheckpointRef, NetPhase, NetRecord, RunState, RunStatus

__all__ = [
    "CheckpointRef",
    "Fence",
    "FencedError",
    "FileRunStore",
    "FitnessTable",
    "LogRecord",
    "NetCurve",
    "NetPhase",
    "NetRecord",
    "RunHandle",
    "RunState",
    "RunStatus",
    "RunStore",
    "SegmentScan",
    "iter_log",
    "replay",
    "scan_log",
]
