"""Blobs by content hash from the bus: a worker's data sets and checkpoints.

Both the Trainer (its job's data and resume checkpoint) and the daemon (data sets fetched ahead
for the jobs next in the queue, ``Assign.prefetch``) fetch this way, into the same cache; this
module imports no torch, so the daemon stays light.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from angel import protocol as P
from angel.bus import Bus, BusError
from mammoth_core.atomic import atomic_write

__all__ = ["fetch_blob", "data_cache_path"]


def data_cache_path(cache: Path, data_hash: str) -> Path:
    """Where a worker keeps a data set it has fetched (named by its content hash)."""
    return cache / "data" / f"{data_hash}.npz"


def fetch_blob(bus: Bus | Callable[[], Bus], key: str, expect_sha: str | None, cache: Path | None,
               timeout: float = 60.0, unheard: Callable[[], None] | None = None) -> bytes:
    """A blob by content hash: from the local cache, else from whoever serves it (hash-checked).

    Nobody serving it yet (the NetMaker that serves data sets restarting) is waited out, asking
    again every half second until ``timeout``; of several answers (a stand-by copy that lacks the
    blob), any good one will do. ``bus`` may be a function giving the session to ask now, and
    ``unheard`` is told of each round nobody answered: together they let the caller open a fresh
    session between rounds (:class:`angel.bus.Unanswered`)."""
    if cache is not None and cache.exists():
        blob = cache.read_bytes()
        if expect_sha is None or P.sha256(blob) == expect_sha:
            return blob
    deadline = time.monotonic() + timeout
    while True:
        replies = (bus if isinstance(bus, Bus) else bus()).query(key, timeout=max(1.0, deadline - time.monotonic()))
        for r in replies:
            if not r.ok:
                continue
            blob = r.payload
            meta = P.BlobMeta.model_validate_json(r.attachment or b"{}")
            if P.sha256(blob) != meta.sha256 or (expect_sha is not None and meta.sha256 != expect_sha):
                raise BusError(f"{key}: blob damaged in transit (sha256 mismatch)")
            if cache is not None:
                cache.parent.mkdir(parents=True, exist_ok=True)
                atomic_write(cache, blob)
            return blob
        if replies:
            raise BusError(f"{key}: {replies[0].text}")
        if unheard is not None:
            unheard()
        if time.monotonic() >= deadline:
            raise BusError(f"{key}: nobody served it within {timeout:g} s")
        time.sleep(0.5)
