"""Logging for ANGEL's services (``angel up``, the modules, ``angel worker``): one setup, three knobs.

``--log-level`` (debug, info, warning, error; default info), ``--log-file FILE`` (append there
instead of stderr) and ``--log-json`` (one JSON object a line: ``time``, ``level``, ``logger``,
``pid``, ``message`` and, for an exception, ``error``). :func:`setup` also puts them in the
environment (``ANGEL_LOG_LEVEL``, ``ANGEL_LOG_FILE``, ``ANGEL_LOG_JSON``), so the processes a
service starts — the NetMaker and the Executor under ``angel up``, a worker's Trainers — log
alike, into the same file; a user may set those variables instead of the flags.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
from pathlib import Path
from typing import Literal

__all__ = ["LEVELS", "Level", "JsonFormatter", "setup", "PLAIN"]

Level = Literal["debug", "info", "warning", "error"]
LEVELS: tuple[Level, ...] = ("debug", "info", "warning", "error")
PLAIN = "%(asctime)s %(name)s %(levelname)s %(message)s"


class JsonFormatter(logging.Formatter):
    """One JSON object per record (a log shipper's input; ``jq`` reads it)."""

    def format(self, record: logging.LogRecord) -> str:
        out: dict[str, object] = {
            "time": _dt.datetime.fromtimestamp(record.created, _dt.UTC).isoformat(timespec="milliseconds"),
            "level": record.levelname.lower(),
            "logger": record.name,
            "pid": record.process,
            "message": record.getMessage(),
        }
        if record.exc_info:
            out["error"] = self.formatException(record.exc_info)
        return json.dumps(out, ensure_ascii=False)


def setup(level: str | None = None, file: Path | None = None, as_json: bool | None = None) -> None:
    """Configure the root logger for a service; unset arguments come from the environment
    (what the service that started this process chose), else info, stderr, plain text."""
    env = os.environ
    level = (level or env.get("ANGEL_LOG_LEVEL") or "info").lower()
    if level not in LEVELS:
        raise ValueError(f"log level {level!r}: use one of {', '.join(LEVELS)}")
    if file is None and env.get("ANGEL_LOG_FILE"):
        file = Path(env["ANGEL_LOG_FILE"])
    if as_json is None:
        as_json = env.get("ANGEL_LOG_JSON") == "1"
    handler: logging.Handler
    if file is not None:
        file = file.resolve()
        file.parent.mkdir(parents=True, exist_ok=True)
        handler = logging.FileHandler(file, mode="a", encoding="utf-8")  # O_APPEND: processes share it
    else:
        handler = logging.StreamHandler()
    handler.setFormatter(JsonFormatter() if as_json else logging.Formatter(PLAIN))
    root = logging.getLogger()
    for h in root.handlers[:]:
        root.removeHandler(h)
    root.addHandler(handler)
    root.setLevel(level.upper())
    env["ANGEL_LOG_LEVEL"] = level
    env["ANGEL_LOG_JSON"] = "1" if as_json else "0"
    if file is not None:
        env["ANGEL_LOG_FILE"] = str(file)
    else:
        env.pop("ANGEL_LOG_FILE", None)
