"""The coordinator's switchboard: a Zenoh router in a process of its own.

``angel up`` starts it (or adopts one already listening, e.g. after the coordinator itself was
killed) so workers stay connected while the coordinator restarts. It records its pid and
endpoints in ``<runs>/router.json``; the ``angel up`` that stops cleanly stops it by that pid::

    python -m angel.router --listen tcp/127.0.0.1:7447 [--connect tcp/site-router:7447] --pidfile FILE
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import signal
import socket
import sys
import threading
import time
from pathlib import Path

from angel.bus import reachable, run_router
from mammoth_core.atomic import atomic_write

__all__ = ["main", "reachable", "read_pidfile", "alive"]


def read_pidfile(path: Path) -> dict[str, object] | None:
    try:
        data = json.loads(path.read_text())
        return data if isinstance(data, dict) else None
    except (OSError, ValueError):
        return None


def alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a child of ours that has exited is reaped, not taken for alive)."""
    try:
        if os.waitpid(pid, os.WNOHANG)[0] == pid:
            return False
    except ChildProcessError:
        pass  # not our child: ask the kernel
    try:
        os.kill(pid, 0)
        return True
    except ProcessLookupError:
        return False
    except PermissionError:
        return True


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="angel.router")
    ap.add_argument("--listen", action="append", required=True)
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--pidfile", type=Path)
    ap.add_argument("--config-json", default="{}", help="extra zenoh config entries (TLS, ACL) as JSON")
    args = ap.parse_args(argv)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    if args.pidfile:
        args.pidfile.parent.mkdir(parents=True, exist_ok=True)
        digest = hashlib.sha256(json.dumps(json.loads(args.config_json), sort_keys=True).encode()).hexdigest()
        atomic_write(args.pidfile, json.dumps({"pid": os.getpid(), "listen": args.listen, "started": time.time(),
                                               "config_sha256": digest}))
    try:
        run_router(tuple(args.listen), stop, tuple(args.connect), json.loads(args.config_json))
    finally:
        if args.pidfile:
            info = read_pidfile(args.pidfile)
            if info is not None and info.get("pid") == os.getpid():
                args.pidfile.unlink(missing_ok=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
