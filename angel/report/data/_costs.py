"""Cost tables: Figure 46 per experiment, a Task Net stage with its FeNN stages against a monolith,
in weight adjustments to peak and hours at a throughput (:func:`cost_tables`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

from angel.report._common import NETWORKS, ReportModel, Savings, time_savings
from angel.report.data._best import NetPick, StageBest
from angel.report.data._nets import NetView
from angel.report.data._run import RunInfo
from angel.report.data._throughput import Throughput
from mammoth_core.accounting import mammoth_cost
from mammoth_core.exceptions import SpecError
from mammoth_core.spec import MLPSpec

__all__ = ["CostRow", "CostTable", "cost_tables", "pick_inputs"]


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
    # nets this run trained in the monolith stage and in the Task Net stage (Figure 46 assumes
    # savings.networks of each: the thesis's five architectures times five nets)
    monolith_nets: int = 0
    task_nets: int = 0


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
            fenn_epochs.append((v.spec, peak[0]))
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
            monolith_nets=sum(1 for v in views if v.stage == mono.stage),
            task_nets=sum(1 for v in views if v.stage == task.stage),
        ))
    return tables, notes


def pick_inputs(pick: NetPick) -> int:
    return int(pick.net.split("-")[0])
