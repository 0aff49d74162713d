"""Reading uploads off the Monitor's interpreter: checkpoint summaries made in helper processes.

Most of what an upload costs the Monitor is reading its checkpoint: the header, a bundle's
hundreds of small tensors, every check of :mod:`mammoth_core.summary`. Done on the Monitor's
report threads, it holds the interpreter lock that its loop (fitness, placements, ``angel
status``) needs. :class:`Decoders` hands it to ``processes`` helpers instead: each is
``python -m angel.decoders`` (numpy only, no torch, ~30 MB), reading blobs from its stdin and
answering on its stdout, one at a time. A helper runs in a session of its own (a Ctrl-C or a
signal to the Monitor's process group does not reach it) and exits at the end of its stdin, so it
ends with the Monitor even when the Monitor is killed. Should a helper die, the upload it had is read on the calling thread and a new helper
started for the next.
"""

from __future__ import annotations

import logging
import os
import pickle
import queue
import signal
import struct
import subprocess
import sys
import threading
from typing import IO

from mammoth_core.exceptions import CheckpointError
from mammoth_core.summary import NetSummary, summaries_from_bytes

__all__ = ["Decoders", "decode"]

log = logging.getLogger("angel.decoders")

Decoded = tuple[tuple[NetSummary, ...], str]


def decode(blob: bytes, source: str) -> Decoded:
    """A checkpoint's summaries, or none and why it cannot be read."""
    try:
        return tuple(summaries_from_bytes(blob, source)), ""
    except CheckpointError as e:
        return (), str(e)


# -- the wire between the Monitor and a helper: its own processes, so pickle is safe here --------
def _send(out: IO[bytes], *parts: bytes) -> None:
    out.write(b"".join(struct.pack("<Q", len(p)) + p for p in parts))
    out.flush()


def _receive(inp: IO[bytes]) -> bytes:
    head = inp.read(8)
    if len(head) < 8:
        raise EOFError("the other end has gone")
    size = struct.unpack("<Q", head)[0]
    body = inp.read(size)
    if len(body) < size:
        raise EOFError("the other end has gone")
    return body


def _helper() -> int:
    """A helper's life: a source and a blob in, its pickled :func:`decode` out, until stdin ends."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    inp, out = sys.stdin.buffer, sys.stdout.buffer
    while True:
        try:
            source, blob = _receive(inp).decode(), _receive(inp)
        except EOFError:
            return 0  # the Monitor closed it, or is gone
        try:
            _send(out, pickle.dumps(decode(blob, source), protocol=pickle.HIGHEST_PROTOCOL))
        except BrokenPipeError:
            return 0  # the Monitor went while this was being read


class _Helper:
    def __init__(self) -> None:
        # its own session: a Ctrl-C or a signal to the Monitor's process group must not reach it
        # mid-import (a traceback in the Monitor's log); it ends with its stdin, or by its pid
        self.proc = subprocess.Popen([sys.executable, "-m", "angel.decoders"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, env={**os.environ, "PYTHONUNBUFFERED": "1"},
                                     start_new_session=True)

    def decode(self, blob: bytes, source: str) -> Decoded:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        _send(self.proc.stdin, source.encode(), blob)
        found: Decoded = pickle.loads(_receive(self.proc.stdout))
        return found

    def close(self) -> None:
        for pipe in (self.proc.stdin, self.proc.stdout):
            try:
                if pipe is not None:
                    pipe.close()
            except OSError:
                pass
        try:
            self.proc.wait(2)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


class Decoders:
    """:func:`decode` in ``processes`` helper processes (0: on the calling thread); thread-safe:
    a caller waits for a free helper."""

    def __init__(self, processes: int = 1) -> None:
        self.processes = processes
        self._free: queue.SimpleQueue[_Helper] = queue.SimpleQueue()
        self._all: list[_Helper] = []
        self._lock = threading.Lock()
        self._closed = False

    def start(self) -> None:
        """Start the helpers now (a fraction of a second each), not at the first upload."""
        for _ in range(self.processes):
            helper = self._spawn()
            if helper is None:
                return
            self._free.put(helper)

    def decode(self, blob: bytes, source: str) -> Decoded:
        helper = self._take()
        if helper is None:
            return decode(blob, source)
        try:
            found = helper.decode(blob, source)
        except (OSError, ValueError, EOFError, pickle.UnpicklingError) as e:  # it died: read here, a new helper next
            if not self._closed:
                log.warning("an upload decoder (pid %d) failed (%s): reading this upload in the Monitor",
                            helper.proc.pid, e)
            self._forget(helper)
            replacement = self._spawn()
            if replacement is not None:
                self._free.put(replacement)
            return decode(blob, source)
        self._free.put(helper)
        return found

    def _take(self) -> _Helper | None:
        """A free helper (waiting for one), or None when there are none to wait for."""
        while self.processes > 0 and not self._closed:
            try:
                return self._free.get(timeout=0.5)
            except queue.Empty:
                continue
        return None

    def pids(self) -> list[int]:
        """The helpers' process ids."""
        with self._lock:
            return [h.proc.pid for h in self._all]

    def close(self) -> None:
        with self._lock:
            self._closed = True
            helpers, self._all = self._all, []
        for h in helpers:
            h.close()

    def _spawn(self) -> _Helper | None:
        with self._lock:
            if self._closed:
                return None
            try:
                helper = _Helper()
            except OSError as e:
                log.warning("cannot start an upload decoder (%s): uploads are read in the Monitor", e)
                self.processes = 0
                return None
            self._all.append(helper)
            return helper

    def _forget(self, helper: _Helper) -> None:
        with self._lock:
            if helper in self._all:
                self._all.remove(helper)
        helper.close()


if __name__ == "__main__":
    raise SystemExit(_helper())
