"""Best nets: per stage, the best single net and the consistently good architecture, ranked by
:mod:`angel.ranking` as the NetMaker ranks its winners (:func:`best_nets`)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from angel.ranking import Point, Repeat, rank, score
from angel.report._common import ReportModel
from angel.report.data._nets import NetView
from angel.report.data._run import RunInfo
from angel.report.thesis import ThesisStage, thesis_stages

__all__ = ["NetPick", "PointRow", "StageBest", "best_nets"]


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
    best_test_error: float | None  # SSE at its best epoch (picked by validation where there is a set)
    relative_best_test_error: float | None
    train_error_at_best: float | None  # SSE
    connections: int
    weight_adjustments_to_peak: int | None
    inputs: list[str] = []  # the raw modalities it read, where its stage chose them
    resolution: int = 1  # the factor its raw images were reduced by
    connectivity: str = "full"  # or rows: receptive fields over bands of image rows
    best_validation_error: float | None = None  # SSE at its best epoch, which it picked; None: no validation set
    # each fitness routine the Trainer followed, at its best epoch: on the test set, and on the set
    # that selected it (validation where there is one); and the curves themselves by "routine:split"
    # over ``curve_epochs`` (the evaluated epochs; None where a value is not finite)
    fitness: dict[str, float | None] = {}
    fitness_selected: dict[str, float | None] = {}
    curve_epochs: list[int] = []
    curves: dict[str, list[float | None]] = {}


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
    # the repeats' test errors at their best epochs (ranked on validation ones where there is a set)
    mean_best_test_error: float | None  # None when a repeat failed (infinite mean)
    std_best_test_error: float | None
    min_best_test_error: float | None
    mean_best_epoch: float | None
    relative_mean_best_test_error: float | None
    connections: int
    inputs: list[str] = []
    resolution: int = 1
    connectivity: str = "full"
    # weight adjustments its repeats trained (connections x epochs), their mean; and whether it is on
    # the stage's Pareto front of (mean best test error, that cost): no other point is at least as
    # good on both and better on one (what an nsga2 chooser searches for)
    mean_weight_adjustments: float = 0.0
    pareto: bool = False
    mean_best_validation_error: float | None = None  # what it ranks on, where its data had a validation set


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
    runner_up_point: PointRow | None = None  # second by the consistent rule (for ties)
    # what picked best epochs and ranked the nets: `validation` (a validation set), or `test` (none:
    # the test errors reported are then optimistic, the set that picked also measuring)
    selected_on: str = "test"
    # per fitness routine the Trainer followed: the net with its lowest value at its best epoch on
    # the set that selected it (ties: fewer connections, then net id); its test value is in its pick
    by_routine: dict[str, NetPick] = {}


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _routines(v: NetView) -> list[str]:
    """The fitness routines a net's curves hold (beyond its loss)."""
    return list(dict.fromkeys(k.rpartition(":")[0] for k in (v.curve.curves if v.curve is not None else {})))


def _routine_at(v: NetView, routine: str, split: str, epoch: int | None) -> float | None:
    return None if v.curve is None or epoch is None else v.curve.routine_at(routine, split, epoch)


def _pick(v: NetView, divisor: float) -> NetPick:
    pick = _plain_pick(v, divisor)
    names = _routines(v)
    if not names or v.curve is None:
        return pick
    c = v.curve
    shown = np.isfinite(c.test_error)  # the evaluated epochs
    return pick.model_copy(update={
        "fitness": {r: _routine_at(v, r, "test", pick.best_epoch) for r in names},
        "fitness_selected": {r: _routine_at(v, r, v.selected_on, pick.best_epoch) for r in names},
        "curve_epochs": [int(e) for e in c.epochs[shown]],
        "curves": {k: [_finite(x) for x in values[shown].tolist()] for k, values in c.curves.items()},
    })


def _by_routine(nets: Sequence[NetView], divisor: float) -> dict[str, NetPick]:
    out: dict[str, NetPick] = {}
    for r in dict.fromkeys(name for v in nets for name in _routines(v)):
        scored = [(value, v.connections, v.net_id, v) for v in nets
                  if (b := v.best()) is not None and (value := _routine_at(v, r, v.selected_on, b[0])) is not None]
        if scored:
            out[r] = _pick(min(scored, key=lambda t: t[:3])[3], divisor)
    return out


def _plain_pick(v: NetView, divisor: float) -> NetPick:
    b = v.best()
    epoch, err = (b if b is not None and math.isfinite(b[1]) else (None, None))
    tr = v.train_at(epoch) if epoch is not None else None
    sel = v.selection() if v.selected_on == "validation" else None
    return NetPick(
        net_id=v.net_id, net="-".join(map(str, v.layers)), hidden=v.hidden, extra_layers=list(v.extra), seed=v.seed,
        repeat=v.repeat, learning_rate=v.learning_rate, momentum=v.momentum, parents=list(v.parents),
        outcome=v.outcome or v.phase, epochs=v.epochs, best_epoch=epoch, best_test_error=err,
        relative_best_test_error=None if err is None else err / divisor, train_error_at_best=tr,
        connections=v.connections,
        weight_adjustments_to_peak=None if epoch is None else v.adjustments_at(epoch),
        inputs=list(v.inputs), resolution=v.resolution, connectivity=v.connectivity,
        best_validation_error=sel[1] if sel is not None and math.isfinite(sel[1]) else None,
    )


def _num(x: float | None) -> float:
    return math.inf if x is None else x


def _point_order(v: NetView) -> tuple[object, ...]:
    """The canonical order of a net's point, as the NetMaker's (:class:`~angel.netmaker.NetChoice`):
    layers, learning rate, momentum, FeNN winners (by source, rank, net id, layers), inputs, resolution."""
    winners = v.winners or tuple(("", 0, p, ()) for p in v.parents)
    return (v.layers, _num(v.learning_rate), _num(v.momentum), winners, v.inputs, v.resolution, v.connectivity)


