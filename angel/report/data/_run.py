"""The run as read: its descriptor's stages (:func:`describe_stages`) and everything the report
reads from its record (:func:`read_run`, the report's only I/O: one pass over the event log that
folds the state, meters the work and takes the chosen nets, with the views checked against it).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from angel.events import ChosenNet, Event, Fitness, NetsChosen, NetStarted, RunResumed, SegmentRepair
from angel.exceptions import StoreError
from angel.pruning import PrunerConfig
from angel.report.data._throughput import MeasuredWork, _WorkMeter
from angel.report.integrity import (
    RecordCheck,
    check_fitness,
    check_log,
    check_nets,
    repair_notes,
    run_status,
)
from angel.store import FileRunStore, FitnessTable, RunState, RunStore, SegmentScan
from angel.store._files import NetsView
from angel.store._fitness import (
    FitnessSegment,
    FitnessSegmentBuilder,
    fitness_name,
    read_fitness_segment,
)
from angel.store._log import SegmentReader

__all__ = ["RunData", "RunInfo", "StageInfo", "describe_stages", "read_run"]


@dataclass(frozen=True)
class StageInfo:
    """What the report needs of a descriptor's stage."""

    name: str
    kind: str  # fenn, tasknet, monolith, plain; "?" when the descriptor could not be read
    data: str
    n_test: int | None  # test exemplars of its data set
    winners_by: str  # best or consistent
    fenns: tuple[str, ...] = ()  # a Task Net's fenn stages (reused FeNNs are not stages here)
    additional_inputs: int | None = 0  # a Task Net's raw input columns (None: unknown)
    order: int = 0
    precision: str = "fp32"  # train.precision and train.engine: how its bundles trained
    engine: str = "auto"
    max_epochs: int | None = None  # train.max_epochs (None: unknown)
    pruner: str = "none"  # pruner.kind
    pruner_config: PrunerConfig | None = None  # with its defaults filled in (None: the descriptor did not load)
    shadow: bool = False  # pruner.shadow: judged, nothing pruned
    loss: str = "sse"  # train.loss: what its errors are (sse, or cross_entropy)
    optimizer: str = "sgd"  # train.optimizer (adam has no momentum)


@dataclass(frozen=True)
class RunInfo:
    """A descriptor as the report reads it: its name and stages, or why it could not be read."""

    name: str | None
    stages: dict[str, StageInfo]
    problem: str | None = None

    def stage(self, name: str) -> StageInfo:
        return self.stages.get(name) or StageInfo(name, "?", "?", None, "consistent", order=len(self.stages))


def describe_stages(text: str, base_dir: str | Path | None = None) -> RunInfo:
    """Read descriptor text: with :func:`angel.descriptor.loads` where it validates (data files
    resolve against ``base_dir``), else what the YAML itself says, with the reason."""
    from angel.descriptor import TaskNetStage, loads
    from angel.exceptions import DescriptorError

    try:
        loaded = loads(text, base_dir=base_dir)
    except DescriptorError as e:
        return _from_yaml(text, "; ".join(str(p) for p in e.problems[:3]) or str(e))
    stages = {}
    for i, name in enumerate(loaded.order):
        stage = loaded.stage(name)
        extra: int | None = 0
        fenns: tuple[str, ...] = ()
        if isinstance(stage, TaskNetStage):
            fenns = tuple(s.stage for s in loaded.fenn_sources(name) if s.stage is not None)
            extra = sum(m.width for m in loaded.raw_inputs(name))
        stages[name] = StageInfo(name, stage.kind, stage.data, loaded.stage_data(name).n_test, stage.winners.by,
                                 fenns, extra, i, stage.train.precision, stage.train.engine, stage.train.max_epochs,
                                 stage.pruner.kind, stage.pruner_config(loaded.descriptor.seed), stage.pruner.shadow,
                                 stage.train.loss, stage.train.optimizer)
    return RunInfo(loaded.descriptor.name, stages)


def _from_yaml(text: str, problem: str) -> RunInfo:
    import yaml  # type: ignore[import-untyped,unused-ignore]  # no stubs installed

    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError:
        doc = None
    if not isinstance(doc, dict):
        return RunInfo(None, {}, problem)
    data: dict[str, Any] = doc["data"] if isinstance(doc.get("data"), dict) else {}
    stages: dict[str, StageInfo] = {}
    raw: dict[str, Any] = doc["stages"] if isinstance(doc.get("stages"), dict) else {}
    for i, (name, s) in enumerate(raw.items()):
        if not isinstance(s, dict):
            continue
        d = str(s.get("data", "?"))
        gen = data.get(d, {}).get("generate") if isinstance(data.get(d), dict) else None
        n_test = gen.get("exemplars", 1000) if isinstance(gen, dict) else None
        winners: dict[str, Any] = s["winners"] if isinstance(s.get("winners"), dict) else {}
        fenns = tuple(f for f in s.get("fenns", []) if isinstance(f, str)) if isinstance(s.get("fenns"), list) else ()
        train: dict[str, Any] = s["train"] if isinstance(s.get("train"), dict) else {}
        stages[str(name)] = StageInfo(str(name), str(s.get("kind", "?")), d,
                                      n_test if isinstance(n_test, int) else None,
                                      str(winners.get("by", "consistent")), fenns, None, i,
                                      str(train.get("precision", "fp32")), str(train.get("engine", "auto")),
                                      train["max_epochs"] if isinstance(train.get("max_epochs"), int) else None,
                                      _pruner_kind(s.get("pruner")), loss=str(train.get("loss", "sse")),
                                      optimizer=str(train.get("optimizer", "sgd")))
    title = doc.get("name")
    return RunInfo(title if isinstance(title, str) else None, stages, problem)


