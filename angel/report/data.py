"""The report's data: pure functions from a run's record to pydantic objects. Nothing here draws.

:func:`read_run` is the only I/O: it reads a run from a :class:`~angel.store.RunStore` (descriptor,
chosen nets, fitness table, and one pass over the event log that folds the state and meters the
work done). :func:`build_report` turns that into a :class:`Report`; each part is its own function,
tested on its own:

* :func:`fitness_surfaces` -- per stage and (extra hidden layers, learning rate, momentum, FeNN
  inputs): relative summed test error over hidden units x epochs, as the thesis's Figure 4, with
  the mean and spread across repeats, the training error beside it (over-training shows as test
  error rising while training error falls), and the best cells marked;
* :func:`best_nets` -- per stage, the best single net and the *consistently* good architecture
  (lowest mean best test error across repeats, as the thesis chose 9 hidden units over 12), with
  their weight adjustments to peak;
* :func:`cost_tables` -- per experiment (a Task Net stage with its FeNN stages, against a
  monolith): weight adjustments to peak, MAMMOTH = slowest FeNN + Task Net, and Figure 46's time
  to train 25 nets of each at a throughput, with an optional data-gathering overhead;
* :func:`measure_throughput` -- weight adjustments performed per hour of worker time, from the
  event log's timestamps;
* :func:`closed_loop` -- the closed-loop driving table (7.6.2.9.2) from an experiment's JSON.

**The record as read.** The event log is the truth; ``nets.jsonl`` and the fitness segments are
views of it. :func:`read_run` takes the chosen nets from the log's ``nets_chosen`` events, and a
fitness segment's curves from the log's ``fitness`` events wherever that segment is damaged or
disagrees with the log; it checks every file (:mod:`angel.report.integrity`), and the report
carries what it found as ``warnings`` and a ``status`` the record supports: ``finished`` only with
``run_finished`` logged, ``active`` only while a writer holds the run, else ``incomplete``.

**Relative error.** Test error is the summed squared output error over the test set (SSE, as
the Trainer reports it). The surfaces show ``SSE / (test exemplars x output units)``: the mean
squared error of one output unit on one exemplar. That divisor is one constant per stage, so the
ranking of nets and cells is the ranking by SSE, and stages of different data sizes compare.
(The other choice, dividing by each net's error at epoch 0, would rescale every net by its own
initial weights, and could reorder the nets.) When the descriptor cannot be read the number of
test exemplars is unknown and the surfaces show plain SSE (``relative_to = "none"``).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from angel.events import (
    ChosenNet,
    Event,
    Fitness,
    NetCheckpointed,
    NetDiverged,
    NetFailed,
    NetFinished,
    NetMoved,
    NetsChosen,
    NetStarted,
    NetStopped,
    RunResumed,
    SegmentRepair,
)
from angel.exceptions import StoreError
from angel.ranking import Point, Repeat, rank, score, status_value
from angel.report._common import NETWORKS, ReportModel, Savings, time_savings
from angel.report.integrity import (
    RecordCheck,
    RecordWarning,
    check_fitness,
    check_log,
    check_nets,
    repair_notes,
    run_status,
)
from angel.report.thesis import (
    THESIS_THROUGHPUT,
    ThesisDrive,
    ThesisExperiment,
    ThesisStage,
    thesis_drive,
    thesis_experiment,
    thesis_stages,
)
from angel.store import FileRunStore, FitnessTable, NetCurve, RunState, RunStore, SegmentScan
from angel.store._files import NetsView
from angel.store._fitness import (
    FitnessSegment,
    FitnessSegmentBuilder,
    fitness_name,
    read_fitness_segment,
)
from angel.store._log import SegmentReader
from mammoth_core.accounting import connections, mammoth_cost, weight_adjustments
from mammoth_core.exceptions import SpecError
from mammoth_core.spec import MLPSpec

__all__ = [
    "RELATIVE_TO", "StageInfo", "RunInfo", "RunData", "NetView", "BestCell", "MeanCell", "FitnessSurface",
    "NetPick", "PointRow", "StageBest", "CostRow", "CostTable", "MeasuredWork", "Throughput", "DriveRow",
    "ZRow", "ClosedLoop", "Report", "describe_stages", "read_run", "net_views", "fitness_surfaces",
    "best_nets", "cost_tables", "measure_throughput", "resolve_throughput", "closed_loop", "build_report",
    "Savings", "time_savings", "NETWORKS", "StageRow", "find_run", "submitted_base_dir", "pick_inputs",
    "RecordCheck", "RecordWarning",
]

F64 = npt.NDArray[np.float64]
RELATIVE_TO = "test exemplars x output units"
_REPEAT = re.compile(r"/r(\d+)$")


# ================================================================================================
# the run as read
# ================================================================================================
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
                                 fenns, extra, i)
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
        stages[str(name)] = StageInfo(str(name), str(s.get("kind", "?")), d,
                                      n_test if isinstance(n_test, int) else None,
                                      str(winners.get("by", "consistent")), fenns, None, i)
    title = doc.get("name")
    return RunInfo(title if isinstance(title, str) else None, stages, problem)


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


class _LogPass:
    """One pass over the log: folds the state, meters the work, collects what the views derive."""

    def __init__(self) -> None:
        self.state = RunState()
        self.meter = _WorkMeter({})
        self.chosen: list[ChosenNet] = []
        self.repairs: list[SegmentRepair] = []
        self.fitness_seqs: dict[int, list[int]] = {}

    def feed(self, event: Event, segment: int = 0, sequence: int = 0) -> None:
        self.state.apply(event)
        self.meter.feed(event)
        if isinstance(event, Fitness):
            self.fitness_seqs.setdefault(segment, []).append(sequence)
        elif isinstance(event, NetsChosen):
            self.chosen.extend(event.nets)
        elif isinstance(event, RunResumed):
            self.repairs.extend(event.repaired)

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
    return RunData(run_id, store.descriptor(run_id), log.chosen, fitness, log.state, log.meter.result(), base, check)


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
                   log.meter.result(), base_dir, check)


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
            out.append(rec.sequence, e.net_ids, e.epochs, e.train_error, e.test_error, e.weight_adjustments)
    return out.segment()


# ================================================================================================
# nets
# ================================================================================================
@dataclass(frozen=True)
class NetView:
    """One chosen net with its curve and how it ended."""

    net_id: str
    stage: str
    layers: tuple[int, ...]
    seed: int
    repeat: int | None
    learning_rate: float | None
    momentum: float | None
    parents: tuple[str, ...]
    phase: str
    outcome: str | None
    epochs: int
    curve: NetCurve | None = field(default=None, repr=False)
    # a Task Net's FeNN winners as its choice names them: (source, rank, net id, layers)
    winners: tuple[tuple[str, int, str, tuple[int, ...]], ...] = ()

    @property
    def hidden(self) -> int:
        """First hidden layer's units (0 for a net without one)."""
        return self.layers[1] if len(self.layers) > 2 else 0

    @property
    def extra(self) -> tuple[int, ...]:
        """Hidden layers after the first."""
        return self.layers[2:-1]

    @property
    def connections(self) -> int:
        return connections(self.layers)

    def best(self) -> tuple[int, float] | None:
        """(epoch, test error) of its lowest test error."""
        return self.curve.best() if self.curve is not None else None

    def rank_value(self) -> float | None:
        """What it ranks on (:mod:`angel.ranking`, rule 1): its best test error; infinite when it
        failed, diverged, was killed or ended never evaluated; None (not counted) while it waits
        or trains without a test error yet (one training counts with its best so far)."""
        b = self.best()
        return status_value(None if b is None else b[1], self.outcome or self.phase)

    def score(self) -> float:
        """Its best test error, infinite when it failed or was never evaluated (as the NetMaker ranks)."""
        v = self.rank_value()
        return math.inf if v is None else v

    def train_at(self, epoch: int) -> float | None:
        if self.curve is None:
            return None
        i = np.searchsorted(self.curve.epochs, epoch)
        if i < len(self.curve.epochs) and self.curve.epochs[i] == epoch and math.isfinite(self.curve.train_error[i]):
            return float(self.curve.train_error[i])
        return None


