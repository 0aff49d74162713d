"""The event log: MCAP segments, one per coordinator start, and a reader that survives torn tails.

Writing (:class:`SegmentWriter`): unchunked, uncompressed MCAP (``use_chunking=False``), one
channel per event kind (``/angel/<kind>``), JSON messages with self-contained JSON-schema schemas
generated from the pydantic models, so ``mcap`` tools and Foxglove open it. ``publish_time`` is
the event's ``time_ns``, ``log_time`` the moment it was written, ``sequence`` its number in the
segment (from 1). Each message is flushed to the OS as it is written, which survives ``kill -9``;
an fsync (which also survives power loss) is the caller's choice (:meth:`SegmentWriter.sync`).
The Python writer can neither append nor be shared between threads, hence one file per start and
one writer thread (:mod:`angel.store._files`).

Reading (:class:`SegmentReader`): a stream over the records (``mcap.stream_reader.StreamReader``),
never the index, so an unfinished file reads up to its last complete record. Reading stops, without
raising, at the first record that does not read cleanly — a torn last record, garbage bytes, a
message that is not a valid event — and the :class:`SegmentScan` says where and why.
:func:`repair_segment` rewrites such a file into a valid, indexed one (the dropped bytes kept
beside it as ``events-NNNN.mcap.torn-tail``).
"""

from __future__ import annotations

import functools
import io
import json
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from mcap.records import Channel, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from angel import __version__
from angel.events import EVENT_TYPES, Event, SegmentRepair, event_schema, kind_of, parse_event
from angel.exceptions import StoreError
from mammoth_core.atomic import atomic_write, fsync_dir

__all__ = [
    "LogRecord",
    "SegmentReader",
    "SegmentScan",
    "SegmentWriter",
    "iter_log",
    "repair_segment",
    "replay",
    "scan_log",
    "segment_name",
    "segments",
]

_SEGMENT = re.compile(r"^events-(\d{4,})\.mcap$")
_RECORD_LIMIT = 256 << 20  # no event comes near this; a garbage length field does
TOPIC_PREFIX = "/angel/"
_KINDS = {kind_of(t) for t in EVENT_TYPES}


def segment_name(n: int) -> str:
    return f"events-{n:04d}.mcap"


def segments(run_dir: Path) -> list[tuple[int, Path]]:
    """The run's log segments, in order."""
    found = []
    try:
        names = os.listdir(run_dir)
    except OSError as e:
        raise StoreError(f"cannot list the run ({e.strerror})", path=run_dir) from None
    for name in names:
        if m := _SEGMENT.match(name):
            found.append((int(m.group(1)), run_dir / name))
    return sorted(found)


@dataclass(frozen=True)
class LogRecord:
    """An event as logged: which segment, its sequence number there, and the MCAP times."""

    segment: int
    sequence: int
    log_time: int
    publish_time: int
    event: Event


@dataclass(frozen=True)
class SegmentScan:
    """What reading one segment found. ``valid_bytes``: the end of the last record read cleanly."""

    path: Path
    segment: int
    messages: int
    complete: bool  # the writer finished it (footer read): the file is indexed and valid
    valid_bytes: int
    size: int
    problem: str | None  # why reading stopped early; None if complete
    # the data-end record was read: every message the writer wrote is in ``messages``, whatever
    # became of the summary after it (a file cut in its index has lost no event)
    data_end: bool = False

    @property
    def torn(self) -> bool:
        return not self.complete


# --------------------------------------------------------------------------- writing


@functools.cache
def _schema_json(t: type) -> bytes:
    """An event type's JSON schema as each segment records it (made once: ~1.5 ms a type, and a
    run's creation waits on its first segment)."""
    return json.dumps(event_schema(t), separators=(",", ":")).encode()


class SegmentWriter:
    """Writes one segment. Not thread-safe: one thread owns it."""

    def __init__(self, path: Path, *, run_id: str, segment: int, host: str, pid: int) -> None:
        self.path = path
        self.segment = segment
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            raise StoreError("log segment exists already", path=path) from None
        self._f: IO[bytes] = os.fdopen(fd, "wb")
        self._w = Writer(self._f, use_chunking=False, compression=CompressionType.NONE)
        self._w.start(profile="", library=f"angel {__version__}")
        self._channels: dict[str, int] = {}
        for t in EVENT_TYPES:
            kind = kind_of(t)
            sid = self._w.register_schema(f"angel.{t.__name__}", "jsonschema", _schema_json(t))
            self._channels[kind] = self._w.register_channel(TOPIC_PREFIX + kind, "json", sid)
        self._w.add_metadata(
            "angel.segment",
            {"run_id": run_id, "segment": str(segment), "host": host, "pid": str(pid)},
        )
        self.sequence = 0
        self._f.flush()
        self.sync()
        fsync_dir(path.parent)

    def write(self, event: Event, log_time: int) -> int:
        """Write one event and flush it to the OS; return its sequence number."""
        self.sequence += 1
        data = event.model_dump_json().encode()
        self._w.add_message(
            self._channels[event.kind],
            log_time=log_time,
            data=data,
            publish_time=event.time_ns,
            sequence=self.sequence,
        )
        self._f.flush()
        return self.sequence

    def sync(self) -> None:
        os.fsync(self._f.fileno())

    def finish(self) -> None:
        """Write the summary and index, fsync, close."""
        self._w.finish()  # type: ignore[no-untyped-call]
        self._f.flush()
        self.sync()
        self._f.close()

    def abandon(self) -> None:
        """Close without a summary (after a write error): the file reads as torn."""
        try:
            self._f.close()
        except OSError:
            pass


# --------------------------------------------------------------------------- reading