def _pruner_kind(raw: Any) -> str:
    kind = raw.get("kind") if isinstance(raw, dict) else raw
    return kind if isinstance(kind, str) else "none"


@dataclass(frozen=True)
class RunData:
    """Everything the report reads from a run, read once. ``nets``: as the log chose them;
    ``check``: the status the record supports and what is wrong with it."""

    run_id: str
    descriptor: str
    nets: list[ChosenNet]
    fitness: FitnessTable
    state: RunState
    work: MeasuredWork
    base_dir: Path | None = None
    check: RecordCheck | None = None
    constant_sse: dict[str, float] = field(default_factory=dict)  # net -> chance level, where logged


class _LogPass:
    """One pass over the log: folds the state, meters the work, collects what the views derive."""

    def __init__(self) -> None:
        self.state = RunState()
        self.meter = _WorkMeter({})
        self.chosen: list[ChosenNet] = []
        self.repairs: list[SegmentRepair] = []
        self.fitness_seqs: dict[int, list[int]] = {}
        self.constant_sse: dict[str, float] = {}  # net -> its data's chance level (net_started)

    def feed(self, event: Event, segment: int = 0, sequence: int = 0) -> None:
        self.state.apply(event)
        self.meter.feed(event)
        if isinstance(event, Fitness):
            self.fitness_seqs.setdefault(segment, []).append(sequence)
        elif isinstance(event, NetsChosen):
            self.chosen.extend(event.nets)
        elif isinstance(event, RunResumed):
            self.repairs.extend(event.repaired)
        elif isinstance(event, NetStarted) and event.constant_sse is not None:
            for n in event.net_ids:
                self.constant_sse[n] = event.constant_sse

    def unfinished(self) -> int:
        return len(self.state.pending()) + len(self.state.running())


def read_run(store: RunStore, run_id: str, base_dir: str | Path | None = None) -> RunData:
    """Read a run: one pass over its log folds the state, meters the work done and takes the
    chosen nets; the views are checked against it (see :mod:`angel.report.integrity`)."""
    base = None if base_dir is None else Path(base_dir)
    if isinstance(store, FileRunStore):
        return _read_files(store, run_id, base)
    try:  # any other store: its views as it gives them, its log through replay
        nets = store.nets(run_id)
        view = NetsView(True, nets, len(nets))
    except StoreError as e:
        view = NetsView(True, [], 0, problem=e.reason)
    fitness = store.fitness(run_id)
    log = _LogPass()
    for event in store.replay(run_id):
        log.feed(event)
    status, detail, warnings = run_status(log.state.status, None, checked=False)
    warnings = check_nets(view, log.chosen) + warnings
    check = RecordCheck(status, detail, tuple(warnings), tuple(repair_notes(log.repairs)))
    return RunData(run_id, store.descriptor(run_id), log.chosen, fitness, log.state, log.meter.result(), base, check,
                   log.constant_sse)


def _read_files(store: FileRunStore, run_id: str, base_dir: Path | None) -> RunData:
    writer = store.writer(run_id)
    live = writer is not None and writer.alive is not False
    # the views first, then the log: the writer writes each event before the views derived from
    # it, so views read before the log are never ahead of it (a live run's only lag behind)
    view = store.nets_view(run_id)
    fit_views = {n: read_fitness_segment(p) for n, p in store.fitness_files(run_id)}
    log = _LogPass()
    scans: list[SegmentScan] = []
    files = store.log_files(run_id)
    for n, path in files:
        log.fitness_seqs.setdefault(n, [])
        reader = SegmentReader(path, n)
        for rec in reader:
            log.feed(rec.event, n, rec.sequence)
        assert reader.scan is not None
        scans.append(reader.scan)
    live_segment = files[-1][0] if live and files else None
    warnings, notes = check_log(scans, live_segment, writer)
    warnings += check_nets(view, log.chosen, live=live)
    fit_warnings, from_log = check_fitness(fit_views, log.fitness_seqs, live_segment)
    warnings += fit_warnings
    segs: list[FitnessSegment] = []
    for n, path in files:
        if n in from_log:
            segs.append(_fitness_from_log(path, n, log.fitness_seqs[n]))
        elif n in fit_views:
            segs.append(fit_views[n])
    status, detail, status_warnings = run_status(log.state.status, writer, unfinished=log.unfinished(),
                                                 nets=len(log.state.nets))
    check = RecordCheck(status, detail, tuple(warnings + status_warnings), tuple(notes + repair_notes(log.repairs)))
    return RunData(run_id, store.descriptor(run_id), log.chosen, FitnessTable.from_segments(segs), log.state,
                   log.meter.result(), base_dir, check, log.constant_sse)


def _fitness_from_log(path: Path, segment: int, seqs: Sequence[int]) -> FitnessSegment:
    """A fitness segment rebuilt from the log's fitness events (those of the first pass: a live
    writer may have logged more since)."""
    wanted = set(seqs)
    last = max(seqs, default=0)
    out = FitnessSegmentBuilder(path.with_name(fitness_name(segment)))
    for rec in SegmentReader(path, segment):
        if rec.sequence > last:
            break
        e = rec.event
        if isinstance(e, Fitness) and rec.sequence in wanted:
            out.append(rec.sequence, e.net_ids, e.epochs, e.train_error, e.test_error, e.weight_adjustments,
                       e.validation_error, e.curves)
    return out.segment()
