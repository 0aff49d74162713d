"""Errors raised by angel. The CLI prints them as file / field / reason, never as a traceback.

::

    AngelError
    ├── UsageError        a command line that cannot be carried out (bad net string, ...)
    ├── DescriptorError   a search descriptor that does not validate (every problem, with its
    │                     file, line and field path: see DescriptorProblem)
    ├── BusError          the message bus cannot be reached or misbehaves
    └── StoreError        the run store cannot read or write a run
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

__all__ = [
    "AngelError", "UsageError", "DescriptorProblem", "DescriptorError", "BusError", "NoReply", "StoreError",
]


class AngelError(Exception):
    """Base of every error angel raises on purpose."""


class UsageError(AngelError, ValueError):
    """A request that cannot be carried out as given."""


@dataclass(frozen=True)
class DescriptorProblem:
    """One thing wrong with a descriptor.

    ``file`` is the descriptor's path (None for text given without one); ``line`` and ``column``
    are 1-based and point at the offending key or value (None when the problem concerns the file
    as a whole); ``path`` is the dotted field path (``stages.range_fenn.hidden.to``, ``""`` for
    the whole document); ``message`` says what is wrong and, where it can, what would be right.
    """

    file: str | None
    line: int | None
    path: str
    message: str
    column: int | None = None

    def __str__(self) -> str:
        where = self.file or "<descriptor>"
        if self.line is not None:
            where += f":{self.line}"
        return f"{where}: {self.path}: {self.message}" if self.path else f"{where}: {self.message}"

    def to_dict(self) -> dict[str, Any]:
        return {"file": self.file, "line": self.line, "column": self.column, "path": self.path,
                "message": self.message}


class DescriptorError(AngelError):
    """A descriptor that does not validate: ``problems`` lists every problem found, in file order."""

    def __init__(self, problems: Sequence[DescriptorProblem]) -> None:
        if not problems:
            raise ValueError("a DescriptorError needs at least one problem")
        self.problems: tuple[DescriptorProblem, ...] = tuple(problems)
        head = str(self.problems[0])
        more = len(self.problems) - 1
        super().__init__(head + (f" (and {more} more problem{'s' * (more > 1)})" if more else ""))

    @property
    def file(self) -> str | None:
        return self.problems[0].file


class BusError(AngelError):
    """The bus cannot be reached or a peer misbehaves."""


class NoReply(BusError):
    """A question nobody answered (no responder, or none within the timeout)."""


class StoreError(AngelError):
    """The run store cannot read or write a run.

    ``reason``: the problem alone; ``path``: the run directory or file concerned (it prefixes the
    message); ``holder_pid``: for a run held by another writer, that writer's process id.
    """

    def __init__(
        self,
        reason: str,
        *,
        path: str | os.PathLike[str] | None = None,
        holder_pid: int | None = None,
    ) -> None:
        self.reason = reason
        self.path = None if path is None else os.fspath(path)
        self.holder_pid = holder_pid
        super().__init__(f"{self.path}: {reason}" if self.path else reason)
