"""The report: :func:`build_report` puts the parts together into one :class:`Report`, which is what
``report.json`` holds."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from pydantic import Field

from angel.pruning import Judge, Judgement, make_pruner, replay
from angel.report._common import NETWORKS, ReportModel
from angel.report.data._best import StageBest, best_nets
from angel.report.data._cautions import Caution, cautions
from angel.report.data._closed_loop import ClosedLoop, closed_loop
from angel.report.data._costs import CostTable, cost_tables
from angel.report.data._nets import NetView, net_views
from angel.report.data._run import RunData, StageInfo, describe_stages
from angel.report.data._surfaces import RELATIVE_TO, FitnessSurface, fitness_surfaces
from angel.report.data._throughput import MeasuredWork, Throughput, resolve_throughput
from angel.report.integrity import RecordCheck, RecordWarning
from angel.report.thesis import ThesisExperiment, thesis_experiment

__all__ = ["Report", "StageRow", "PrunedNet", "Rung", "build_report"]


class StageRow(ReportModel):
    name: str
    kind: str
    data: str
    n_test: int | None
    nets: int
    evaluated: int  # nets with a fitness curve
    precision: str = "fp32"  # the stage's train.precision and train.engine
    engine: str = "auto"
    # trained (connections x epochs of every net, as far as each went) and what every net to its
    # max_epochs would have cost (the exhaustive grid of the nets chosen; None: max_epochs unknown)
    weight_adjustments_spent: int = 0
    weight_adjustments_full: int | None = None
    pruner: str = "none"
    pruned: list[PrunedNet] = Field(default_factory=list)
    rungs: list[Rung] = Field(default_factory=list)  # each epoch its pruner judged nets at
    # a shadow pruner (pruner.shadow) judged every net and pruned none: the nets it would have
    # ended (judged_at: the epoch of its verdict), the weight adjustments that would have saved,
    # and the stage's chosen net if it is one of them (a winner the pruner would have lost)
    shadow: bool = False
    would_prune: list[PrunedNet] = Field(default_factory=list)
    would_save: int = 0
    pruned_winner: str | None = None


class PrunedNet(ReportModel):
    """A net its stage's pruner ended: the epoch it was judged at, when it stopped, and why."""

    net_id: str
    judged_at: int | None  # the last epoch its Trainer reported it at before it stopped
    epochs: int
    detail: str


class Rung(ReportModel):
    """An epoch a stage's pruner judged nets at: how many were judged there, how many pruned."""

    epoch: int
    judged: int
    pruned: int


class Report(ReportModel):
    """Everything ``angel report`` shows; ``report.json`` is this object."""

    run_id: str
    name: str | None  # the descriptor's name
    status: str  # finished or failed (run_finished logged), active (a writer holds the run), incomplete
    status_detail: str = ""
    # what the report could not read, or found inconsistent: shown before everything else
    warnings: list[RecordWarning] = Field(default_factory=list)
    # what to know before trusting the winners: chance level, still improving at the cap, ties
    cautions: list[Caution] = Field(default_factory=list)
    nets: int
    phases: dict[str, int]
    anomalies: int
    descriptor_problem: str | None
    relative_to: str
    stages: list[StageRow]
    weight_adjustments_spent: int = 0  # every stage's, summed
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


def _shadow(st: StageInfo, views: list[NetView], record: list[Judgement]) -> list[PrunedNet]:
    """What a shadow pruner would have ended: its verdicts replayed from the record, as a restarted
    Monitor replays them (:func:`angel.pruning.replay`)."""
    pruner = make_pruner(st.pruner_config) if st.pruner_config is not None else None
    if pruner is None:
        return []
    judge = Judge(pruner)
    by_id = {v.net_id: v for v in views}
    for v in views:
        judge.add(v.net_id, (v.point or v.net_id) if st.winners_by == "consistent" else v.net_id)
    failed = [v.net_id for v in views if v.outcome == "failed"]
    out = []
    for what, _, verdict in replay(record, lambda n: judge if n in by_id else None, failed):
        if what == "pruned" and verdict is not None:
            out += [PrunedNet(net_id=n, judged_at=verdict.epoch, epochs=by_id[n].epochs, detail=verdict.reason)
                    for n in verdict.net_ids]
    return out


def _stage_row(st: StageInfo, views: list[NetView], judged: dict[str, list[int]], record: list[Judgement],
               chosen: str | None) -> StageRow:
    top = st.max_epochs
    pruned = []
    for v in views:
        if v.outcome == "pruned":
            at = [e for e in judged.get(v.net_id, []) if e <= v.epochs]
            pruned.append(PrunedNet(net_id=v.net_id, judged_at=max(at) if at else None, epochs=v.epochs,
                                    detail=v.stop_detail))
    epochs = sorted({e for v in views for e in judged.get(v.net_id, [])})
    rungs = [Rung(epoch=e, judged=sum(1 for v in views if e in judged.get(v.net_id, ())),
                  pruned=sum(1 for p in pruned if p.judged_at == e)) for e in epochs]
    return StageRow(
        name=st.name, kind=st.kind, data=st.data, n_test=st.n_test, nets=len(views),
        evaluated=sum(1 for v in views if v.curve is not None), precision=st.precision, engine=st.engine,
        weight_adjustments_spent=sum(v.weight_adjustments for v in views),
        weight_adjustments_full=sum(v.connections * top for v in views) if top is not None else None,
        pruner=st.pruner, pruned=pruned, rungs=rungs, **_shadow_fields(st, views, record, chosen),
    )


def _shadow_fields(st: StageInfo, views: list[NetView], record: list[Judgement], chosen: str | None
                   ) -> dict[str, Any]:
    if not st.shadow:
        return {}
    would = _shadow(st, views, record)
    by_id = {v.net_id: v for v in views}
    save = sum(by_id[p.net_id].connections * max(0, p.epochs - (p.judged_at or 0)) for p in would)
    hit = chosen if chosen is not None and any(p.net_id == chosen for p in would) else None
    return {"shadow": True, "would_prune": would, "would_save": save, "pruned_winner": hit}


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
    judged: dict[str, list[int]] = {}  # net -> the epochs it was judged at, from the record
    for what, reports in run.state.judgements:
        if what == "judged":
            for net_id, epoch, _ in reports:
                judged.setdefault(net_id, []).append(epoch)
    chosen = {b.stage: b.chosen.net_id for b in best if b.chosen is not None}
    stages = [_stage_row(info.stage(s), [v for v in views if v.stage == s], judged, list(run.state.judgements),
                         chosen.get(s)) for s in stage_names]
    return Report(
        run_id=run.run_id, name=info.name, status=check.status, status_detail=check.status_detail,
        warnings=list(check.warnings), cautions=cautions(best, views, run.constant_sse), nets=len(views), phases=phases,
        anomalies=len(run.state.anomalies), descriptor_problem=info.problem,
        relative_to=RELATIVE_TO if all(s.n_test for s in info.stages.values()) and info.stages else "none",
        stages=stages, weight_adjustments_spent=sum(s.weight_adjustments_spent for s in stages), surfaces=surfaces, best=best, work=run.work, throughput=rate, overhead_hours=overhead_hours,
        networks=networks, costs=costs, thesis=thesis_experiment(info.name), closed_loop=loop, notes=notes,
    )