def _float(x: object) -> float | None:
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) else None


def net_views(nets: Sequence[ChosenNet], fitness: FitnessTable, state: RunState) -> list[NetView]:
    """Every chosen net, in the order chosen, with its curve (None when it reported nothing)."""
    have = set(fitness.net_ids)
    out = []
    for c in nets:
        hp = c.hyperparameters
        stage = hp.get("stage_name")
        choice: dict[str, Any] = {}
        if isinstance(hp.get("choice"), str):
            try:
                parsed = json.loads(str(hp["choice"]))
                choice = parsed if isinstance(parsed, dict) else {}
            except ValueError:
                choice = {}
        name = str(stage) if isinstance(stage, str) else str(choice.get("stage") or c.net_id.split("/")[0])
        repeat = choice.get("repeat")
        if not isinstance(repeat, int):
            m = _REPEAT.search(c.net_id)
            repeat = int(m.group(1)) if m else None
        rec = state.nets.get(c.net_id)
        winners = choice.get("winners")
        out.append(NetView(
            net_id=c.net_id, stage=name, layers=tuple(c.spec.layers), seed=c.seed, repeat=repeat,
            learning_rate=_float(hp.get("learning_rate", choice.get("lr"))),
            momentum=_float(hp.get("momentum", choice.get("m"))), parents=tuple(c.parents),
            phase=rec.phase.value if rec is not None else "chosen",
            outcome=rec.outcome if rec is not None else None, epochs=rec.epoch if rec is not None else 0,
            curve=fitness.curve(c.net_id) if c.net_id in have else None,
            winners=_winners(winners) if isinstance(winners, list) else (),
        ))
    return out


def _winners(raw: list[Any]) -> tuple[tuple[str, int, str, tuple[int, ...]], ...]:
    """A choice's ``winners`` (``[[source, rank, net id, layers], ...]``); () where it is not that."""
    out = []
    for w in raw:
        if not (isinstance(w, list) and len(w) == 4 and isinstance(w[0], str) and isinstance(w[1], int)
                and isinstance(w[2], str) and isinstance(w[3], list) and all(isinstance(n, int) for n in w[3])):
            return ()
        out.append((w[0], w[1], w[2], tuple(w[3])))
    return tuple(out)


# ================================================================================================
# fitness surfaces
# ================================================================================================
class BestCell(ReportModel):
    """The lowest test error of any single net at any epoch."""

    hidden: int
    epoch: int
    test_error: float  # SSE
    relative_test_error: float
    relative_train_error: float | None
    net_id: str
    seed: int
    repeat: int | None


class MeanCell(ReportModel):
    """The (hidden units, epoch) whose mean test error across repeats is lowest, of the cells
    every repeat of that size reached (so a mean of the lucky survivors does not win)."""

    hidden: int
    epoch: int
    mean_test: float  # relative
    std_test: float | None  # sample standard deviation across repeats; None for one repeat
    mean_train: float | None
    n: int


