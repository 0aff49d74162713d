"""Whether a run's record is whole: what the report could not read, and which view disagrees with
the log. Pure functions from what :func:`angel.report.data.read_run` read to warnings; nothing
here touches a file.

The event log is the truth; ``nets.jsonl`` and the fitness segments are views the writer derives
from it (see :mod:`angel.store`). So the report always uses the log's chosen nets and, for any
fitness segment that is damaged or disagrees with the log, the log's fitness events, and says so.
A report never presents a cut or inconsistent record as complete:

* a log segment that did not read to its end -> ``log_truncated`` (bytes unreadable after the last
  complete record, events read), ``log_unfinished`` (no end record, nothing unreadable: the writer
  was killed or the file cut at a record boundary) or ``log_index_damaged`` (every event read; only
  the summary after them is damaged);
* ``nets.jsonl`` shorter, longer, different, cut mid-line or missing -> ``nets_inconsistent``;
* a fitness segment damaged -> ``fitness_damaged``; short, long, different or missing ->
  ``fitness_inconsistent``;
* no ``run_finished`` and no live writer -> status ``incomplete`` and ``run_incomplete``.

**A live writer is not damage.** The run's ``lock`` file names the writer's pid
(:func:`angel.store._files.run_writer`). While that process lives, the last segment is open by
design: its missing end, a record half-written at its tail, and views a little behind the log
are what a run being written looks like, so they give a note ("being written"), not a warning,
and the status is ``active``. Damage anywhere else (an earlier segment, a view that is *ahead* of
or differs from the log) is warned about even then. A writer on another host cannot be checked
and counts as live; a dead pid (a coordinator killed with SIGKILL) does not.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

from angel.events import ChosenNet, SegmentRepair
from angel.report._common import ReportModel
from angel.store import RunStatus, SegmentScan
from angel.store._files import NETS_FILE, NetsView, RunWriter
from angel.store._fitness import FitnessSegment, fitness_name
from angel.store._log import segment_name

__all__ = ["RecordCheck", "RecordWarning", "WarningKind", "check_fitness", "check_log", "check_nets",
           "repair_notes", "run_status"]

WarningKind = Literal["log_truncated", "log_unfinished", "log_index_damaged", "nets_inconsistent",
                      "fitness_damaged", "fitness_inconsistent", "run_incomplete"]

_MAY_HAVE_MORE = "the run may have more events than this report shows"


class RecordWarning(ReportModel):
    """One way the run's record is incomplete or inconsistent: what, in which file, and detail."""

    what: WarningKind
    file: str | None = None  # a file in the run directory
    detail: str

    @property
    def text(self) -> str:
        return f"{self.file}: {self.detail}" if self.file else self.detail


@dataclass(frozen=True)
class RecordCheck:
    """The run's status as the record supports it, with the warnings and notes behind it."""

    status: str  # finished or failed (run_finished logged), active (a writer holds it), incomplete
    status_detail: str
    warnings: tuple[RecordWarning, ...] = ()
    notes: tuple[str, ...] = ()

    @classmethod
    def unchecked(cls, status: str) -> RecordCheck:
        return cls(status, "the record was not checked")


def _writer_text(w: RunWriter) -> str:
    who = f"pid {w.pid}" if w.pid is not None else "a writer whose pid the lock file does not say"
    return f"{who} on {w.host}" if w.host else who


