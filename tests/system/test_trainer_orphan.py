"""A waiting Trainer whose worker daemon died must not outlive it, even with no router to reach."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from tests.system.conftest import REPO, free_port


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return True
    return state in ("Z", "X")  # exited; whoever adopted it has not reaped it yet


def _spawn_via_parent(tmp_path: Path) -> tuple[subprocess.Popen[str], int]:
    """A stand-in daemon that starts a Trainer aimed at a port nobody listens on, then waits."""
    port = free_port()  # nothing listens here: the Trainer's session open blocks
    script = (
        "import os, subprocess, sys, time\n"
        f"p = subprocess.Popen([sys.executable, '-m', 'workers.trainer', '--connect', 'tcp/127.0.0.1:{port}',"
        f" '--worker', 'w', '--cache', {str(tmp_path)!r}, '--parent', str(os.getpid())], stdin=subprocess.PIPE)\n"
        "print(p.pid, flush=True)\n"
        "time.sleep(600)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, cwd=REPO)
    assert parent.stdout is not None
    return parent, int(parent.stdout.readline())


def _wait_gone(pid: int, within: float) -> bool:
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        if _gone(pid):
            return True
        time.sleep(0.2)
    return False


def test_waiting_trainer_exits_when_its_daemon_is_killed(tmp_path: Path) -> None:
    parent, trainer = _spawn_via_parent(tmp_path)
    try:
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        assert _wait_gone(trainer, 20), "orphaned Trainer is still running"
    finally:
        _cleanup(parent, trainer)




def test_waiting_trainer_obeys_sigterm_before_work(tmp_path: Path) -> None:
    parent, trainer = _spawn_via_parent(tmp_path)
    try:
        time.sleep(1.5)
        os.kill(trainer, signal.SIGTERM)
        assert _wait_gone(trainer, 10), "SIGTERM did not end a Trainer waiting for its session"
    finally:
        _cleanup(parent, trainer)




def _cleanup(parent: subprocess.Popen[str], trainer: int) -> None:
    for pid in (parent.pid, trainer):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    parent.wait()
    if parent.stdout is not None:
        parent.stdout.close()
