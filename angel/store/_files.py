"""The filesystem backend: a directory per run under a runs root.

The event log is the truth; ``nets.jsonl`` and the fitness segments are views derived from it by
the writer thread, checked against the log (and rebuilt where they fall short) whenever a
coordinator reopens the run, so a crash between writing an event and its view loses nothing.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
import queue
import re
import socket
import threading
import time
import weakref
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import IO, TYPE_CHECKING, Final

from pydantic import ValidationError

from angel.events import (
    ChosenNet,
    Event,
    Fitness,
    NetCheckpointed,
    NetsChosen,
    RunCreated,
    RunResumed,
    SegmentRepair,
)
from angel.exceptions import StoreError
from angel.store._base import RunHandle, RunStore
from angel.store._fitness import FitnessTable, FitnessWriter, fitness_name, read_fitness, read_fitness_segment
from angel.store._log import (
    SegmentReader,
    SegmentWriter,
    repair_segment,
    replay,
    segments,
)

if TYPE_CHECKING:
    from mammoth_core.state import NetState
    from mammoth_core.summary import NetSummary
from angel.store._state import RunState
from mammoth_core.atomic import atomic_write, is_temp_name

log = logging.getLogger("angel.store")

__all__ = ["Fence", "FencedError", "FileRunStore", "NetsView", "RunWriter", "read_nets_view", "run_writer"]

NETS_FILE: Final = "nets.jsonl"
LOCK_FILE: Final = "lock"
CHECKPOINTS: Final = "checkpoints"
_ID = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}$")
_FITNESS = re.compile(r"^fitness-(\d{4,})\.bin$")
_RESERVED = re.compile(r"^(events-\d+\.mcap.*|fitness-\d+\.bin|nets\.jsonl|lock|checkpoints)$")
_PURPOSES = ("snapshot", "best", "pause")


def _check_id(what: str, value: str) -> str:
    if not _ID.match(value):
        raise StoreError(f"{what} {value!r} must be letters, digits, '_', '.' or '-' (at most 128, not starting with '.')")
    return value


def _fitness_segments(run_dir: Path) -> list[tuple[int, Path]]:
    found = [(int(m.group(1)), run_dir / n) for n in os.listdir(run_dir) if (m := _FITNESS.match(n))]
    return sorted(found)


# --------------------------------------------------------------------------- the lock


class _RunLock:
    """An exclusive ``flock`` on ``<run>/lock``; the file says who holds it (pid, host)."""

    def __init__(self, run_dir: Path) -> None:
        path = run_dir / LOCK_FILE
        self._fd: int | None = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(self._fd)
            os.close(self._fd)
            self._fd = None
            raw = holder.get("pid")
            pid = raw if isinstance(raw, int) else None
            who = f"pid {pid} on {holder.get('host', '?')}" if pid is not None else "another process (pid unknown)"
            raise StoreError(f"run is held by another writer: {who}", path=run_dir, holder_pid=pid) from None
        info = {"pid": os.getpid(), "host": socket.gethostname(), "since_ns": time.time_ns()}
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, json.dumps(info).encode(), 0)

    def release(self) -> None:
        if self._fd is not None:
            os.ftruncate(self._fd, 0)
            os.close(self._fd)  # closing the descriptor releases the flock
            self._fd = None


def _read_holder(fd: int) -> dict[str, object]:
    try:
        info = json.loads(os.pread(fd, 4096, 0) or b"{}")
    except ValueError:
        return {}
    return info if isinstance(info, dict) else {}


# --------------------------------------------------------------------------- reading the lock


@dataclass(frozen=True)
class RunWriter:
    """The writer a run's lock file names, as a reader sees it (without taking the lock).

    ``alive``: True when that process exists on this host (and started before it took the lock),
    False when it is gone (killed: a writer that closes empties the file), None when this host
    cannot tell (the writer's host is another one, or the file names no pid).
    """

    pid: int | None
    host: str | None
    since_ns: int | None
    alive: bool | None


def run_writer(run_dir: Path) -> RunWriter | None:
    """Who holds ``run_dir``, read from its lock file; None when no writer has it (no lock file,
    or an empty one: every writer that closes empties it).

    Only reads: taking the lock, even shared and for a moment, could make a coordinator that
    starts at that moment fail to open the run. So a writer killed with SIGKILL (its flock died
    with it, its pid stayed in the file) is told apart by its pid: gone, or a process that
    started after the writer took the lock (the pid was reused; Linux ``/proc`` only). A pid
    reused where ``/proc`` cannot say reads as alive.
    """
    try:
        data = (run_dir / LOCK_FILE).read_bytes()
    except FileNotFoundError:
        return None
    except OSError as e:
        raise StoreError(f"cannot read the lock file ({e.strerror})", path=run_dir / LOCK_FILE) from None
    if not data.strip():
        return None
    try:
        info = json.loads(data)
    except ValueError:
        info = None
    if not isinstance(info, dict):
        return RunWriter(None, None, None, None)
    pid, host, since = info.get("pid"), info.get("host"), info.get("since_ns")
    pid = pid if isinstance(pid, int) and not isinstance(pid, bool) and pid > 0 else None
    host = host if isinstance(host, str) else None
    since = since if isinstance(since, int) and not isinstance(since, bool) else None
    alive: bool | None = None
    if pid is not None and host == socket.gethostname():
        alive = _process_exists(pid) and not _started_after(pid, since)
    return RunWriter(pid, host, since, alive)


def _process_exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's process: it exists
    return True


_CLOCK_SLACK_NS = 5 * 10**9  # /proc/stat's boot time is in whole seconds; the clock may be stepped


def _started_after(pid: int, since_ns: int | None) -> bool:
    """The process ``pid`` started after ``since_ns`` (so it cannot have taken the lock then);
    False when /proc cannot tell."""
    if since_ns is None:
        return False
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        boot = next(int(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines()
                    if line.startswith("btime "))
        ticks = int(stat.rsplit(")", 1)[1].split()[19])  # field 22, starttime, after "pid (comm)"
        hz = os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, StopIteration):
        return False
    started_ns = boot * 10**9 + ticks * 10**9 // hz
    return started_ns > since_ns + _CLOCK_SLACK_NS


# --------------------------------------------------------------------------- reading nets.jsonl


@dataclass(frozen=True)
class NetsView:
    """``nets.jsonl`` as read, however it ends. ``nets``: the lines that parse, up to the first
    that does not (``bad_line``, 1-based, with ``problem``); ``lines``: complete lines;
    ``partial_bytes``: bytes after the last newline (a line being written, or a cut file)."""

    exists: bool
    nets: list[ChosenNet]
    lines: int
    partial_bytes: int = 0
    bad_line: int | None = None
    problem: str | None = None


def read_nets_view(path: Path) -> NetsView:
    """Read ``nets.jsonl`` without raising on a bad or unfinished line (see :class:`NetsView`)."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return NetsView(False, [], 0)
    except OSError as e:
        raise StoreError(f"cannot read ({e.strerror})", path=path) from None
    *lines, tail = data.split(b"\n")
    nets: list[ChosenNet] = []
    for i, line in enumerate(lines, 1):
        try:
            nets.append(ChosenNet.model_validate_json(line))
        except ValidationError as e:
            return NetsView(True, nets, len(lines), len(tail), i, e.errors()[0]["msg"])
    return NetsView(True, nets, len(lines), len(tail))


# --------------------------------------------------------------------------- the writer


class _Stop:
    pass


class _Prune:
    """Files to delete once every event queued before this is on disk (superseded snapshots)."""

    def __init__(self, paths: list[Path]) -> None:
        self.paths = paths


class _Durable:
    """Call back once every event queued before this is on disk (None), or writing failed (why)."""

    def __init__(self, callback: Callable[[str | None], None]) -> None:
        self.callback = callback


_STOP: Final = _Stop()
_Item = Event | threading.Event | _Stop | _Prune | _Durable
_MARKS = (threading.Event, _Stop, _Prune, _Durable)  # queue items that are not events
KEEP_SNAPSHOTS = 3  # newest snapshot files kept per bundle (best and pause checkpoints are all kept)


Fence = Callable[[], str | None]
"""Says whether this process still holds the right to write the store: None while it does, else
why not (another holder took over). Called by each run's writer thread before it writes a batch,
and before a checkpoint file is written; it must be cheap (a ``stat``) and thread-safe."""


class FencedError(StoreError):
    """Another process holds the store now: this one's writes are refused (nothing was written)."""


class _Writer:
    """The writer thread and the files only it touches (MCAP segment, fitness segment, nets)."""

    def __init__(self, run_dir: Path, run_id: str, segment: int, fence: Fence | None = None) -> None:
        self.fence = fence
        host, pid = socket.gethostname(), os.getpid()
        self.segment = SegmentWriter(run_dir / f"events-{segment:04d}.mcap", run_id=run_id, segment=segment, host=host, pid=pid)
        try:
            self.fitness = FitnessWriter(run_dir / fitness_name(segment), segment)
            self.nets: IO[bytes] = open(run_dir / NETS_FILE, "ab")
        except OSError as e:
            self.segment.abandon()
            raise StoreError(f"cannot open the run's files ({e.strerror})", path=run_dir) from None
        # unbounded: log() never blocks on the disk (SimpleQueue is C code, several times cheaper)
        self.queue: queue.SimpleQueue[_Item] = queue.SimpleQueue()
        self.error: BaseException | None = None
        self.done = False
        self.thread = threading.Thread(target=self._run, name=f"angel-store-{run_id}", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        stop = False
        while not stop:
            items = [self.queue.get()]
            while len(items) < 1024:
                try:
                    items.append(self.queue.get_nowait())
                except queue.Empty:
                    break
            sync = False
            waiters: list[threading.Event | _Durable] = []
            prune: list[Path] = []
            if self.error is None and self.fence is not None and any(not isinstance(i, _MARKS) for i in items):
                try:
                    why = self.fence()
                except Exception as e:  # a fence that cannot tell fences too
                    why = f"cannot check the run store's lease: {e}"
                if why is not None:  # a newer holder writes this run now: not one more event from us
                    self.error = FencedError(why)
            for item in items:
                if isinstance(item, (threading.Event, _Durable)):
                    waiters.append(item)
                elif isinstance(item, _Prune):
                    prune += item.paths
                elif isinstance(item, _Stop):
                    stop = True
                elif self.error is None:
                    try:
                        self._write(item)
                    except Exception as e:  # disk full, I/O error: report it to every caller
                        self.error = e
                    sync = sync or type(item).DURABLE
            if sync and self.error is None:
                try:
                    self.segment.sync()
                except OSError as e:
                    self.error = e
            if prune and self.error is None:  # the newer snapshots' events are durable now
                for path in prune:
                    try:
                        path.unlink()
                    except OSError:
                        pass  # already gone, or cannot: a stale file costs only space
            for w in waiters:
                if isinstance(w, threading.Event):
                    w.set()
                    continue
                try:
                    w.callback(None if self.error is None else f"the event log cannot be written: {self.error}")
                except Exception:  # a caller's bug must not stop the writer
                    log.exception("a durability callback failed")

    def _write(self, event: Event) -> None:
        seq = self.segment.write(event, time.time_ns())
        if isinstance(event, Fitness):
            self.fitness.append(
                seq, event.net_ids, event.epochs, event.train_error, event.test_error, event.weight_adjustments,
                event.validation_error, event.curves,
            )
        elif isinstance(event, NetsChosen):
            self.nets.write(b"".join(c.model_dump_json().encode() + b"\n" for c in event.nets))
            self.nets.flush()

    def stop(self) -> None:
        """Write what is queued, finish the files. Idempotent; also run at interpreter exit."""
        if self.done:
            return
        self.done = True
        self.queue.put(_STOP)
        self.thread.join()
        if self.error is None:
            try:
                self.segment.finish()
            except OSError as e:
                self.error = e
        else:
            self.segment.abandon()
        for close in (self.fitness.close, self.nets.close):
            try:
                close()
            except OSError as e:
                self.error = self.error or e


class _FileRunHandle(RunHandle):
    def __init__(self, run_dir: Path, run_id: str, segment: int, lock: _RunLock, state: RunState,
                 snapshots: dict[str, list[NetCheckpointed]] | None = None, fence: Fence | None = None) -> None:
        self.run_dir = run_dir
        self.run_id = run_id
        self.segment = segment
        self._lock = lock
        self._state = state
        self._mutex = threading.Lock()
        self._closed = False
        self._writer = _Writer(run_dir, run_id, segment, fence)
        # bundle -> its snapshot files still on disk, oldest first (earlier segments' included)
        self._snapshots: dict[str, list[NetCheckpointed]] = snapshots or {}
        # a handle dropped without close() still writes what it queued and finishes its segment
        self._finalizer = weakref.finalize(self, _Writer.stop, self._writer)

    def log(self, event: Event) -> None:
        if event.run_id != self.run_id:
            raise StoreError(f"event {event.event_id} is for run {event.run_id!r}, not {self.run_id!r}")
        with self._mutex:
            self._check()
            self._state.apply(event)
            self._writer.queue.put(event)

    def flush(self, timeout: float | None = None) -> None:
        done = threading.Event()
        with self._mutex:
            self._check()
            self._writer.queue.put(done)
        if not done.wait(timeout):
            raise StoreError(f"the event log did not flush within {timeout} s", path=self.run_dir)
        self._check()

    def when_durable(self, callback: Callable[[str | None], None]) -> None:
        with self._mutex:
            if self._closed or self._writer.error is not None:
                why = self.failure or f"run {self.run_id} is closed"
            else:
                self._writer.queue.put(_Durable(callback))
                return
        callback(why)

    def state(self) -> RunState:
        with self._mutex:
            return self._state.copy()

    def put_checkpoint(self, blob: bytes, *, bundle_id: str, purpose: str = "snapshot",
                       states: Sequence[NetState | NetSummary] | None = None) -> NetCheckpointed:
        from mammoth_core.exceptions import CheckpointError
        from mammoth_core.summary import summaries_from_bytes

        self._check()
        _check_id("bundle id", bundle_id)
        if purpose not in _PURPOSES:
            raise StoreError(f"checkpoint purpose {purpose!r} is not one of {', '.join(_PURPOSES)}")
        if states is None:  # a caller that has just loaded ``blob`` itself passes what it got
            try:
                states = summaries_from_bytes(blob, f"checkpoint of bundle {bundle_id}")
            except CheckpointError as e:
                raise StoreError(f"refusing a checkpoint that does not load: {e}", path=self.run_dir) from None
        if not states:
            raise StoreError(f"checkpoint of bundle {bundle_id} holds no nets", path=self.run_dir)
        sha = hashlib.sha256(blob).hexdigest()
        epoch = max(s.epoch for s in states)
        # content-addressed name: a file, once written, never changes under an event naming it
        rel = f"{CHECKPOINTS}/{bundle_id}-e{epoch:06d}-{purpose}-{sha[:12]}.safetensors"
        path = self.run_dir / rel
        why = self._writer.fence() if self._writer.fence is not None else None
        if why is not None:
            raise FencedError(f"refusing to write a checkpoint: {why}", path=self.run_dir)
        if not path.exists():
            try:
                atomic_write(path, blob)
            except OSError as e:
                raise StoreError(f"cannot write checkpoint ({e.strerror})", path=path) from None
        try:
            event = NetCheckpointed(
                run_id=self.run_id,
                bundle_id=bundle_id,
                purpose=purpose,  # type: ignore[arg-type]  # checked against _PURPOSES above
                file=rel,
                net_ids=[s.net_id for s in states],
                epochs=[s.epoch for s in states],
                sha256=sha,
                size=len(blob),
            )
        except ValidationError as e:
            raise StoreError(f"checkpoint of bundle {bundle_id}: {e.errors()[0]['msg']}") from None
        self.log(event)
        if purpose == "snapshot":
            self._prune(bundle_id, event)
        return event

    def _prune(self, bundle_id: str, event: NetCheckpointed) -> None:
        """Delete a bundle's snapshots beyond the newest KEEP_SNAPSHOTS, once the newer ones are
        durable, and only those no net would resume from (each of its nets has a later one)."""
        kept = self._snapshots.setdefault(bundle_id, [])
        kept.append(event)
        if len(kept) <= KEEP_SNAPSHOTS:
            return
        old, kept[:] = kept[:-KEEP_SNAPSHOTS], kept[-KEEP_SNAPSHOTS:]
        with self._mutex:
            nets = self._state.nets
            resume = {r.resume_point().file for n in {x for e in old for x in e.net_ids}  # type: ignore[union-attr]
                      if (r := nets.get(n)) is not None and r.resume_point() is not None}
        keep = resume | {e.file for e in kept}
        gone = [self.run_dir / f for f in dict.fromkeys(e.file for e in old) if f not in keep]
        if gone:
            self._writer.queue.put(_Prune(gone))

    def close(self) -> None:
        with self._mutex:
            if self._closed:
                return
            self._closed = True
        try:
            self._finalizer()  # runs _Writer.stop once
        finally:
            self._lock.release()
        if self._writer.error is not None:
            raise StoreError(f"the event log writer failed: {self._writer.error}", path=self.run_dir)

    @property
    def failure(self) -> str | None:
        e = self._writer.error
        if e is None:
            return None
        return f"{e.strerror} ({self.run_dir})" if isinstance(e, OSError) and e.strerror else str(e)

    def _check(self) -> None:
        if self._closed:
            raise StoreError("the run is closed for writing", path=self.run_dir)
        e = self._writer.error
        if isinstance(e, FencedError):
            raise FencedError(str(e), path=self.run_dir)
        if e is not None:
            raise StoreError(f"the event log writer failed: {e}", path=self.run_dir)


# --------------------------------------------------------------------------- the store


class FileRunStore(RunStore):
    """Runs as directories under ``root``::

        <root>/<run_id>/
            descriptor.yaml          the descriptor exactly as submitted
            nets.jsonl               one line per chosen net: id, spec, seed, stage, hyperparameters
            events-0001.mcap         the event log, one segment per coordinator start
            fitness-0001.bin         the fitness table, one columnar segment per start
            checkpoints/<bundle>-e<epoch>-<purpose>-<sha>.safetensors   several nets per file
            lock                     held (flock) by the one writer; says its pid
    """

    def __init__(self, root: str | os.PathLike[str], fence: Fence | None = None) -> None:
        """``fence``: checked before every write (:data:`Fence`); a writer without one (a test, a
        tool) relies on the runs' locks alone."""
        self.root = Path(root)
        self.fence = fence

    def path(self, run_id: str) -> Path:
        return self.root / _check_id("run id", run_id)

    def create(self, run_id: str, descriptor: str, *, descriptor_file: str = "descriptor.yaml") -> RunHandle:
        run_dir = self.path(run_id)
        _check_id("descriptor file name", descriptor_file)
        if _RESERVED.match(descriptor_file):
            raise StoreError(f"descriptor file name {descriptor_file!r} is reserved for the store")
        data = descriptor.encode("utf-8")
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            run_dir.mkdir()
        except FileExistsError:
            raise StoreError("run exists already", path=run_dir) from None
        except OSError as e:
            raise StoreError(f"cannot create the run ({e.strerror})", path=run_dir) from None
        lock = _RunLock(run_dir)
        try:
            atomic_write(run_dir / descriptor_file, data)
            (run_dir / CHECKPOINTS).mkdir()
            handle = _FileRunHandle(run_dir, run_id, 1, lock, RunState(), fence=self.fence)
        except BaseException:
            lock.release()
            raise
        try:
            handle.log(
                RunCreated(
                    run_id=run_id,
                    descriptor_file=descriptor_file,
                    descriptor_sha256=hashlib.sha256(data).hexdigest(),
                    host=socket.gethostname(),
                    pid=os.getpid(),
                    segment=1,
                )
            )
            handle.flush()
        except StoreError:  # disk full, fenced: the run is not ours to hold
            try:
                handle.close()
            except StoreError:
                pass
            raise
        return handle

    def open(self, run_id: str) -> RunHandle:
        run_dir = self.path(run_id)
        if not run_dir.is_dir():
            raise StoreError("no such run", path=run_dir)
        lock = _RunLock(run_dir)
        try:
            state, repairs, segment, snapshots = _recover(run_dir)
            (run_dir / CHECKPOINTS).mkdir(exist_ok=True)
            handle = _FileRunHandle(run_dir, run_id, segment, lock, state, snapshots, fence=self.fence)
        except BaseException:
            lock.release()
            raise
        try:
            handle.log(
                RunResumed(run_id=run_id, host=socket.gethostname(), pid=os.getpid(), segment=segment, repaired=repairs)
            )
            handle.flush()
        except StoreError:  # e.g. the disk still full: give the run back, try again later
            try:
                handle.close()
            except StoreError:
                pass
            raise
        return handle

    def runs(self) -> list[str]:
        if not self.root.is_dir():
            return []
        return sorted(d.name for d in self.root.iterdir() if d.is_dir() and _ID.match(d.name) and segments(d))

    def replay(self, run_id: str) -> Iterator[Event]:
        return replay(self._existing(run_id))

    def descriptor(self, run_id: str) -> str:
        run_dir = self._existing(run_id)
        first = next(replay(run_dir), None)
        if not isinstance(first, RunCreated):
            raise StoreError("the log does not start with run_created", path=run_dir)
        try:
            return (run_dir / first.descriptor_file).read_bytes().decode("utf-8")
        except OSError as e:
            raise StoreError(f"cannot read the descriptor ({e.strerror})", path=run_dir / first.descriptor_file) from None

    def nets(self, run_id: str) -> list[ChosenNet]:
        return _read_nets(self._existing(run_id) / NETS_FILE)

    def fitness(self, run_id: str) -> FitnessTable:
        return read_fitness([p for _, p in _fitness_segments(self._existing(run_id))])

    def checkpoint_bytes(self, run_id: str, file: str) -> bytes:
        run_dir = self._existing(run_id)
        parts = PurePosixPath(file).parts
        if len(parts) != 2 or parts[0] != CHECKPOINTS or not _ID.match(parts[1]):
            raise StoreError(f"{file!r} is not a checkpoint of this run", path=run_dir)
        try:
            return (run_dir / CHECKPOINTS / parts[1]).read_bytes()
        except OSError as e:
            raise StoreError(f"cannot read checkpoint ({e.strerror})", path=run_dir / file) from None

    def writer(self, run_id: str) -> RunWriter | None:
        """Who holds the run for writing, as its lock file says (see :func:`run_writer`)."""
        return run_writer(self._existing(run_id))

    def nets_view(self, run_id: str) -> NetsView:
        """``nets.jsonl`` however it ends (``nets`` raises on a bad line; this says where it is)."""
        return read_nets_view(self._existing(run_id) / NETS_FILE)

    def log_files(self, run_id: str) -> list[tuple[int, Path]]:
        """The run's event-log segments, ``(number, path)`` in order."""
        return segments(self._existing(run_id))

    def fitness_files(self, run_id: str) -> list[tuple[int, Path]]:
        """The run's fitness segments, ``(number, path)`` in order."""
        return _fitness_segments(self._existing(run_id))

    def rebuild_fitness(self, run_id: str) -> None:
        """Rewrite every fitness segment from the log's fitness events (takes the run's lock)."""
        run_dir = self._existing(run_id)
        lock = _RunLock(run_dir)
        try:
            for n, path in segments(run_dir):
                _rebuild_fitness_segment(run_dir, n, path)
        finally:
            lock.release()

    def _existing(self, run_id: str) -> Path:
        run_dir = self.path(run_id)
        if not run_dir.is_dir():
            raise StoreError("no such run", path=run_dir)
        return run_dir


# --------------------------------------------------------------------------- recovery


def _recover(run_dir: Path) -> tuple[RunState, list[SegmentRepair], int, dict[str, list[NetCheckpointed]]]:
    """Under the lock: repair torn segments, fold the log, bring the views up to date. Also returns
    each bundle's snapshots whose files are still there, oldest first, so that pruning goes on
    across coordinator restarts."""
    for d in (run_dir, run_dir / CHECKPOINTS):
        for name in os.listdir(d) if d.is_dir() else ():
            # left by a writer killed before its rename (".repair-": by versions before mammoth_core.atomic)
            if is_temp_name(name) or (name.startswith(".") and ".repair-" in name):
                (d / name).unlink()
    segs = segments(run_dir)
    if not segs:
        raise StoreError("not a run: it has no event log", path=run_dir)
    state = RunState()
    repairs: list[SegmentRepair] = []
    chosen: list[ChosenNet] = []
    snapshots: dict[str, list[NetCheckpointed]] = {}
    fitness_seqs: dict[int, list[int]] = {}
    for n, path in segs:
        reader = SegmentReader(path, n)
        seqs = fitness_seqs.setdefault(n, [])
        for rec in reader:
            state.apply(rec.event)
            if isinstance(rec.event, Fitness):
                seqs.append(rec.sequence)
            elif isinstance(rec.event, NetsChosen):
                chosen.extend(rec.event.nets)
            elif isinstance(rec.event, NetCheckpointed) and rec.event.purpose == "snapshot":
                snapshots.setdefault(rec.event.bundle_id, []).append(rec.event)
        assert reader.scan is not None
        if reader.scan.torn:
            repairs.append(repair_segment(reader.scan))
    for n, path in segs:
        fit = run_dir / fitness_name(n)
        if fit.exists():
            seg = read_fitness_segment(fit)
            if seg.problem is None and seg.seqs == fitness_seqs[n]:
                continue
        elif not fitness_seqs[n]:
            continue
        _rebuild_fitness_segment(run_dir, n, path)
    nets_path = run_dir / NETS_FILE
    if not nets_path.exists() or _read_nets(nets_path, strict=False) != chosen or not _ends_cleanly(nets_path):
        atomic_write(nets_path, b"".join(c.model_dump_json().encode() + b"\n" for c in chosen))
    last = max([n for n, _ in segs] + [n for n, _ in _fitness_segments(run_dir)])
    on_disk = {b: kept for b, events in snapshots.items()
               if (kept := [e for e in events if (run_dir / e.file).exists()])}
    return state, repairs, last + 1, on_disk


def _rebuild_fitness_segment(run_dir: Path, n: int, events: Path) -> None:
    final = run_dir / fitness_name(n)

    def rebuild(f: IO[bytes]) -> None:
        w = FitnessWriter(final, n, file=f)
        for rec in SegmentReader(events, n):
            e = rec.event
            if isinstance(e, Fitness):
                w.append(rec.sequence, e.net_ids, e.epochs, e.train_error, e.test_error, e.weight_adjustments,
                         e.validation_error, e.curves)
        w.close()

    atomic_write(final, rebuild)


def _read_nets(path: Path, *, strict: bool = True) -> list[ChosenNet]:
    """The chosen nets, skipping an unfinished last line (a writer mid-append)."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return []
    except OSError as e:
        raise StoreError(f"cannot read ({e.strerror})", path=path) from None
    lines = data.split(b"\n")[:-1]  # the part after the last newline is unfinished
    out = []
    for i, line in enumerate(lines, 1):
        try:
            out.append(ChosenNet.model_validate_json(line))
        except ValidationError as e:
            if not strict:
                return out
            raise StoreError(f"line {i}: not a chosen net ({e.errors()[0]['msg']})", path=path) from None
    return out


def _ends_cleanly(path: Path) -> bool:
    with open(path, "rb") as f:
        if f.seek(0, os.SEEK_END) == 0:
            return True
        f.seek(-1, os.SEEK_END)
        return f.read(1) == b"\n"