def check_log(scans: Sequence[SegmentScan], live_segment: int | None = None,
              writer: RunWriter | None = None) -> tuple[list[RecordWarning], list[str]]:
    """Warnings for segments that did not read to their end, and notes; ``live_segment``: the
    segment a live writer is writing (its open end is no damage)."""
    warnings: list[RecordWarning] = []
    notes: list[str] = []
    for s in scans:
        if s.complete:
            continue
        name = s.path.name
        events = f"{s.messages:,} event{'s' if s.messages != 1 else ''}"
        if s.segment == live_segment:
            by = f" by {_writer_text(writer)}" if writer is not None else ""
            notes.append(f"{name} is being written{by}: the report shows the {events} logged so far")
            continue
        lost = max(0, s.size - s.valid_bytes)
        if s.data_end:
            warnings.append(RecordWarning(what="log_index_damaged", file=name, detail=(
                f"its summary (index) is damaged ({s.problem}; {lost:,} bytes after the data do not read), "
                f"but every event in it was read ({events})")))
        elif lost == 0:
            warnings.append(RecordWarning(what="log_unfinished", file=name, detail=(
                f"unfinished: {events} read and nothing unreadable after them, but no end record (the writer "
                f"was killed or the file was cut at a record boundary); {_MAY_HAVE_MORE}")))
        else:
            warnings.append(RecordWarning(what="log_truncated", file=name, detail=(
                f"cut short: {events} read, then {lost:,} of its {s.size:,} bytes do not read as a complete "
                f"record ({s.problem}); {_MAY_HAVE_MORE}")))
    return warnings, notes


def check_nets(view: NetsView, logged: Sequence[ChosenNet], *, live: bool = False) -> list[RecordWarning]:
    """A warning when ``nets.jsonl`` is not exactly the log's chosen nets. While a writer is live,
    a view that is a prefix of the log (a line or a few not written yet) is expected."""
    n_log = len(logged)
    nets = view.nets
    same = min(len(nets), n_log)
    first_diff = next((i for i in range(same) if nets[i] != logged[i]), None)
    if not view.exists and not n_log:
        return []
    if (view.exists and first_diff is None and view.bad_line is None and view.problem is None
            and len(nets) == n_log and view.lines == n_log and not view.partial_bytes):
        return []
    prefix = first_diff is None and view.bad_line is None and view.problem is None and len(nets) <= n_log
    if live and prefix and view.exists:
        return []
    chose = f"the event log chose {n_log:,} net{'s' if n_log != 1 else ''}"
    uses = "the report uses the log's nets"
    if not view.exists:
        return [RecordWarning(what="nets_inconsistent", file=NETS_FILE, detail=f"missing, but {chose}; {uses}")]
    parts: list[str] = []
    if view.bad_line is not None:
        parts.append(f"line {view.bad_line} is not a chosen net ({view.problem})")
    elif view.problem is not None:
        parts.append(f"unreadable ({view.problem})")
    if first_diff is not None:
        a, b = nets[first_diff], logged[first_diff]
        parts.append(f"line {first_diff + 1} is net {a.net_id!r} where the log's net {first_diff + 1} is {b.net_id!r}"
                     if a.net_id != b.net_id else
                     f"line {first_diff + 1} ({a.net_id}) differs from what the log says of that net")
    elif view.bad_line is None and view.problem is None:
        if len(nets) < n_log:
            parts.append(f"it stops after {len(nets):,} of them")
        elif len(nets) > n_log:
            parts.append(f"it has {len(nets) - n_log:,} net{'s' if len(nets) - n_log != 1 else ''} more than the "
                         "log (the log may be cut short)")
    if view.partial_bytes:
        parts.append(f"it ends with a partial line ({view.partial_bytes:,} bytes after the last newline)")
    lines = f"{view.lines:,} line{'s' if view.lines != 1 else ''}"
    return [RecordWarning(what="nets_inconsistent", file=NETS_FILE,
                          detail=f"{lines} where {chose}: {'; '.join(parts)}; {uses}")]


