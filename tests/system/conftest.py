"""Helpers for tests that start real ANGEL processes on 127.0.0.1.

``Procs.start(name, *argv)`` runs ``python -m angel.cli ...`` (or any argv) as a real process with
its own log file; at teardown every process still alive gets SIGINT, then SIGKILL by PID, and the
logs of a failed test are printed. Ports come from the OS (bind to port 0), never a fixed number.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from angel.local import LocalFarm

REPO = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Procs:
    def __init__(self, root: Path) -> None:
        self.root = root
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.logs: dict[str, Path] = {}

    def start(self, name: str, *argv: str, env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
        log = self.root / f"{name}.log"
        self.logs[name] = log
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        cmd = [sys.executable, "-m", "angel.cli", *argv] if argv and not argv[0].startswith("-m") else [
            sys.executable, *argv]
        with open(log, "ab") as f:
            p = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=REPO, env=full_env,
                                 start_new_session=True)
        self.procs[name] = p
        return p

    def log(self, name: str) -> str:
        return self.logs[name].read_text(errors="replace") if name in self.logs else ""

    def stop(self, name: str, sig: int = signal.SIGINT, timeout: float = 20.0) -> int | None:
        p = self.procs[name]
        if p.poll() is None:
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)
        return p.returncode

    def kill(self, name: str) -> None:
        """SIGKILL the process (and its process group: a worker's Trainers are in their own groups)."""
        p = self.procs[name]
        os.kill(p.pid, signal.SIGKILL)
        p.wait(10)

    def close(self) -> None:
        for name in list(self.procs):
            self.stop(name)


@pytest.fixture
def procs(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[Procs]:
    ps = Procs(tmp_path)
    yield ps
    ps.close()
    rep = getattr(request.node, "rep_call", None)
    if rep is not None and rep.failed:
        for name in ps.logs:
            sys.stderr.write(f"\n===== {name} log =====\n{ps.log(name)[-8000:]}\n")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):  # type: ignore[no-untyped-def]
    outcome = yield
    rep = outcome.get_result()
    setattr(item, f"rep_{rep.when}", rep)


def wait_for(predicate, timeout: float = 30.0, every: float = 0.1, what: str = "condition"):  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


@pytest.fixture
def coordinator(tmp_path: Path) -> Iterator[LocalFarm]:
    farm = LocalFarm(tmp_path / "farm", 0, coordinator_args=("--start-timeout", "3", "--max-crashes", "3",
                                                                "--max-restarts", "20"))
    farm.start()
    yield farm
    farm.stop()