class FitnessSurface(ReportModel):
    """Relative summed test (and training) error over hidden units x epochs for one stage and one
    combination of extra hidden layers, learning rate, momentum and FeNN inputs.

    ``mean_test``/``std_test``/``mean_train``/``n`` are ``[hidden index][epoch index]``; ``None`` where no net of that
    size was evaluated at that epoch (``std``: fewer than two). Epochs are those at which some
    net's test error was evaluated.
    """

    slug: str  # file-name-safe: surface-<slug>.csv / .png
    stage: str
    kind: str
    data: str
    label: str
    extra_layers: list[int]
    learning_rate: float | None
    momentum: float | None
    inputs: int
    outputs: int
    parents: list[str]
    relative_to: Literal["test exemplars x output units", "none"]
    divisor: float  # SSE / divisor is what is shown
    z_label: str
    hidden: list[int]
    epochs: list[int]
    repeats: list[int]  # nets of each hidden size with a curve
    mean_test: list[list[float | None]]
    std_test: list[list[float | None]]
    mean_train: list[list[float | None]]
    n: list[list[int]]
    best_cell: BestCell | None
    best_mean_cell: MeanCell | None

    def csv_rows(self) -> Iterable[tuple[int, int, float | None, float | None, float | None, int]]:
        """(hidden, epoch, mean_test, std_test, mean_train, n) for every cell with data."""
        for i, h in enumerate(self.hidden):
            for j, e in enumerate(self.epochs):
                if self.n[i][j]:
                    yield h, e, self.mean_test[i][j], self.std_test[i][j], self.mean_train[i][j], self.n[i][j]


def _cells(a: F64) -> list[list[float | None]]:
    return [[None if not math.isfinite(x) else float(x) for x in row] for row in a.tolist()]


def _stats(values: F64) -> tuple[F64, F64, npt.NDArray[np.int64]]:
    """Mean, sample std (NaN below two) and count over axis 0, ignoring NaN (without numpy's
    empty-slice warnings)."""
    ok = np.isfinite(values)
    n = ok.sum(axis=0)
    filled = np.where(ok, values, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, filled.sum(axis=0) / np.maximum(n, 1), np.nan)
        dev = np.where(ok, values - mean, 0.0)
        var = np.where(n > 1, (dev**2).sum(axis=0) / np.maximum(n - 1, 1), np.nan)
    return mean, np.sqrt(var), n.astype(np.int64)


def _fmt(x: float | None) -> str:
    if x is None:
        return "?"
    return f"{x:g}"


def _group_key(v: NetView) -> tuple[object, ...]:
    return (v.extra, v.learning_rate, v.momentum, v.parents, v.layers[0], v.layers[-1])


def fitness_surfaces(views: Sequence[NetView], info: RunInfo) -> list[FitnessSurface]:
    """One surface per stage and (extra layers, learning rate, momentum, FeNN inputs), stages in
    descriptor order."""
    by_stage: dict[str, list[NetView]] = {}
    for v in views:
        if v.curve is not None and len(v.curve.epochs):
            by_stage.setdefault(v.stage, []).append(v)
    out = []
    for stage in sorted(by_stage, key=lambda s: (info.stage(s).order, s)):
        groups: dict[tuple[object, ...], list[NetView]] = {}
        for v in by_stage[stage]:
            groups.setdefault(_group_key(v), []).append(v)
        keys = list(groups)
        several = {
            "extra": len({k[0] for k in keys}) > 1, "lr": len({k[1] for k in keys}) > 1,
            "m": len({k[2] for k in keys}) > 1, "parents": len({(k[3], k[4]) for k in keys}) > 1,
        }
        parent_index = {p: i for i, p in enumerate(dict.fromkeys((k[3], k[4]) for k in keys))}
        for key in keys:
            out.append(_surface(stage, groups[key], info.stage(stage), several, parent_index[(key[3], key[4])]))
    return out