def check_fitness(views: Mapping[int, FitnessSegment], logged: Mapping[int, Sequence[int]],
                  live_segment: int | None = None) -> tuple[list[RecordWarning], set[int]]:
    """Compare each fitness segment (``views``: as read, by segment number) with the sequence
    numbers of the log's fitness events in the same segment (``logged``). Returns the warnings and
    the segments whose curves must come from the log. The live segment may lag the log silently."""
    warnings: list[RecordWarning] = []
    from_log: set[int] = set()
    for n in sorted(set(views) | set(logged)):
        seg = views.get(n)
        log = list(logged.get(n, ()))
        name = fitness_name(n)
        if n not in logged:
            assert seg is not None
            if seg.seqs:
                warnings.append(RecordWarning(what="fitness_inconsistent", file=name, detail=(
                    f"no event-log segment {segment_name(n)} beside it; its {len(seg.seqs):,} bundle epochs are "
                    "left out of the curves")))
            continue
        if seg is None:
            if log:
                from_log.add(n)
                warnings.append(RecordWarning(what="fitness_inconsistent", file=name, detail=(
                    f"missing; the log has {len(log):,} fitness events for segment {n}, and the curves are built "
                    "from them")))
            continue
        if seg.problem is None and seg.seqs == log:
            continue
        from_log.add(n)
        k = len(seg.seqs)
        if n == live_segment and seg.seqs == log[:k]:
            continue  # a writer appends the block after its event: the view catches up
        tail = f"the curves of segment {n} are built from the log's {len(log):,} fitness events"
        if seg.problem is not None:
            warnings.append(RecordWarning(what="fitness_damaged", file=name, detail=(
                f"damaged ({seg.problem}) after {k:,} bundle epochs; {tail}")))
        elif seg.seqs == log[:k]:
            warnings.append(RecordWarning(what="fitness_inconsistent", file=name, detail=(
                f"holds {k:,} of the log's {len(log):,} fitness events; {tail}")))
        elif log == seg.seqs[:len(log)]:
            warnings.append(RecordWarning(what="fitness_inconsistent", file=name, detail=(
                f"holds {k:,} fitness events, {k - len(log):,} more than the log (the log was cut short); the curves "
                f"show only the log's {len(log):,}")))
        else:
            i = next(i for i, (a, b) in enumerate(zip(seg.seqs, log)) if a != b)
            warnings.append(RecordWarning(what="fitness_inconsistent", file=name, detail=(
                f"its blocks do not match the log's fitness events (block {i + 1} is event {seg.seqs[i]} where the "
                f"log has {log[i]}); {tail}")))
    return warnings, from_log


def run_status(status: RunStatus, writer: RunWriter | None, *, checked: bool = True, unfinished: int = 0,
               nets: int = 0) -> tuple[str, str, list[RecordWarning]]:
    """(status, detail, warnings). ``finished`` (or ``failed``) needs a ``run_finished`` event;
    without one a run is ``active`` only while a writer holds it, else ``incomplete``. ``checked=False``: a store
    whose writer cannot be looked up (the log's word is all there is)."""
    if status is RunStatus.FINISHED:
        return "finished", "run_finished is logged", []
    if status.value == "failed":  # run_finished with outcome "failed": over, not cut short
        return "failed", "run_finished is logged: the run failed", []
    if not checked:
        return "active", "no run_finished event; whether a coordinator still writes it cannot be told for this store", []
    if writer is not None and writer.alive is not False:
        how = "" if writer.alive else " (on another host, or unreadable: not checked from here)"
        return "active", f"being written by {_writer_text(writer)}{how}", []
    gone = f" (its last writer, {_writer_text(writer)}, is gone)" if writer is not None else ""
    results = f"; {unfinished:,} of {nets:,} nets have no final result" if unfinished else ""
    return "incomplete", "no run_finished event and no coordinator holds the run", [RecordWarning(
        what="run_incomplete", detail=(
            f"incomplete: the log ends without run_finished and no coordinator holds the run{gone}; the coordinator "
            f"stopped or the log was cut{results}"))]


def repair_notes(repairs: Sequence[SegmentRepair]) -> list[str]:
    """What reopening the run repaired, as the log's ``run_resumed`` events say (history, not damage)."""
    out = []
    for r in repairs:
        dropped = (f"{r.dropped_bytes:,} bytes of unfinished record set aside in {r.file}.torn-tail"
                   if r.dropped_bytes else "nothing dropped")
        out.append(f"{r.file} was torn when a coordinator reopened the run ({r.reason}) and was repaired then: "
                   f"{r.kept_messages:,} events kept, {dropped}")
    return out
