"""One writer per run, across processes: the second gets a StoreError naming the holder's pid."""

from __future__ import annotations

import os
import signal

import pytest

from angel.exceptions import StoreError
from angel.store import FileRunStore


def test_a_second_process_cannot_write_a_held_run(fs_store: FileRunStore, popen) -> None:  # type: ignore[no-untyped-def]
    fs_store.create("r1", "x").close()
    p = popen("-m", "tests.angel.store._child", "hold", str(fs_store.root), "r1")
    assert p.stdout.readline() == "held\n", p.stderr.read()
    with pytest.raises(StoreError) as info:
        fs_store.open("r1")
    assert info.value.holder_pid == p.pid
    assert f"pid {p.pid}" in str(info.value) and "held by another writer" in str(info.value)
    with pytest.raises(StoreError):
        fs_store.rebuild_fitness("r1")  # also a writer
    assert len(list(fs_store.replay("r1"))) == 2  # readers need no lock
    p.stdin.close()  # the holder closes its run cleanly
    assert p.stdout.readline() == "released\n"
    p.wait(timeout=10)
    with fs_store.open("r1") as run:
        assert run.segment == 3


def test_the_lock_dies_with_its_holder(fs_store: FileRunStore, popen) -> None:  # type: ignore[no-untyped-def]
    fs_store.create("r1", "x").close()
    p = popen("-m", "tests.angel.store._child", "hold", str(fs_store.root), "r1")
    assert p.stdout.readline() == "held\n", p.stderr.read()
    os.kill(p.pid, signal.SIGKILL)
    p.wait(timeout=10)
    with fs_store.open("r1") as run:  # no stale lock to clean up by hand
        assert run.segment == 3
        assert run.state().segments == 3