def _surface(stage: str, nets: list[NetView], si: StageInfo, several: Mapping[str, bool],
             parent_no: int) -> FitnessSurface:
    first = nets[0]
    outputs = first.layers[-1]
    divisor = float(si.n_test * outputs) if si.n_test else 1.0
    relative_to: Literal["test exemplars x output units", "none"] = (
        "test exemplars x output units" if si.n_test else "none")
    slug, label = stage, f"{stage} ({si.kind} on {si.data})"
    if several["parents"]:
        slug += f"-w{parent_no}"
        label += f", Task Net inputs {first.layers[0]} from {' + '.join(first.parents) or 'raw inputs'}"
    if first.extra or several["extra"]:
        slug += "-x" + ("-".join(map(str, first.extra)) or "0")
        label += f", extra hidden layers {list(first.extra)}"
    if several["lr"]:
        slug += f"-lr{_fmt(first.learning_rate)}"
    if several["m"]:
        slug += f"-m{_fmt(first.momentum)}"
    label += f", learning rate {_fmt(first.learning_rate)}, momentum {_fmt(first.momentum)}"

    hidden = sorted({v.hidden for v in nets})
    evaluated = [v.curve.epochs[np.isfinite(v.curve.test_error)] for v in nets if v.curve is not None]
    epochs = np.unique(np.concatenate(evaluated)) if evaluated else np.empty(0, np.int32)
    shape = (len(hidden), len(epochs))
    mean_test, std_test, mean_train = (np.full(shape, np.nan) for _ in range(3))
    count = np.zeros(shape, np.int64)
    repeats = []
    for i, h in enumerate(hidden):
        members = [v for v in nets if v.hidden == h]
        repeats.append(len(members))
        test = np.full((len(members), len(epochs)), np.nan)
        train = np.full_like(test, np.nan)
        for k, v in enumerate(members):
            assert v.curve is not None
            pos = np.searchsorted(epochs, v.curve.epochs)
            hit = (pos < len(epochs)) & (epochs[np.minimum(pos, len(epochs) - 1)] == v.curve.epochs)
            test[k, pos[hit]] = v.curve.test_error[hit] / divisor
            train[k, pos[hit]] = v.curve.train_error[hit] / divisor
        mean_test[i], std_test[i], count[i] = _stats(test)
        mean_train[i] = _stats(train)[0]

    best_cell = None
    ranked = [(v.best(), v) for v in nets]
    scored = [(b, v) for b, v in ranked if b is not None and math.isfinite(b[1])]
    if scored:
        (epoch, err), v = min(scored, key=lambda t: (t[0][1], t[1].connections, t[1].repeat or 0, t[1].net_id))
        tr = v.train_at(epoch)
        best_cell = BestCell(hidden=v.hidden, epoch=epoch, test_error=err, relative_test_error=err / divisor,
                             relative_train_error=None if tr is None else tr / divisor, net_id=v.net_id,
                             seed=v.seed, repeat=v.repeat)
    best_mean = None
    full = count == np.asarray(repeats, np.int64)[:, None]
    candidates = np.where(full & np.isfinite(mean_test), mean_test, np.inf)
    if candidates.size and np.isfinite(candidates).any():
        i, j = (int(x) for x in np.unravel_index(int(np.argmin(candidates)), candidates.shape))
        best_mean = MeanCell(hidden=hidden[i], epoch=int(epochs[j]), mean_test=float(mean_test[i, j]),
                             std_test=None if not math.isfinite(std_test[i, j]) else float(std_test[i, j]),
                             mean_train=None if not math.isfinite(mean_train[i, j]) else float(mean_train[i, j]),
                             n=int(count[i, j]))
    z_label = ("relative summed test error (SSE / (test exemplars x outputs))" if si.n_test
               else "summed squared test error (SSE)")
    return FitnessSurface(
        slug=slug, stage=stage, kind=si.kind, data=si.data, label=label, extra_layers=list(first.extra),
        learning_rate=first.learning_rate, momentum=first.momentum, inputs=first.layers[0], outputs=outputs,
        parents=list(first.parents), relative_to=relative_to, divisor=divisor, z_label=z_label, hidden=hidden,
        epochs=[int(e) for e in epochs], repeats=repeats, mean_test=_cells(mean_test), std_test=_cells(std_test),
        mean_train=_cells(mean_train), n=count.tolist(),
        best_cell=best_cell, best_mean_cell=best_mean,
    )


# ================================================================================================
# best nets
# ================================================================================================
class NetPick(ReportModel):
    """A net picked from a stage, with its cost to peak (connections x best epoch)."""

    net_id: str
    net: str
    hidden: int
    extra_layers: list[int]
    seed: int
    repeat: int | None
    learning_rate: float | None
    momentum: float | None
    parents: list[str]
    outcome: str | None
    epochs: int  # trained
    best_epoch: int | None
    best_test_error: float | None  # SSE
    relative_best_test_error: float | None
    train_error_at_best: float | None  # SSE
    connections: int
    weight_adjustments_to_peak: int | None


class PointRow(ReportModel):
    """One point of a stage's space (layers, learning rate, momentum, FeNN inputs) across repeats."""

    net: str
    hidden: int
    extra_layers: list[int]
    learning_rate: float | None
    momentum: float | None
    parents: list[str]
    nets: int  # repeats counted: every one with a result or a test error so far (angel.ranking)
    failed: int  # repeats that failed, diverged, were killed or never evaluated: they count as infinite
    mean_best_test_error: float | None  # None when a repeat failed (infinite mean)
    std_best_test_error: float | None
    min_best_test_error: float | None
    mean_best_epoch: float | None
    relative_mean_best_test_error: float | None
    connections: int


class StageBest(ReportModel):
    """A stage's best net, its consistently good architecture and that architecture's best repeat."""

    stage: str
    kind: str
    data: str
    winners_by: str
    nets: int
    divisor: float
    best: NetPick | None
    consistent: NetPick | None  # the best repeat of the consistent point
    consistent_point: PointRow | None
    chosen: NetPick | None  # best or consistent, as the stage's winners.by says
    points: list[PointRow]
    thesis: ThesisStage | None = None


def _pick(v: NetView, divisor: float) -> NetPick:
    b = v.best()
    epoch, err = (b if b is not None and math.isfinite(b[1]) else (None, None))
    tr = v.train_at(epoch) if epoch is not None else None
    return NetPick(
        net_id=v.net_id, net="-".join(map(str, v.layers)), hidden=v.hidden, extra_layers=list(v.extra), seed=v.seed,
        repeat=v.repeat, learning_rate=v.learning_rate, momentum=v.momentum, parents=list(v.parents),
        outcome=v.outcome or v.phase, epochs=v.epochs, best_epoch=epoch, best_test_error=err,
        relative_best_test_error=None if err is None else err / divisor, train_error_at_best=tr,
        connections=v.connections,
        weight_adjustments_to_peak=None if epoch is None else weight_adjustments(v.layers, epoch),
    )


def _num(x: float | None) -> float:
    return math.inf if x is None else x


def _point_order(v: NetView) -> tuple[object, ...]:
    """The canonical order of a net's point, as the NetMaker's (:class:`~angel.netmaker.NetChoice`):
    layers, learning rate, momentum, FeNN winners (by source, rank, net id, layers)."""
    winners = v.winners or tuple(("", 0, p, ()) for p in v.parents)
    return (v.layers, _num(v.learning_rate), _num(v.momentum), winners)


