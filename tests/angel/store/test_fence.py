"""The run store's fence: once another process holds the store (a newer lease), a writer that
still has its run open writes not one more event nor checkpoint file; and the lease that fences
(``angel.local.StoreLease``) tells a holder from whoever took over."""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path

import pytest

from angel.events import Fitness
from angel.local import StoreLease
from angel.store import FencedError, FileRunStore
from angel.exceptions import StoreError
from mammoth_core.checkpoint import states_to_bytes
from tests.angel.store.conftest import tiny_states


def _fitness(run_id: str, epoch: int) -> Fitness:
    return Fitness(run_id=run_id, net_ids=["n1"], bundle_id="b1", epochs=[epoch], train_error=[0.5],
                   test_error=[0.5], weight_adjustments=[epoch])


def test_a_fenced_writer_writes_nothing_more(tmp_path: Path) -> None:
    lost: list[str] = []
    store = FileRunStore(tmp_path / "runs", fence=lambda: lost[0] if lost else None)
    run = store.create("r1", "x")
    run.log(_fitness("r1", 1))
    run.flush()
    lost.append("another holder took the store over (lease 2)")
    with pytest.raises(FencedError, match="lease 2"):
        for epoch in range(2, 50):
            run.log(_fitness("r1", epoch))
            run.flush()
    assert run.failure is not None and "lease 2" in run.failure
    with pytest.raises(FencedError, match="lease 2"):
        run.put_checkpoint(states_to_bytes(tiny_states(["n1"], 3)), bundle_id="b1")
    with pytest.raises(StoreError):
        run.close()
    # what the next holder reads: the run up to the fence, nothing after it
    epochs = [e for ev in FileRunStore(tmp_path / "runs").replay("r1") if isinstance(ev, Fitness) for e in ev.epochs]
    assert epochs == [1]


def test_a_fenced_writer_says_so_to_whoever_waits_for_durability(tmp_path: Path) -> None:
    lost: list[str] = []
    run = FileRunStore(tmp_path / "runs", fence=lambda: lost[0] if lost else None).create("r1", "x")
    lost.append("another holder took the store over (lease 2)")
    said: list[str | None] = []
    done = threading.Event()
    run.log(_fitness("r1", 1))
    run.when_durable(lambda why: (said.append(why), done.set()))  # type: ignore[func-returns-value]
    assert done.wait(10) and said[0] is not None and "lease 2" in said[0]
    said.clear()
    run.when_durable(said.append)  # afterwards at once
    assert said and said[0] is not None and "lease 2" in said[0]
    with pytest.raises(StoreError):
        run.close()


def test_an_unfenced_store_writes_as_before(tmp_path: Path) -> None:
    with FileRunStore(tmp_path / "runs", fence=lambda: None).create("r1", "x") as run:
        for epoch in range(1, 4):
            run.log(_fitness("r1", epoch))
        run.put_checkpoint(states_to_bytes(tiny_states(["n1"], 3)), bundle_id="b1")
    assert [e for ev in FileRunStore(tmp_path / "runs").replay("r1") if isinstance(ev, Fitness)
            for e in ev.epochs] == [1, 2, 3]


def test_the_lease_fences_its_holder_once_another_takes_it(tmp_path: Path) -> None:
    lease = StoreLease.take(tmp_path, threading.Event())
    assert lease is not None and lease.token == 1
    try:
        assert lease.fence() is None and lease.fence() is None  # the second is one stat
        mine = json.loads((tmp_path / "coordinator.json").read_text())
        assert mine["pid"] == os.getpid() and mine["token"] == 1
        # the same content written again (a new inode) is still ours
        (tmp_path / "coordinator.json.tmp").write_text(json.dumps(mine))
        os.replace(tmp_path / "coordinator.json.tmp", tmp_path / "coordinator.json")
        assert lease.fence() is None
        # two holders that read the same last token write the same next one: the pid tells them apart
        other = {**mine, "pid": mine["pid"] + 1, "host": "elsewhere"}
        (tmp_path / "coordinator.json").write_text(json.dumps(other))
        why = lease.fence()
        assert why is not None and f"pid {mine['pid'] + 1} on elsewhere" in why and "this one held lease 1" in why
        (tmp_path / "coordinator.json").unlink()
        assert "gone" in (lease.fence() or "")
    finally:
        lease.release()


def test_a_lock_file_deleted_and_made_again_gives_the_store_to_the_newer_lease(tmp_path: Path) -> None:
    first = StoreLease.take(tmp_path, threading.Event())
    assert first is not None
    (tmp_path / "coordinator.lock").unlink()  # "a stale lock": the flock no longer excludes anyone
    second = StoreLease.take(tmp_path, threading.Event(), poll=0.01)
    assert second is not None
    try:
        assert second.token == 2 and second.fence() is None
        assert first.fence() is not None and "lease 2" in (first.fence() or "")
    finally:
        first.release()
        second.release()


def test_a_checkpoint_file_is_not_written_once_fenced(tmp_path: Path) -> None:
    lost: list[str] = []
    store = FileRunStore(tmp_path / "runs", fence=lambda: lost[0] if lost else None)
    run = store.create("r1", "x")
    lost.append("another holder took the store over (lease 2)")  # before the writer thread saw it
    with pytest.raises(FencedError, match="refusing to write a checkpoint.*lease 2"):
        run.put_checkpoint(states_to_bytes(tiny_states(["n1"], 3)), bundle_id="b1")
    assert list((tmp_path / "runs" / "r1" / "checkpoints").iterdir()) == []
    run.close()  # nothing queued after the fence: it closes cleanly


def test_a_fence_that_cannot_tell_fences_and_a_refused_create_lets_the_run_go(tmp_path: Path) -> None:
    def broken() -> str | None:
        raise OSError("stale file handle")

    with pytest.raises(FencedError, match="cannot check the run store's lease: stale file handle"):
        FileRunStore(tmp_path / "runs", fence=broken).create("r1", "x")
    FileRunStore(tmp_path / "runs").open("r1").close()  # its lock was released
