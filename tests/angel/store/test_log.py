"""The filesystem backend's event log: standard MCAP, and readable however its writer died."""

from __future__ import annotations

import json
import os
import shutil
import signal
import struct
import tempfile
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from angel.events import EVENT_TYPES, Event, Fitness, NetQueued, NetStarted, RunResumed, kind_of, parse_event
from angel.exceptions import StoreError
from angel.store import FileRunStore, RunState, SegmentScan, replay, scan_log
from angel.store._log import SegmentWriter, repair_segment

from .conftest import drive

MESSAGE_OPCODE = 0x05


def message_ends(blob: bytes) -> list[int]:
    """Independent oracle: the byte offset just past each Message record of an unchunked MCAP."""
    ends, pos = [], 8
    while pos + 9 <= len(blob):
        opcode, length = struct.unpack_from("<BQ", blob, pos)
        end = pos + 9 + length
        if opcode == MESSAGE_OPCODE:
            ends.append(end)
        if opcode == 0x0F:  # data end: the summary follows
            break
        pos = end
    return ends


def test_segments_are_standard_mcap(fs_store: FileRunStore) -> None:
    with fs_store.create("r1", "x") as run:
        drive(run)
    events = list(fs_store.replay("r1"))
    with open(fs_store.path("r1") / "events-0001.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(events)
        topics = {c.topic for c in summary.channels.values()}
        assert topics == {f"/angel/{kind_of(t)}" for t in EVENT_TYPES}  # one channel per kind
        for s in summary.schemas.values():
            assert s.encoding == "jsonschema"
            assert json.loads(s.data)["type"] == "object"
        got = []
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            assert channel.message_encoding == "json"
            e = parse_event(msg.data)
            assert channel.topic == f"/angel/{e.kind}" and schema is not None and schema.name == f"angel.{type(e).__name__}"
            assert msg.publish_time == e.time_ns and msg.log_time >= msg.publish_time
            got.append(e)
        assert got == events
        meta = list(reader.iter_metadata())
        assert meta[0].name == "angel.segment" and meta[0].metadata["run_id"] == "r1"


@pytest.fixture(scope="module")
def segment_blob(tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, list[Event]]:
    """One finished segment of a small search, and its events."""
    store = FileRunStore(tmp_path_factory.mktemp("seg") / "runs")
    with store.create("r1", "x") as run:
        drive(run, nets=8, bundle=4, epochs=4)
    blob = (store.path("r1") / "events-0001.mcap").read_bytes()
    return blob, list(store.replay("r1"))


def _cut(data: st.DataObject, size: int, label: str = "cut") -> int:
    # drawn as a fraction: the blob's size differs between sessions (pids, hosts), the draw must not
    return data.draw(st.integers(0, 1 << 20), label=label) * size >> 20


def _load(blob: bytes) -> tuple[list[Event], list[SegmentScan]]:
    d = Path(tempfile.mkdtemp())
    try:
        (d / "events-0001.mcap").write_bytes(blob)
        events = list(replay(d))
        scans = scan_log(d)
        return events, scans
    finally:
        shutil.rmtree(d)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_log_cut_anywhere_reads_up_to_its_last_complete_record(segment_blob: tuple[bytes, list[Event]], data: st.DataObject) -> None:
    blob, events = segment_blob
    ends = message_ends(blob)
    assert len(ends) == len(events)
    cut = _cut(data, len(blob))
    got, scans = _load(blob[:cut])
    k = sum(1 for e in ends if e <= cut)
    assert got == events[:k]
    assert scans[0].complete == (cut == len(blob))
    assert scans[0].messages == k


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_garbage_after_any_cut_is_tolerated(segment_blob: tuple[bytes, list[Event]], data: st.DataObject) -> None:
    blob, events = segment_blob
    ends = message_ends(blob)
    cut = _cut(data, len(blob))
    garbage = data.draw(st.binary(min_size=1, max_size=300), label="garbage")
    got, scans = _load(blob[:cut] + garbage)
    k = sum(1 for e in ends if e <= cut)
    assert got[:k] == events[:k]
    assert len(got) <= k + 1  # only a freak of the garbage could complete the torn record
    assert scans[0].valid_bytes <= cut + len(garbage)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_repair_rewrites_a_torn_segment_into_a_valid_one(segment_blob: tuple[bytes, list[Event]], data: st.DataObject) -> None:
    blob, events = segment_blob
    cut = _cut(data, len(blob) - 1)
    d = Path(tempfile.mkdtemp())
    try:
        seg = d / "events-0001.mcap"
        torn = blob[:cut] + b"\x05garbage"
        seg.write_bytes(torn)
        (scan,) = scan_log(d)
        before = list(replay(d))
        note = repair_segment(scan)
        assert note.kept_messages == len(before) and note.dropped_bytes == scan.size - scan.valid_bytes
        with open(seg, "rb") as f:
            assert [parse_event(m.data) for _, _, m in make_reader(f).iter_messages(log_time_order=False)] == before
        assert list(replay(d)) == before and scan_log(d)[0].complete
        if note.dropped_bytes:  # (garbage may also complete a torn header, schema or channel)
            assert (d / "events-0001.mcap.torn-tail").read_bytes() == torn[scan.valid_bytes :]
        assert before == events[: len(before)]
    finally:
        shutil.rmtree(d)


def test_writer_killed_mid_stream(fs_store: FileRunStore, popen) -> None:  # type: ignore[no-untyped-def]
    p = popen("-m", "tests.angel.store._child", "write", str(fs_store.root), "r1")
    flushed = 0
    while flushed < 300:
        line = p.stdout.readline()
        assert line, p.stderr.read()
        flushed = int(line)
    time.sleep(0.03)  # let it log on: the kill lands mid-stream, with events in the queue
    os.kill(p.pid, signal.SIGKILL)
    p.wait(timeout=10)
    assert p.returncode == -signal.SIGKILL
    events = list(fs_store.replay("r1"))  # no exception, whatever the tail looks like
    fitness = [e for e in events if isinstance(e, Fitness)]
    assert len(fitness) >= flushed
    assert [e.event_id for e in fitness] == [f"e{i}" for i in range(len(fitness))]
    (scan,) = scan_log(fs_store.path("r1"))
    assert scan.torn and scan.messages == len(events)
    # a restarted coordinator: the lock died with the writer; the torn segment is repaired
    with fs_store.open("r1") as run:
        state = run.state()
        assert run.segment == 2
        assert state.nets["n0"].epoch == len(fitness)
        run.log(NetStarted(run_id="r1", net_ids=["n0"], bundle_id="b1", worker_id="w2", from_epoch=[len(fitness)]))
        live = run.state()
    resumed = [e for e in fs_store.replay("r1") if isinstance(e, RunResumed)]
    assert resumed[0].repaired[0].file == "events-0001.mcap"
    assert resumed[0].repaired[0].kept_messages == len(events)
    assert fs_store.state("r1") == live
    assert all(s.complete for s in scan_log(fs_store.path("r1")))
    with open(fs_store.path("r1") / "events-0001.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(events)
    table = fs_store.fitness("r1")  # the table was reconciled with the log
    assert table.rows == 8 * len(fitness)
    assert table.curve("n3").epochs[-1] == len(fitness)


def test_torn_views_are_rebuilt_from_the_log_on_open(fs_store: FileRunStore) -> None:
    with fs_store.create("r1", "x") as run:
        drive(run, nets=12, bundle=4, epochs=5)
    d = fs_store.path("r1")
    want_table, want_nets = fs_store.fitness("r1"), fs_store.nets("r1")
    fit = d / "fitness-0001.bin"
    fit.write_bytes(fit.read_bytes()[:-7])  # torn last block
    nets = d / "nets.jsonl"
    nets.write_bytes(nets.read_bytes()[:-20])  # torn last line
    assert fs_store.fitness("r1").rows < want_table.rows
    assert len(fs_store.nets("r1")) == len(want_nets) - 1  # unfinished line skipped, no error
    fs_store.open("r1").close()
    got = fs_store.fitness("r1")
    assert got.net_ids == want_table.net_ids and (got.epoch == want_table.epoch).all()
    assert fs_store.nets("r1") == want_nets
    fit.unlink()
    fs_store.rebuild_fitness("r1")
    assert fs_store.fitness("r1").rows == want_table.rows


def test_a_log_of_garbage_is_an_empty_log_not_an_exception(tmp_path: Path) -> None:
    (tmp_path / "events-0001.mcap").write_bytes(os.urandom(1000))
    (tmp_path / "events-0002.mcap").write_bytes(b"")
    assert list(replay(tmp_path)) == []
    scans = scan_log(tmp_path)
    assert [s.messages for s in scans] == [0, 0] and all(s.problem for s in scans)
    assert RunState.fold(replay(tmp_path)).status.value == "new"


def test_a_directory_without_a_log_is_not_a_run(fs_store: FileRunStore) -> None:
    (fs_store.root / "empty").mkdir(parents=True)
    with pytest.raises(StoreError, match="no event log"):
        fs_store.open("empty")
    assert fs_store.runs() == []


def test_a_failed_write_is_reported_not_dropped(fs_store: FileRunStore, monkeypatch: pytest.MonkeyPatch) -> None:
    run = fs_store.create("r1", "x")

    def disk_full(self: SegmentWriter, event: Event, log_time: int) -> int:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(SegmentWriter, "write", disk_full)
    run.log(NetQueued(run_id="r1", net_ids=["a"]))
    with pytest.raises(StoreError, match="No space left on device"):
        run.flush()
    with pytest.raises(StoreError, match="writer failed"):
        run.log(NetQueued(run_id="r1", net_ids=["b"]))
    with pytest.raises(StoreError, match="writer failed"):
        run.close()
    monkeypatch.undo()
    with fs_store.open("r1") as again:  # the lock was released; the unfinished segment is repaired
        assert again.segment == 2
    assert [e.kind for e in fs_store.replay("r1")] == ["run_created", "run_resumed"]


def test_a_run_left_open_at_exit_still_finishes_its_segment(fs_store: FileRunStore, popen) -> None:  # type: ignore[no-untyped-def]
    code = (
        "import sys; from angel.store import FileRunStore; from angel.events import NetQueued\n"
        "run = FileRunStore(sys.argv[1]).create('r1', 'x')\n"
        "for i in range(500): run.log(NetQueued(run_id='r1', net_ids=[f'n{i}']))\n"
    )
    p = popen("-c", code, str(fs_store.root))
    assert p.wait(timeout=30) == 0, p.stderr.read()
    (scan,) = scan_log(fs_store.path("r1"))
    assert scan.complete and scan.messages == 501