def _score_point(members: Sequence[NetView]) -> Point[NetView] | None:
    repeats = []
    for i, v in enumerate(members):
        value = v.rank_value()
        if value is not None:
            repeats.append(Repeat(v.repeat if v.repeat is not None else i, value, v))
    return score(_point_order(members[0]), members[0].connections, repeats)


def _point_row(p: Point[NetView], divisor: float) -> PointRow:
    m0 = p.repeats[0].net
    finite = [r.value for r in p.finite]
    failed = p.failed
    mean = None if failed else p.mean
    epochs = [b[0] for r in p.finite if (b := r.net.best()) is not None]
    return PointRow(
        net="-".join(map(str, m0.layers)), hidden=m0.hidden, extra_layers=list(m0.extra),
        learning_rate=m0.learning_rate, momentum=m0.momentum, parents=list(m0.parents), nets=len(p.repeats),
        failed=failed, mean_best_test_error=mean,
        std_best_test_error=float(np.std(finite, ddof=1)) if len(finite) > 1 and not failed else None,
        min_best_test_error=p.best, mean_best_epoch=math.fsum(epochs) / len(epochs) if epochs else None,
        relative_mean_best_test_error=None if mean is None else mean / divisor, connections=m0.connections,
    )


def best_nets(views: Sequence[NetView], info: RunInfo, descriptor_name: str | None = None) -> list[StageBest]:
    """Per stage (descriptor order): the best net, the consistent point and its best repeat.

    Ranked by :mod:`angel.ranking`, as the NetMaker ranks its winners, on each net's best test
    error: ``best`` by a point's best repeat, ``consistent`` by the mean over its repeats (a
    failed, diverged or killed repeat, or one that ended never evaluated, counting as infinitely
    bad; one not evaluated yet left out); ties to the better best repeat (``consistent``), fewer
    connections, then canonical order. A point's net is its best repeat. ``points`` lists every
    ranked point by hidden units.
    """
    refs = thesis_stages(descriptor_name)
    by_stage: dict[str, list[NetView]] = {}
    for v in views:
        by_stage.setdefault(v.stage, []).append(v)
    out = []
    for stage in sorted(by_stage, key=lambda s: (info.stage(s).order, s)):
        si = info.stage(stage)
        nets = by_stage[stage]
        first = nets[0]
        divisor = float(si.n_test * first.layers[-1]) if si.n_test else 1.0
        groups: dict[tuple[object, ...], list[NetView]] = {}
        for v in nets:
            groups.setdefault((v.layers, v.learning_rate, v.momentum, v.parents), []).append(v)
        points = [_score_point(members) for members in groups.values()]
        by_best, by_mean = rank(points, "best"), rank(points, "consistent")
        rows = {id(p): _point_row(p, divisor) for p in by_best}
        shown = sorted(rows.values(), key=lambda r: (r.hidden, r.net, r.learning_rate or 0, r.momentum or 0))
        best = _pick(by_best[0].top.net, divisor) if by_best else None
        consistent = _pick(by_mean[0].top.net, divisor) if by_mean else None
        out.append(StageBest(
            stage=stage, kind=si.kind, data=si.data, winners_by=si.winners_by, nets=len(nets), divisor=divisor,
            best=best, consistent=consistent, consistent_point=rows[id(by_mean[0])] if by_mean else None,
            chosen=best if si.winners_by == "best" else consistent, points=shown,
            thesis=refs.get(stage),
        ))
    return out


# ================================================================================================
# throughput
# ================================================================================================
class MeasuredWork(ReportModel):
    """Training the log saw: weight adjustments performed (restarts included) and worker time.

    A worker is busy from a bundle's ``net_started`` to the last event about those nets (fitness,
    checkpoint, finish, stop, failure) before they start again; overlapping bundles on one worker
    count once. ``per_worker_hour`` = weight adjustments / summed busy hours of all workers.
    """

    weight_adjustments: int
    workers: int
    attempts: int
    busy_hours: float
    wall_hours: float
    per_worker_hour: float | None
    farm_per_hour: float | None  # weight adjustments / hours from the first start to the last report


class Throughput(ReportModel):
    """The weight adjustments an hour the cost tables' hours assume, and where the figure came from."""

    weight_adjustments_per_hour: float | None
    source: Literal["option", "thesis", "measured", "none"]
    detail: str


@dataclass
class _Attempt:
    worker: str
    start: int
    end: int