def _score_point(members: Sequence[NetView]) -> Point[NetView] | None:
    repeats = []
    for i, v in enumerate(members):
        value = v.rank_value()
        if value is not None:
            repeats.append(Repeat(v.repeat if v.repeat is not None else i, value, v))
    return score(_point_order(members[0]), members[0].connections, repeats)


def _point_row(p: Point[NetView], divisor: float) -> PointRow:
    m0 = p.repeats[0].net
    failed = p.failed
    # ranked on the repeats' selection errors (p.mean, p.best); reported by their test errors at
    # the epochs those picked (the same numbers where the test set picked)
    finite = [b[1] for r in p.finite if (b := r.net.best()) is not None and math.isfinite(b[1])]
    mean = None if failed or len(finite) < len(p.repeats) else math.fsum(finite) / len(finite)
    epochs = [b[0] for r in p.finite if (b := r.net.best()) is not None]
    validated = m0.selected_on == "validation"
    return PointRow(
        net="-".join(map(str, m0.layers)), hidden=m0.hidden, extra_layers=list(m0.extra),
        learning_rate=m0.learning_rate, momentum=m0.momentum, parents=list(m0.parents), nets=len(p.repeats),
        failed=failed, mean_best_test_error=mean,
        std_best_test_error=float(np.std(finite, ddof=1)) if len(finite) > 1 and not failed else None,
        min_best_test_error=min(finite) if finite else None,
        mean_best_epoch=math.fsum(epochs) / len(epochs) if epochs else None,
        mean_best_validation_error=(None if failed else p.mean) if validated else None,
        relative_mean_best_test_error=None if mean is None else mean / divisor, connections=m0.connections,
        mean_weight_adjustments=math.fsum(r.net.weight_adjustments for r in p.repeats) / len(p.repeats),
        inputs=list(m0.inputs), resolution=m0.resolution, connectivity=m0.connectivity,
    )


def _unranked_row(members: Sequence[NetView]) -> PointRow:
    """A point none of whose repeats has a finite value yet (every one pruned, failed or not yet
    evaluated): listed with what it cost, ranked nowhere."""
    m0 = members[0]
    counted = [v for v in members if v.rank_value() is not None]
    return PointRow(
        net="-".join(map(str, m0.layers)), hidden=m0.hidden, extra_layers=list(m0.extra),
        learning_rate=m0.learning_rate, momentum=m0.momentum, parents=list(m0.parents), nets=len(counted),
        failed=len(counted), mean_best_test_error=None, std_best_test_error=None, min_best_test_error=None,
        mean_best_epoch=None, relative_mean_best_test_error=None, connections=m0.connections,
        mean_weight_adjustments=math.fsum(v.weight_adjustments for v in members) / len(members),
        inputs=list(m0.inputs), resolution=m0.resolution, connectivity=m0.connectivity,
    )


def _mark_pareto(rows: Sequence[PointRow]) -> list[PointRow]:
    """The rows, those on the Pareto front of (mean best test error, mean weight adjustments) marked."""
    scored = [r for r in rows if r.mean_best_test_error is not None]
    front = set()
    for r in scored:
        a = (r.mean_best_test_error, r.mean_weight_adjustments)
        if not any((o.mean_best_test_error, o.mean_weight_adjustments) != a
                   and o.mean_best_test_error <= a[0] and o.mean_weight_adjustments <= a[1]  # type: ignore[operator]
                   for o in scored):
            front.add(id(r))
    return [r.model_copy(update={"pareto": True}) if id(r) in front else r for r in rows]


def best_nets(views: Sequence[NetView], info: RunInfo, descriptor_name: str | None = None) -> list[StageBest]:
    """Per stage (descriptor order): the best net, the consistent point and its best repeat.

    Ranked by :mod:`angel.ranking`, as the NetMaker ranks its winners, on each net's best
    selection error (validation where its data had a set, else test): ``best`` by a point's best repeat, ``consistent`` by the mean over its repeats (a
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
            groups.setdefault((v.layers, v.learning_rate, v.momentum, v.parents, v.inputs, v.resolution,
                               v.connectivity), []).append(v)
        points = [_score_point(members) for members in groups.values()]
        by_best, by_mean = rank(points, "best"), rank(points, "consistent")
        made = _mark_pareto([_point_row(p, divisor) for p in by_best])
        rows = {id(p): row for p, row in zip(by_best, made)}
        unranked = [_unranked_row(members) for members, p in zip(groups.values(), points)
                    if p is None and any(v.rank_value() is not None for v in members)]
        shown = sorted([*rows.values(), *unranked], key=lambda r: (r.hidden, r.net, r.learning_rate or 0,
                                                                   r.momentum or 0, r.inputs, r.resolution,
                                                                   r.connectivity))
        best = _pick(by_best[0].top.net, divisor) if by_best else None
        consistent = _pick(by_mean[0].top.net, divisor) if by_mean else None
        out.append(StageBest(
            stage=stage, kind=si.kind, data=si.data, winners_by=si.winners_by, nets=len(nets), divisor=divisor,
            best=best, consistent=consistent, consistent_point=rows[id(by_mean[0])] if by_mean else None,
            chosen=best if si.winners_by == "best" else consistent, points=shown,
            thesis=refs.get(stage), runner_up_point=rows[id(by_mean[1])] if len(by_mean) > 1 else None,
            selected_on="validation" if any(v.selected_on == "validation" for v in nets) else "test",
            by_routine=_by_routine(nets, divisor),
        ))
    return out
