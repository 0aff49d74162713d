"""A report on a damaged or unfinished record says so, and still names what the log supports.

The hand-checked run of conftest.py, written through the real store, then damaged on disk the way
a killed writer or a cut copy leaves it: the event log cut, ``nets.jsonl`` cut or edited, a
fitness segment damaged or gone, ``run_finished`` never logged, the writer killed with SIGKILL.
The log is the truth: the best nets must stay those of the undamaged run wherever the log still
holds their events.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import typer
from rich.console import Console
from typer.testing import CliRunner

from angel.cli_report import report_command
from angel.events import NetsChosen
from angel.report import Report, build_report, make_report, read_run
from angel.report.tables import print_report
from angel.store import FileRunStore, scan_log
from angel.store._fitness import read_fitness_segment

from .conftest import COLOUR, HAND_NETS, M2R1, M3R0, RANGE, ROOT, RUN, TASK, chosen, write_run

runner = CliRunner()
app = typer.Typer()
app.command()(report_command)


def _report(store: FileRunStore) -> Report:
    return build_report(read_run(store, RUN))


def _picks(r: Report) -> dict[str, tuple[str | None, str | None]]:
    """stage -> (best net, consistent net's best repeat): what the report names."""
    return {b.stage: (b.best.net_id if b.best else None, b.consistent.net_id if b.consistent else None) for b in r.best}


UNDAMAGED = {"monolith": (M3R0, M2R1), "range_fenn": (RANGE, RANGE), "colour_fenn": (COLOUR, COLOUR),
             "task": (TASK, TASK)}


@pytest.fixture
def store(tmp_path: Path) -> FileRunStore:
    s = FileRunStore(tmp_path / "runs" / "runs")
    write_run(s)
    return s


def _run_dir(store: FileRunStore) -> Path:
    return store.path(RUN)


def _kinds(r: Report) -> list[str]:
    return [w.what for w in r.warnings]


# ------------------------------------------------------------------------------------ baseline


def test_an_undamaged_finished_run_has_no_warnings(store: FileRunStore) -> None:
    r = _report(store)
    assert r.warnings == [] and r.status == "finished"
    assert _picks(r) == UNDAMAGED and r.nets == len(HAND_NETS)


# ------------------------------------------------------------------------------------ the log


def test_a_log_cut_in_its_data_is_named_with_what_was_lost(store: FileRunStore) -> None:
    seg = _run_dir(store) / "events-0001.mcap"
    blob = seg.read_bytes()
    seg.write_bytes(blob[: len(blob) // 2])
    (scan,) = scan_log(_run_dir(store))
    r = _report(store)
    torn = next(w for w in r.warnings if w.what == "log_truncated")
    assert torn.file == "events-0001.mcap"
    lost = scan.size - scan.valid_bytes
    assert lost > 0 and f"{lost:,} of its {scan.size:,} bytes" in torn.detail
    assert f"{scan.messages:,} events read" in torn.detail
    assert "the run may have more events than this report shows" in torn.detail
    # run_finished was in the lost part, and nobody holds the run: not "active", not "finished"
    assert r.status == "incomplete" and "run_incomplete" in _kinds(r)
    # the fitness table still has every row; the report keeps to the log and says so
    fit = next(w for w in r.warnings if w.file == "fitness-0001.bin")
    assert fit.what == "fitness_inconsistent" and "more than the log" in fit.detail
    assert _picks(r)["monolith"][0] == M3R0  # its curves are all in the half that survived


def test_a_log_cut_only_in_its_summary_lost_no_event(store: FileRunStore) -> None:
    seg = _run_dir(store) / "events-0001.mcap"
    blob = seg.read_bytes()
    seg.write_bytes(blob[:-10])
    r = _report(store)
    assert _kinds(r) == ["log_index_damaged"]
    (w,) = r.warnings
    assert w.file == "events-0001.mcap" and "every event in it was read" in w.detail
    assert r.status == "finished" and _picks(r) == UNDAMAGED


_KILLED_WRITER = """
import os, signal, sys
from angel.events import NetsChosen
from angel.store import FileRunStore
from tests.angel.report.conftest import HAND_NETS, RUN, chosen

run = FileRunStore(sys.argv[1]).create(RUN, "name: killed\\n")
run.log(NetsChosen(run_id=RUN, nets=[chosen(n) for n in HAND_NETS]))
run.flush()
print(os.getpid(), flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_writer_killed_with_sigkill_leaves_an_incomplete_run(tmp_path: Path) -> None:
    store = FileRunStore(tmp_path)
    p = subprocess.run([sys.executable, "-c", _KILLED_WRITER, str(tmp_path)], cwd=ROOT, capture_output=True,
                       check=False, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
    assert p.returncode == -signal.SIGKILL, p.stderr
    pid = int(p.stdout.split()[0])
    assert str(pid) in (tmp_path / RUN / "lock").read_text()  # the pid stays; its flock died with it
    r = _report(store)
    assert r.status == "incomplete", r.status_detail
    unfinished = next(w for w in r.warnings if w.what == "log_unfinished")
    assert unfinished.file == "events-0001.mcap" and "2 events read" in unfinished.detail
    incomplete = next(w for w in r.warnings if w.what == "run_incomplete")
    assert f"its last writer, pid {pid} on {socket.gethostname()}, is gone" in incomplete.detail
    assert f"{len(HAND_NETS)} of {len(HAND_NETS)} nets have no final result" in incomplete.detail


def test_a_run_stopped_without_run_finished_is_incomplete_not_active(tmp_path: Path) -> None:
    store = FileRunStore(tmp_path)
    write_run(store, finished=False)
    r = _report(store)
    assert r.status == "incomplete" and _kinds(r) == ["run_incomplete"]
    assert "the log ends without run_finished and no coordinator holds the run" in r.warnings[0].detail
    assert _picks(r) == UNDAMAGED


def test_a_run_being_written_is_active_not_truncated(tmp_path: Path) -> None:
    store = FileRunStore(tmp_path)
    run = store.create(RUN, "name: live\n")
    try:
        run.log(NetsChosen(run_id=RUN, nets=[chosen(n) for n in HAND_NETS]))
        run.flush()
        r = _report(store)
        assert r.status == "active" and f"being written by pid {os.getpid()}" in r.status_detail
        assert r.warnings == []  # its open last segment and views a step behind are no damage
        assert any(n.startswith("events-0001.mcap is being written") for n in r.notes)
        nets = tmp_path / RUN / "nets.jsonl"
        lines = nets.read_bytes().splitlines(keepends=True)
        nets.write_bytes(b"".join(lines[:2]) + lines[2][:9])  # a view behind the log: expected
        assert _report(store).warnings == []
        nets.write_bytes(b"".join([lines[1], lines[0], *lines[2:]]))  # a view that differs: damage
        (w,) = _report(store).warnings
        assert w.what == "nets_inconsistent" and "line 1 is net" in w.detail
    finally:
        run.close()


def test_a_live_writer_does_not_excuse_an_earlier_cut_segment(store: FileRunStore) -> None:
    run = store.open(RUN)  # a coordinator restarted: it writes events-0002.mcap
    try:
        seg = _run_dir(store) / "events-0001.mcap"
        seg.write_bytes(seg.read_bytes()[:20_000])  # into its data: run_finished is lost
        r = _report(store)
        assert r.status == "active" and "log_truncated" in _kinds(r)
        assert next(w for w in r.warnings if w.what == "log_truncated").file == "events-0001.mcap"
        assert not any(w.file == "events-0002.mcap" for w in r.warnings)
    finally:
        run.close()


def test_a_segment_repaired_on_reopen_is_a_note_not_a_warning(store: FileRunStore) -> None:
    seg = _run_dir(store) / "events-0001.mcap"
    blob = seg.read_bytes()
    seg.write_bytes(blob[: len(blob) // 2])
    store.open(RUN).close()  # recovery repairs the segment and rebuilds the views from the log
    r = _report(store)
    assert _kinds(r) == ["run_incomplete"]  # run_finished was in the part that was cut off
    assert any(n.startswith("events-0001.mcap was torn when a coordinator reopened the run") and
               "events kept" in n for n in r.notes)


# ------------------------------------------------------------------------------------ nets.jsonl


def test_nets_jsonl_cut_in_half_uses_the_logs_nets(store: FileRunStore) -> None:
    nets = _run_dir(store) / "nets.jsonl"
    blob = nets.read_bytes()
    nets.write_bytes(blob[: len(blob) // 2])
    r = _report(store)
    assert r.status == "finished" and r.nets == len(HAND_NETS)
    assert _picks(r) == UNDAMAGED
    (w,) = r.warnings
    assert w.what == "nets_inconsistent" and w.file == "nets.jsonl"
    assert w.detail.startswith(f"3 lines where the event log chose {len(HAND_NETS)} nets: it stops after 3 of them")
    assert "it ends with a partial line" in w.detail and "the report uses the log's nets" in w.detail


def _extra_line() -> bytes:
    extra = chosen(HAND_NETS[0]).model_copy(update={"net_id": "monolith/1924-9-11/lr0.002/r0"})
    return extra.model_dump_json().encode() + b"\n"


@pytest.mark.parametrize("damage, expected", [
    (lambda lines: [*lines, _extra_line()], "it has 1 net more than the log"),
    (lambda lines: [lines[0], lines[2], lines[1], *lines[3:]],
     f"line 2 is net {HAND_NETS[2].net_id!r} where the log's net 2 is {HAND_NETS[1].net_id!r}"),
    (lambda lines: [lines[0], b"{not json\n", *lines[2:]], "line 2 is not a chosen net"),
    (lambda lines: [lines[0], _extra_line(), *lines[2:]], "line 2 is net 'monolith/1924-9-11/lr0.002/r0'"),
], ids=["longer", "reordered", "garbage-line", "a-net-replaced"])
def test_nets_jsonl_that_differs_from_the_log(store: FileRunStore, damage, expected) -> None:  # type: ignore[no-untyped-def]
    nets = _run_dir(store) / "nets.jsonl"
    nets.write_bytes(b"".join(damage(nets.read_bytes().splitlines(keepends=True))))
    r = _report(store)
    (w,) = r.warnings
    assert w.what == "nets_inconsistent" and expected in w.detail, w.detail
    assert r.nets == len(HAND_NETS) and _picks(r) == UNDAMAGED


def test_nets_jsonl_missing(store: FileRunStore) -> None:
    (_run_dir(store) / "nets.jsonl").unlink()
    r = _report(store)
    (w,) = r.warnings
    assert w.detail == f"missing, but the event log chose {len(HAND_NETS)} nets; the report uses the log's nets"
    assert _picks(r) == UNDAMAGED


# ------------------------------------------------------------------------------------ fitness


def _flip_middle(path: Path) -> None:
    """Flip a bit in the payload of the 15th block (its rows): a checksum mismatch there."""
    end = read_fitness_segment(path).block_ends[14]
    blob = bytearray(path.read_bytes())
    blob[end - 1] ^= 0x01
    path.write_bytes(bytes(blob))


def _cut_half(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


@pytest.mark.parametrize("damage, what, words", [
    (_flip_middle, "fitness_damaged", "damaged (checksum mismatch in block at byte"),
    (_cut_half, "fitness_damaged", "damaged (torn block"),
    (Path.unlink, "fitness_inconsistent", "missing; the log has 28 fitness events for segment 1"),
], ids=["bit-flip", "cut", "missing"])
def test_a_damaged_fitness_segment_is_rebuilt_from_the_log(store: FileRunStore, damage, what, words) -> None:  # type: ignore[no-untyped-def]
    before = _report(store)
    damage(_run_dir(store) / "fitness-0001.bin")
    r = _report(store)
    (w,) = r.warnings
    assert (w.what, w.file) == (what, "fitness-0001.bin") and words in w.detail, w.detail
    assert "built from" in w.detail
    assert r.surfaces == before.surfaces and r.best == before.best and _picks(r) == UNDAMAGED


def test_a_fitness_segment_short_of_the_log(store: FileRunStore) -> None:
    path = _run_dir(store) / "fitness-0001.bin"
    before = _report(store)
    seg = read_fitness_segment(path)
    path.write_bytes(path.read_bytes()[: seg.block_ends[9]])  # a clean cut after 10 blocks: no torn block
    r = _report(store)
    (w,) = r.warnings
    assert w.what == "fitness_inconsistent" and w.detail.startswith("holds 10 of the log's 28 fitness events")
    assert r.best == before.best


# ------------------------------------------------------------------------------------ where they show


def test_the_warnings_come_first_in_json_html_terminal_and_cli(store: FileRunStore, tmp_path: Path) -> None:
    nets = _run_dir(store) / "nets.jsonl"
    nets.write_bytes(nets.read_bytes()[:-40])
    runs = store.root.parent
    report, files = make_report(runs, RUN, tmp_path / "out", pngs=False)
    assert _kinds(report) == ["nets_inconsistent"]
    saved = json.loads(files["report.json"].read_text())
    assert saved["warnings"][0]["what"] == "nets_inconsistent" and saved["warnings"][0]["file"] == "nets.jsonl"
    assert Report.model_validate(saved) == report
    page = files["report.html"].read_text()
    assert 'id="record-warnings"' in page and "nets.jsonl" in page
    assert page.index('id="record-warnings"') < page.index("<table>")  # above everything else
    console = Console(record=True, width=200)
    print_report(report, console)
    text = console.export_text()
    assert text.index("The run's record is incomplete or inconsistent (1 warning)") < text.index("Best nets")
    r = runner.invoke(app, [RUN, "--runs", str(runs), "--out", str(tmp_path / "cli"), "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["warnings"][0]["what"] == "nets_inconsistent"
    assert r.stderr.startswith("warning: nets.jsonl: ")