class _WorkMeter:
    def __init__(self, conns: Mapping[str, int]) -> None:
        self.conns = dict(conns)  # net id -> connections; nets_chosen events add theirs
        self.current: dict[str, _Attempt] = {}
        self.base: dict[str, int] = {}
        self.attempts: list[_Attempt] = []
        self.performed = 0

    def feed(self, e: Event) -> None:
        t = e.time_ns
        if isinstance(e, NetsChosen):
            for c in e.nets:
                self.conns.setdefault(c.net_id, c.spec.connections)
        elif isinstance(e, NetStarted):
            a = _Attempt(e.worker_id, t, t)
            self.attempts.append(a)
            for n, ep in zip(e.net_ids, e.from_epoch):
                self.current[n] = a
                self.base[n] = self.conns.get(n, 0) * ep
        elif isinstance(e, Fitness):
            for n, wa in zip(e.net_ids, e.weight_adjustments):
                cur = self.current.get(n)
                if cur is None:
                    continue  # work with no recorded start cannot be timed
                a = cur
                self.performed += max(0, wa - self.base.get(n, 0))
                self.base[n] = max(self.base.get(n, 0), wa)
                a.end = max(a.end, t)
        elif isinstance(e, (NetCheckpointed, NetMoved, NetStopped, NetDiverged, NetFailed)):
            self._touch(e.net_ids, t, done=isinstance(e, (NetFailed, NetDiverged)))
        elif isinstance(e, NetFinished):
            self._touch([r.net_id for r in e.results], t, done=True)

    def _touch(self, nets: Iterable[str], t: int, done: bool) -> None:
        for n in nets:
            a = self.current.get(n)
            if a is not None:
                a.end = max(a.end, t)
                if done:
                    del self.current[n]

    def result(self) -> MeasuredWork:
        by_worker: dict[str, list[tuple[int, int]]] = {}
        for a in self.attempts:
            by_worker.setdefault(a.worker, []).append((a.start, a.end))
        busy = 0
        for spans in by_worker.values():
            spans.sort()
            lo, hi = spans[0]
            for s, e in spans[1:]:
                if s > hi:
                    busy += hi - lo
                    lo, hi = s, e
                else:
                    hi = max(hi, e)
            busy += hi - lo
        wall = (max(a.end for a in self.attempts) - min(a.start for a in self.attempts)) if self.attempts else 0
        busy_h, wall_h = busy / 3.6e12, wall / 3.6e12
        return MeasuredWork(
            weight_adjustments=self.performed, workers=len(by_worker), attempts=len(self.attempts),
            busy_hours=busy_h, wall_hours=wall_h,
            per_worker_hour=self.performed / busy_h if busy_h > 0 and self.performed else None,
            farm_per_hour=self.performed / wall_h if wall_h > 0 and self.performed else None,
        )


def measure_throughput(events: Iterable[Event], nets: Sequence[ChosenNet]) -> MeasuredWork:
    """Weight adjustments performed and worker time, from a run's events (see :class:`MeasuredWork`)."""
    meter = _WorkMeter({c.net_id: c.spec.connections for c in nets})
    for e in events:
        meter.feed(e)
    return meter.result()


def resolve_throughput(work: MeasuredWork, option: float | None = None, thesis: bool = False) -> Throughput:
    """The throughput to assume: ``option`` if given, the thesis's 10 million an hour with
    ``thesis``, else this run's measured weight adjustments per worker-hour (None if unmeasured)."""
    if option is not None:
        if not option > 0:
            raise ValueError(f"throughput must be positive, got {option!r}")
        return Throughput(weight_adjustments_per_hour=option, source="option", detail=f"given: {option:,.0f} an hour")
    if thesis:
        return Throughput(weight_adjustments_per_hour=THESIS_THROUGHPUT, source="thesis",
                          detail="the thesis's 10 million an hour: two SPARC workstations at 5 million (7.7)")
    if work.per_worker_hour:
        farm = f"; the farm as a whole {work.farm_per_hour:,.0f} an hour" if work.farm_per_hour else ""
        return Throughput(
            weight_adjustments_per_hour=work.per_worker_hour, source="measured",
            detail=(f"measured: {work.weight_adjustments:,} weight adjustments in {work.busy_hours * 3600:,.1f} s "
                    f"of training summed over {work.workers} worker{'s' if work.workers != 1 else ''} "
                    f"= {work.per_worker_hour:,.0f} per worker-hour{farm}"))
    return Throughput(weight_adjustments_per_hour=None, source="none",
                      detail="no timed training in the event log: pass --throughput N or --thesis-throughput")


# ================================================================================================
# cost tables
# ================================================================================================
class CostRow(ReportModel):
    role: Literal["fenn", "tasknet", "monolith"]
    stage: str
    net_id: str
    net: str
    epochs: int  # to peak (best test error)
    connections: int
    weight_adjustments: int


class CostTable(ReportModel):
    """Figure 46 for one experiment: a Task Net stage's chosen net and the FeNNs it was trained
    on, against the monolith stage's chosen net; each at its best epoch."""

    experiment: str  # the Task Net stage
    monolith_stage: str
    fenn_stages: list[str]
    rows: list[CostRow]
    slowest_fenn: str  # its net id
    monolith: int
    mammoth_sequential: int  # slowest FeNN + Task Net
    mammoth_total: int  # all FeNNs + Task Net
    ratio: float | None  # sequential / monolith
    throughput: Throughput
    savings: Savings | None  # None without a throughput


