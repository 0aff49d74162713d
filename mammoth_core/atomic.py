"""Atomic, durable file writes: the one place in ANGEL and MAMMOTH where a file is renamed into place.

:func:`atomic_write` writes a whole file or nothing. Its contract, for every caller:

1. **Temporary file beside the target.** The data goes to ``.<name>.tmp-<pid>-<tid>-<random>`` in
   the target's own directory (a rename is atomic only within one file system). The name is hidden
   (leading dot), carries the :data:`TEMP_MARKER` ``.tmp-`` (so a cleanup can tell a writer's
   leftover from real files: :func:`is_temp_name`), and is unique per process and thread, so
   concurrent writers of one path -- threads or processes -- never share a temporary file. It is
   created with ``O_EXCL``: an existing file is never written through.
2. **Permissions set at creation.** The file is created with the requested ``mode`` (``0o644`` by
   default; pass ``0o600`` for private files such as keys and passwords) and then given exactly
   that mode whatever the umask. A private file is never, not even briefly, readable by others.
3. **Data written and fsynced.** Either ``data`` (``bytes``, or ``str`` written as UTF-8) or a
   callback ``data(f)`` that streams into the open binary file ``f`` (it must not close it; what
   it returns is ignored). Then ``f`` is flushed and ``fsync``'d.
4. **Renamed over the target** with :func:`os.replace`: a reader sees the old file or the new
   one, never a part. Between concurrent writers the last rename wins, and the file holds one
   complete version.
5. **Directory fsynced**, so that the rename itself survives a power cut.

On any failure before the rename (including ``KeyboardInterrupt`` and an exception raised by the
callback) the temporary file is removed, the target is left as it was, and the exception
propagates. A process killed outright (``kill -9``, power loss) can leave its temporary file
behind; :func:`is_temp_name` recognises it for whoever cleans the directory up.

There is no weaker variant: the two fsyncs cost a few milliseconds per file, nothing next to what
any caller does to produce the data, and a "cache" that holds a torn file after a crash is a
problem of its own.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import IO

__all__ = ["TEMP_MARKER", "atomic_write", "fsync_dir", "is_temp_name"]

#: What every temporary file name of :func:`atomic_write` contains (after its leading dot).
TEMP_MARKER = ".tmp-"

Writer = Callable[[IO[bytes]], object]


def atomic_write(path: str | os.PathLike[str], data: bytes | str | Writer, *, mode: int = 0o644) -> Path:
    """Replace ``path`` atomically and durably with ``data`` (see the module's contract); return
    ``path`` as a :class:`~pathlib.Path`.

    ``data`` is ``bytes``, a ``str`` (written as UTF-8), or a callback that writes into the open
    binary file it is given (for writers that stream: ``numpy.savez``, an MCAP writer). ``mode`` is
    the file's permission bits, exactly (the umask does not apply): ``0o644`` by default, ``0o600``
    for a secret. The directory must exist.
    """
    path = Path(path)
    tmp = path.with_name(_temp_name(path.name))
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, mode)
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), mode)  # the umask may have removed bits asked for (it never adds any)
            if callable(data):
                data(f)
            else:
                f.write(data.encode("utf-8") if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    return path


def is_temp_name(name: str) -> bool:
    """Whether a file name is one of :func:`atomic_write`'s temporary files (a leftover, when no
    writer is running: one killed before its rename)."""
    return name.startswith(".") and TEMP_MARKER in name


def fsync_dir(path: str | os.PathLike[str]) -> None:
    """Make a directory's entries (a file created or renamed in it) durable."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _temp_name(name: str) -> str:
    return f".{name}{TEMP_MARKER}{os.getpid()}-{threading.get_native_id()}-{os.urandom(4).hex()}"