class SegmentReader:
    """Iterate a segment's events; afterwards ``scan`` says how far the file read cleanly."""

    def __init__(self, path: Path, segment: int) -> None:
        self.path = path
        self.segment = segment
        self.scan: SegmentScan | None = None

    def __iter__(self) -> Iterator[LogRecord]:
        try:
            f = open(self.path, "rb")
        except OSError as e:
            raise StoreError(f"cannot read log segment ({e.strerror})", path=self.path) from None
        with f:
            size = os.fstat(f.fileno()).st_size
            yield from self._records(f, size)

    def _records(self, f: IO[bytes], size: int) -> Iterator[LogRecord]:
        kinds: dict[int, str | None] = {}  # channel id -> our event kind, None for a foreign one
        messages = valid = 0
        problem: str | None = None
        complete = in_data = in_summary = False
        records = iter(StreamReader(f, record_size_limit=_RECORD_LIMIT).records)
        while True:
            try:
                rec = next(records)
            except StopIteration:
                complete = in_summary  # the footer was read, then the closing magic
                break
            except Exception as e:  # a torn or garbage tail can fail in any of mcap's decoders
                problem = _describe(e, valid, size)
                break
            if in_summary:
                continue  # repeated schemas and channels, indexes, statistics, footer
            if isinstance(rec, Header):
                in_data = True
            elif not in_data:
                problem = f"{type(rec).__name__} record before the header"
                break
            elif isinstance(rec, Channel):
                kind = rec.topic.removeprefix(TOPIC_PREFIX)
                ours = rec.topic.startswith(TOPIC_PREFIX) and kind in _KINDS
                kinds[rec.id] = kind if ours else None
            elif isinstance(rec, Message):
                if rec.channel_id not in kinds:
                    problem = f"message on unknown channel {rec.channel_id} at byte {valid}"
                    break
                ours_kind = kinds[rec.channel_id]
                if ours_kind is not None:  # messages on foreign channels are skipped, not fatal
                    try:
                        event = parse_event(rec.data)
                    except StoreError as e:
                        problem = f"message {messages + 1} at byte {valid}: {e.reason}"
                        break
                    if event.kind != ours_kind:
                        problem = f"message {messages + 1}: a {event.kind} event on the {ours_kind} channel"
                        break
                    messages += 1
                    valid = f.tell()
                    yield LogRecord(self.segment, rec.sequence, rec.log_time, rec.publish_time, event)
                    continue
            elif isinstance(rec, (DataEnd, Footer)):
                in_summary = True
            valid = f.tell()
        if complete:
            problem = None
        elif problem is None:
            problem = "the writer did not finish the segment"
        self.scan = SegmentScan(self.path, self.segment, messages, complete, valid, size, problem, in_summary)


def _describe(e: Exception, valid: int, size: int) -> str:
    if valid >= size:
        return f"the file ends after its last complete record (byte {valid})"
    name = type(e).__name__
    return f"unreadable record at byte {valid} of {size} ({name}{': ' + str(e) if str(e) else ''})"


def iter_log(run_dir: Path) -> Iterator[LogRecord]:
    """Every event of a run, in order: segment by segment, record by record."""
    for n, path in segments(run_dir):
        yield from SegmentReader(path, n)


def replay(run_dir: str | os.PathLike[str]) -> Iterator[Event]:
    """Every event of a run in the order it was logged, across segments; tolerates torn tails."""
    for rec in iter_log(Path(run_dir)):
        yield rec.event


def scan_log(run_dir: Path) -> list[SegmentScan]:
    """Read every segment through and report how each ended."""
    scans = []
    for n, path in segments(run_dir):
        reader = SegmentReader(path, n)
        for _ in reader:
            pass
        assert reader.scan is not None
        scans.append(reader.scan)
    return scans


# --------------------------------------------------------------------------- repair


def repair_segment(scan: SegmentScan) -> SegmentRepair:
    """Rewrite a torn segment into a valid MCAP file holding exactly the records read cleanly.

    The dropped tail is kept in ``<segment>.torn-tail``. Crash-safe: the tail is written first and
    the repaired file replaces the original by rename, so a crash leaves the original or the
    repaired file, and repairing again gives the same result.
    """
    path = scan.path
    blob = path.read_bytes()
    good, tail = blob[: scan.valid_bytes], blob[scan.valid_bytes :]
    if tail:
        atomic_write(path.with_name(path.name + ".torn-tail"), tail)
    kept = 0

    def rewrite(out: IO[bytes]) -> None:
        nonlocal kept
        w: Writer | None = None
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        try:
            for rec in StreamReader(io.BytesIO(good), record_size_limit=_RECORD_LIMIT).records:
                if isinstance(rec, Header):
                    w = Writer(out, use_chunking=False, compression=CompressionType.NONE)
                    w.start(profile=rec.profile, library=rec.library)
                elif w is None:
                    break
                elif isinstance(rec, Schema):
                    schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel):
                    sid = schemas.get(rec.schema_id, 0)
                    channels[rec.id] = w.register_channel(rec.topic, rec.message_encoding, sid, rec.metadata)
                elif isinstance(rec, Metadata):
                    w.add_metadata(rec.name, rec.metadata)
                elif isinstance(rec, Message):
                    w.add_message(channels[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
                    kept += 1
                elif isinstance(rec, DataEnd):
                    break
        except Exception:  # the clean prefix ends where the scan stopped: in the middle of nothing
            pass
        if w is None:
            w = Writer(out, use_chunking=False, compression=CompressionType.NONE)
            w.start(profile="", library=f"angel {__version__}")
        w.finish()  # type: ignore[no-untyped-call]

    atomic_write(path, rewrite)
    return SegmentRepair(
        file=path.name, kept_messages=kept, dropped_bytes=len(tail), reason=scan.problem or "torn"
    )