def cost_tables(best: Sequence[StageBest], views: Sequence[NetView], info: RunInfo, throughput: Throughput,
                overhead_hours: float = 0.0, networks: int = NETWORKS) -> tuple[list[CostTable], list[str]]:
    """One table per Task Net stage that has a monolith to compare with; and notes on those that
    could not be costed."""
    by_stage = {b.stage: b for b in best}
    by_id = {v.net_id: v for v in views}
    monoliths = [b for b in best if b.kind == "monolith" and b.chosen is not None and b.chosen.best_epoch is not None]
    tables: list[CostTable] = []
    notes: list[str] = []
    for task in (b for b in best if b.kind == "tasknet"):
        pick = task.chosen
        if pick is None or pick.best_epoch is None:
            notes.append(f"{task.stage}: no Task Net with a test error yet; no cost table")
            continue
        if not monoliths:
            notes.append(f"{task.stage}: no monolith stage with a result to compare with; no cost table")
            continue
        mono = next((m for m in monoliths if m.data == task.data), monoliths[0])
        assert mono.chosen is not None and mono.chosen.best_epoch is not None
        fenns: list[tuple[str, NetView]] = []
        missing = []
        for pid in pick.parents:
            v = by_id.get(pid)
            if v is None or v.best() is None:
                missing.append(pid)
            else:
                fenns.append((v.stage, v))
        if not pick.parents:
            for s in info.stage(task.stage).fenns:
                b = by_stage.get(s)
                if b is not None and b.chosen is not None and b.chosen.net_id in by_id:
                    fenns.append((s, by_id[b.chosen.net_id]))
        if missing or not fenns:
            why = (f"its FeNNs {', '.join(missing)} were trained in another run or have no result" if missing
                   else "no FeNN nets found")
            notes.append(f"{task.stage}: {why}; no cost table")
            continue
        hidden_in = sum(v.layers[-2] for _, v in fenns)
        extra = info.stage(task.stage).additional_inputs
        if extra is None:
            extra = pick_inputs(pick) - hidden_in
        fenn_epochs = []
        for _, v in fenns:
            peak = v.best()
            assert peak is not None
            fenn_epochs.append((MLPSpec(v.layers), peak[0]))
        try:
            cost = mammoth_cost(fenn_epochs, (MLPSpec(tuple(int(x) for x in pick.net.split("-"))), pick.best_epoch),
                                (MLPSpec(tuple(int(x) for x in mono.chosen.net.split("-"))), mono.chosen.best_epoch),
                                additional_inputs=extra)
        except SpecError as e:
            notes.append(f"{task.stage}: {e}; no cost table")
            continue
        rows = [CostRow(role="fenn", stage=s, net_id=v.net_id, net=c.net, epochs=c.epochs, connections=c.connections,
                        weight_adjustments=c.weight_adjustments) for (s, v), c in zip(fenns, cost.fenns)]
        rows.append(CostRow(role="tasknet", stage=task.stage, net_id=pick.net_id, net=cost.task_net.net,
                            epochs=cost.task_net.epochs, connections=cost.task_net.connections,
                            weight_adjustments=cost.task_net.weight_adjustments))
        assert cost.monolith_net is not None and cost.monolith is not None
        rows.append(CostRow(role="monolith", stage=mono.stage, net_id=mono.chosen.net_id, net=cost.monolith_net.net,
                            epochs=cost.monolith_net.epochs, connections=cost.monolith_net.connections,
                            weight_adjustments=cost.monolith_net.weight_adjustments))
        slowest = max(range(len(cost.fenns)), key=lambda i: (cost.fenns[i].weight_adjustments, -i))
        rate = throughput.weight_adjustments_per_hour
        tables.append(CostTable(
            experiment=task.stage, monolith_stage=mono.stage, fenn_stages=[s for s, _ in fenns], rows=rows,
            slowest_fenn=fenns[slowest][1].net_id, monolith=cost.monolith, mammoth_sequential=cost.mammoth_sequential,
            mammoth_total=cost.mammoth_total, ratio=cost.ratio, throughput=throughput,
            savings=None if rate is None else time_savings(cost.monolith, cost.mammoth_sequential, rate,
                                                           overhead_hours, networks),
        ))
    return tables, notes


def pick_inputs(pick: NetPick) -> int:
    return int(pick.net.split("-")[0])


# ================================================================================================
# closed loop
# ================================================================================================
class _Loose(BaseModel):
    model_config = ConfigDict(extra="ignore")


class DriveRow(ReportModel):
    """One driver's closed-loop figures on one scenario (angel.experiment.DriveRow's fields)."""

    driver: str
    scenario: str
    seed: int | None = None
    cycles: int
    mean_deviation: float  # % of the steering range, against the IODA
    mean_min_distance: float  # m
    collisions: int
    collisions_per_million: float


class ZRow(ReportModel):
    scenario: str
    sample1: str
    sample2: str
    z: float | None
    p_value: float | None
    significant_1pct: bool | None


class _DriveIn(_Loose):
    driver: str
    scenario: str
    seed: int | None = None
    cycles: int
    mean_deviation: float
    mean_min_distance: float
    collisions: int


class _ZIn(_Loose):
    scenario: str
    sample1: str
    sample2: str
    z: float | None = None
    p_value: float | None = None
    significant_1pct: bool | None = None


class ClosedLoop(ReportModel):
    """The closed-loop table of 7.6.2.9.2 per scenario: deviation, distance, collisions, z."""

    source: str
    scenarios: list[str]
    rows: list[DriveRow]
    z: list[ZRow]
    thesis: list[ThesisDrive]


def closed_loop(data: Mapping[str, Any], source: str = "", descriptor_name: str | None = None) -> ClosedLoop:
    """Read :meth:`angel.experiment.ExperimentResult.to_dict` (``drives``, ``z``) or ``angel drive
    --json`` (``results``, ``z``). Raises ValueError naming what is wrong."""
    raw_rows = data.get("drives", data.get("results"))
    if not isinstance(raw_rows, list):
        raise ValueError("expected a 'drives' list (angel.experiment) or a 'results' list (angel drive --json)")
    raw_z = data.get("z") or []
    if isinstance(raw_z, dict):
        raw_z = [raw_z]
    if not isinstance(raw_z, list):
        raise ValueError("'z' must be a list of z-tests or one z-test")
    try:
        rows = [_DriveIn.model_validate(r) for r in raw_rows]
        zs = [_ZIn.model_validate(z) for z in raw_z]
    except ValidationError as e:
        first = e.errors(include_url=False)[0]
        loc = ".".join(str(p) for p in first["loc"])
        raise ValueError(f"{loc}: {first['msg']}") from None
    out = [DriveRow(**r.model_dump(), collisions_per_million=1e6 * r.collisions / r.cycles if r.cycles else math.nan)
           for r in rows]
    scenarios = list(dict.fromkeys(r.scenario for r in out))
    return ClosedLoop(source=source, scenarios=scenarios, rows=out, z=[ZRow(**z.model_dump()) for z in zs],
                      thesis=thesis_drive(descriptor_name, scenarios))


