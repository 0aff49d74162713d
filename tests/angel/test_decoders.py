"""The Monitor's upload decoders: helper processes that read checkpoints as the Monitor itself
would, and never outlive it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from angel.decoders import Decoders, decode
from mammoth_core.checkpoint import states_to_bytes
from tests.angel.store.conftest import tiny_states

REPO = Path(__file__).resolve().parents[2]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie has exited: only its parent has not reaped it yet
        return Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0] != "Z"
    except OSError:
        return False


def test_a_helper_reads_an_upload_as_the_monitor_would_and_a_broken_pool_is_made_again() -> None:
    blob = states_to_bytes(tiny_states(["n1", "n2"], 3))
    decoders = Decoders(1)
    try:
        decoders.start()
        summaries, why = decoders.decode(blob, "upload from w1")
        assert why == "" and summaries == decode(blob, "upload from w1")[0]
        assert [s.net_id for s in summaries] == ["n1", "n2"] and summaries[0].epoch == 3
        assert decoders.decode(blob[:100], "upload from w1") == ((), decode(blob[:100], "upload from w1")[1])
        assert "upload from w1: not a readable checkpoint" in decode(blob[:100], "upload from w1")[1]
        (helper,) = decoders.pids()
        assert helper != os.getpid()
        os.kill(helper, signal.SIGKILL)
        time.sleep(0.2)
        assert decoders.decode(blob, "upload from w1")[0] == summaries  # read here, once
        (again,) = decoders.pids()
        assert again != helper and _alive(again)
        assert decoders.decode(blob, "upload from w1")[0] == summaries  # and by the new helper
    finally:
        decoders.close()
    assert not [p for p in (helper, again) if _alive(p)]
    assert decoders.decode(blob, "upload from w1")[0] == summaries  # closed: read on the calling thread


def test_helpers_miss_a_ctrl_c_and_exit_when_the_monitor_is_killed(tmp_path: Path) -> None:
    """A Ctrl-C reaches the Monitor's whole process group: the helpers, still importing, must not
    print a traceback into its log; they end once the Monitor is gone, even killed."""
    script = textwrap.dedent("""
        import signal, sys, time
        signal.signal(signal.SIGINT, lambda *_: None)  # handled, as angel up does (not ignored: that is inherited)
        from angel.decoders import Decoders
        d = Decoders(2)
        d.start()
        print(*d.pids(), flush=True)
        time.sleep(60)
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert parent.stdout is not None and parent.stderr is not None
        helpers = [int(p) for p in parent.stdout.readline().split()]
        os.killpg(parent.pid, signal.SIGINT)  # at once: the helpers are still starting
        time.sleep(1.0)
        assert len(helpers) == 2 and all(_alive(p) for p in helpers)
        os.kill(parent.pid, signal.SIGKILL)  # no clean exit: the helpers must notice on their own
        parent.wait(10)
        deadline = time.monotonic() + 10
        while any(_alive(p) for p in helpers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [p for p in helpers if _alive(p)], "a decoder outlived its Monitor"
        assert "Traceback" not in parent.stderr.read()
    finally:
        if parent.poll() is None:
            os.kill(parent.pid, signal.SIGKILL)
            parent.wait(10)
        for pipe in (parent.stdout, parent.stderr):
            if pipe is not None:
                pipe.close()
