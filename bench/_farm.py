"""A real `angel up` and one `angel worker` for a benchmark, stopped by pid whatever happens."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from angel.client import Client  # noqa: E402
from angel.local import free_endpoint, stop_router  # noqa: E402
from angel.router import read_pidfile  # noqa: E402


@contextmanager
def farm(tmp: Path, *worker_args: str, tag: str = "") -> Iterator[Client]:
    """``angel up`` on ``tmp/runs<tag>`` and one worker (``worker_args`` added); a client once the
    worker is in the status. Logs go to ``tmp/up<tag>.log`` and ``tmp/worker<tag>.log``."""
    runs, ep = tmp / f"runs{tag}", free_endpoint()
    procs = []
    for name, cmd in (("up", ["up", "--listen", ep, "--runs", str(runs)]),
                      ("worker", ["worker", "--connect", ep, "--cache-dir", str(tmp / f"cache{tag}"), *worker_args])):
        with open(tmp / f"{name}{tag}.log", "ab") as out:
            procs.append(subprocess.Popen([sys.executable, "-m", "angel.cli", *cmd], stdout=out,
                                          stderr=subprocess.STDOUT, cwd=REPO, start_new_session=True))
    client = Client((ep,), timeout=60)
    try:
        client.wait_for_coordinator(120)
        while not client.status(nets=False).workers:
            time.sleep(0.2)
        yield client
    finally:
        client.close()
        for p in reversed(procs):
            os.killpg(p.pid, signal.SIGINT)
            p.wait(60)
        info = read_pidfile(runs / "router.json")
        stop_router(runs, info.get("pid") if info else None)  # type: ignore[arg-type]