# ================================================================================================
# the report
# ================================================================================================
class StageRow(ReportModel):
    name: str
    kind: str
    data: str
    n_test: int | None
    nets: int
    evaluated: int  # nets with a fitness curve


class Report(ReportModel):
    """Everything ``angel report`` shows; ``report.json`` is this object."""

    run_id: str
    name: str | None  # the descriptor's name
    status: str  # finished or failed (run_finished logged), active (a writer holds the run), incomplete
    status_detail: str = ""
    # what the report could not read, or found inconsistent: shown before everything else
    warnings: list[RecordWarning] = Field(default_factory=list)
    nets: int
    phases: dict[str, int]
    anomalies: int
    descriptor_problem: str | None
    relative_to: str
    stages: list[StageRow]
    surfaces: list[FitnessSurface]
    best: list[StageBest]
    work: MeasuredWork
    throughput: Throughput
    overhead_hours: float
    networks: int
    costs: list[CostTable]
    thesis: ThesisExperiment | None
    closed_loop: ClosedLoop | None
    notes: list[str]


def build_report(run: RunData, *, throughput: float | None = None, thesis_throughput: bool = False,
                 overhead_hours: float = 0.0, drive: Mapping[str, Any] | None = None, drive_source: str = "",
                 networks: int = NETWORKS) -> Report:
    """The report of a run. ``throughput`` (weight adjustments an hour) or ``thesis_throughput``
    override the measured one; ``drive`` is a closed-loop result (see :func:`closed_loop`)."""
    if overhead_hours < 0 or not math.isfinite(overhead_hours):
        raise ValueError(f"overhead hours must be zero or more, got {overhead_hours!r}")
    info = describe_stages(run.descriptor, run.base_dir)
    views = net_views(run.nets, run.fitness, run.state)
    surfaces = fitness_surfaces(views, info)
    best = best_nets(views, info, info.name)
    rate = resolve_throughput(run.work, throughput, thesis_throughput)
    costs, notes = cost_tables(best, views, info, rate, overhead_hours, networks)
    if costs and rate.weight_adjustments_per_hour is None:
        notes.append(rate.detail)
    if info.problem:
        notes.append(f"the descriptor did not load fully ({info.problem}); stage kinds and test-set sizes are "
                     "read from its YAML where it says them")
    loop = closed_loop(drive, drive_source, info.name) if drive is not None else None
    check = run.check or RecordCheck.unchecked(run.state.status.value)
    notes[:0] = check.notes
    phases: dict[str, int] = {}
    for v in views:
        phases[v.phase] = phases.get(v.phase, 0) + 1
    stage_names = sorted({v.stage for v in views} | set(info.stages), key=lambda s: (info.stage(s).order, s))
    stages = [StageRow(name=s, kind=info.stage(s).kind, data=info.stage(s).data, n_test=info.stage(s).n_test,
                       nets=sum(1 for v in views if v.stage == s),
                       evaluated=sum(1 for v in views if v.stage == s and v.curve is not None))
              for s in stage_names]
    return Report(
        run_id=run.run_id, name=info.name, status=check.status, status_detail=check.status_detail,
        warnings=list(check.warnings), nets=len(views), phases=phases,
        anomalies=len(run.state.anomalies), descriptor_problem=info.problem,
        relative_to=RELATIVE_TO if all(s.n_test for s in info.stages.values()) and info.stages else "none",
        stages=stages, surfaces=surfaces, best=best, work=run.work, throughput=rate, overhead_hours=overhead_hours,
        networks=networks, costs=costs, thesis=thesis_experiment(info.name), closed_loop=loop, notes=notes,
    )


# ================================================================================================
# finding a run
# ================================================================================================
def find_run(runs: str | Path, run: str) -> tuple[Path, str]:
    """The run store root and run id for ``run``: a run id under ``runs/runs/`` (what ``angel up
    --runs`` writes) or under ``runs/`` itself, a unique prefix of one, or a run directory's
    path. Raises :class:`~angel.exceptions.StoreError` naming what was looked for."""
    from angel.exceptions import StoreError

    direct = Path(run)
    if (direct / "nets.jsonl").is_file() or any(direct.glob("events-*.mcap")):
        return direct.resolve().parent, direct.resolve().name
    if "/" in run or run in (".", ".."):
        raise StoreError("not a run directory (no nets.jsonl or events-*.mcap)", path=direct)
    root = Path(runs)
    roots = [r for r in (root / "runs", root) if r.is_dir()]
    if not roots:
        raise StoreError("no such runs directory", path=root)
    for r in roots:
        if (r / run).is_dir():
            return r, run
    found = sorted({(r, d.name) for r in roots for d in r.iterdir()
                    if d.is_dir() and d.name.startswith(run) and any(d.glob("events-*.mcap"))})
    if len(found) == 1:
        return found[0]
    if found:
        names = ", ".join(name for _, name in found[:8])
        raise StoreError(f"run {run!r} is ambiguous: {names}{' ...' if len(found) > 8 else ''}", path=root)
    have = sorted(d.name for r in roots for d in r.iterdir() if d.is_dir() and any(d.glob("events-*.mcap")))
    hint = f"; runs there: {', '.join(have[-5:])}" if have else "; it holds no runs"
    raise StoreError(f"no run {run!r}{hint}", path=root)


def submitted_base_dir(run_dir: str | Path) -> Path | None:
    """The folder the descriptor was submitted from (``submit.json``), where its relative data
    paths resolve; None when the run does not say."""
    try:
        info = json.loads((Path(run_dir) / "submit.json").read_text())
    except (OSError, ValueError):
        return None
    base = info.get("base_dir") if isinstance(info, dict) else None
    return Path(base) if isinstance(base, str) else None
