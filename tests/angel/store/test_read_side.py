"""The store's read-only helpers for a reader that must tell a damaged record from a whole one:
who holds the run (without taking its lock), ``nets.jsonl`` however it ends, how far a log
segment's data section read, and a fitness segment rebuilt in memory from the log."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from angel.events import ChosenNet, Fitness, NetsChosen, NetSpec
from angel.store import FileRunStore, iter_log, scan_log
from angel.store._files import RunWriter, read_nets_view, run_writer
from angel.store._fitness import FitnessSegmentBuilder, read_fitness_segment


def _nets(k: int) -> list[ChosenNet]:
    return [ChosenNet(net_id=f"n{i}", spec=NetSpec(layers=[2, 1 + i, 1]), seed=i) for i in range(k)]


def _fill(fs_store: FileRunStore, run_id: str = "r1") -> None:
    """run_created, nets_chosen, then five fitness events (n2 only in every other; one not evaluated)."""
    with fs_store.create(run_id, "x") as run:
        run.log(NetsChosen(run_id=run_id, nets=_nets(3)))
        for e in range(5):
            ids = ["n0", "n1", "n2"][: 3 - e % 2]
            k = len(ids)
            run.log(Fitness(run_id=run_id, bundle_id="b", net_ids=ids, epochs=[e] * k, train_error=[1.0 / (e + 1)] * k,
                            test_error=[None if e == 2 else 2.0 / (e + 1)] * k, weight_adjustments=[10 * e] * k))


def test_run_writer_names_a_live_writer_and_none_after_close(fs_store: FileRunStore) -> None:
    run = fs_store.create("r1", "x")
    try:
        w = fs_store.writer("r1")
        assert w is not None and w.pid == os.getpid() and w.host == socket.gethostname() and w.alive is True
        assert w.since_ns is not None and w.since_ns <= time.time_ns()
        run.flush()  # reading took no lock: the writer writes on
    finally:
        run.close()
    assert fs_store.writer("r1") is None  # closing empties the lock file


def test_run_writer_tells_a_dead_or_reused_pid_and_cannot_check_another_host(fs_store: FileRunStore) -> None:
    fs_store.create("r1", "x").close()
    lock = fs_store.path("r1") / "lock"
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait(timeout=60)
    lock.write_text(json.dumps({"pid": p.pid, "host": socket.gethostname(), "since_ns": time.time_ns()}))
    w = run_writer(fs_store.path("r1"))
    assert w is not None and w.pid == p.pid and w.alive is False
    lock.write_text(json.dumps({"pid": os.getpid(), "host": "elsewhere", "since_ns": time.time_ns()}))
    assert run_writer(fs_store.path("r1")).alive is None  # type: ignore[union-attr]
    lock.write_text("{not json")
    assert run_writer(fs_store.path("r1")) == RunWriter(None, None, None, None)  # says nothing: cannot tell
    if Path("/proc/self/stat").exists():
        # our own pid, but "taken" a day before this process started: the pid was reused
        lock.write_text(json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                                    "since_ns": time.time_ns() - 86_400 * 10**9}))
        assert run_writer(fs_store.path("r1")).alive is False  # type: ignore[union-attr]


def test_read_nets_view_says_how_nets_jsonl_ends(tmp_path: Path) -> None:
    path = tmp_path / "nets.jsonl"
    assert read_nets_view(path).exists is False
    lines = [c.model_dump_json().encode() + b"\n" for c in _nets(4)]
    path.write_bytes(b"".join(lines))
    v = read_nets_view(path)
    assert (v.exists, v.lines, v.partial_bytes, v.bad_line) == (True, 4, 0, None) and v.nets == _nets(4)
    path.write_bytes(b"".join(lines[:2]) + lines[2][:7])
    v = read_nets_view(path)
    assert (v.lines, v.partial_bytes, len(v.nets), v.bad_line) == (2, 7, 2, None)
    path.write_bytes(lines[0] + b"garbage\n" + lines[2])
    v = read_nets_view(path)
    assert (v.lines, len(v.nets), v.bad_line) == (3, 1, 2) and v.problem


def test_a_scan_says_whether_every_event_was_read(fs_store: FileRunStore) -> None:
    _fill(fs_store)
    seg = fs_store.path("r1") / "events-0001.mcap"
    whole = seg.read_bytes()
    (scan,) = scan_log(fs_store.path("r1"))
    assert scan.complete and scan.data_end and scan.messages == 7
    seg.write_bytes(whole[:-10])  # cut in the summary: every message is still there
    (scan,) = scan_log(fs_store.path("r1"))
    assert scan.torn and scan.data_end and scan.messages == 7
    seg.write_bytes(whole[: len(whole) // 3])  # cut in the data
    (scan,) = scan_log(fs_store.path("r1"))
    assert scan.torn and not scan.data_end and scan.messages < 7


def test_a_fitness_segment_built_from_the_log_equals_the_file(fs_store: FileRunStore) -> None:
    _fill(fs_store)
    path = fs_store.path("r1") / "fitness-0001.bin"
    on_disk = read_fitness_segment(path)
    built = FitnessSegmentBuilder(path)
    for rec in iter_log(fs_store.path("r1")):
        e = rec.event
        if isinstance(e, Fitness):
            built.append(rec.sequence, e.net_ids, e.epochs, e.train_error, e.test_error, e.weight_adjustments)
    mem = built.segment()
    assert mem.problem is None and mem.names == on_disk.names and mem.seqs == on_disk.seqs
    for col in ("net", "epoch", "train_error", "test_error", "weight_adjustments"):
        np.testing.assert_array_equal(getattr(mem, col), getattr(on_disk, col), err_msg=col)


def test_the_store_lists_its_files(fs_store: FileRunStore) -> None:
    _fill(fs_store)
    fs_store.open("r1").close()
    d = fs_store.path("r1")
    assert fs_store.log_files("r1") == [(1, d / "events-0001.mcap"), (2, d / "events-0002.mcap")]
    assert fs_store.fitness_files("r1") == [(1, d / "fitness-0001.bin"), (2, d / "fitness-0002.bin")]
    assert fs_store.nets_view("r1").nets == _nets(3)


@pytest.mark.parametrize("content", [b"", b"   "])
def test_an_empty_lock_file_names_no_writer(tmp_path: Path, content: bytes) -> None:
    (tmp_path / "lock").write_bytes(content)
    assert run_writer(tmp_path) is None
    assert run_writer(tmp_path / "no-such-run") is None
