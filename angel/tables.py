"""Rich tables for the terminal. Data in, ``rich.table.Table`` out; printing is the caller's.

Formatting helpers (:func:`count`, :func:`percent`) are shared so every table writes numbers
the same way: thousands separators, ratios as percents.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Iterable
from typing import TYPE_CHECKING

from rich.console import Console
from rich.table import Table

from mammoth_core.accounting import MammothCost, NetCost, Role

if TYPE_CHECKING:
    from angel.protocol import StatusReply
    from angel.sweep import SweepSummary
    from mammoth_core.benchmark import SweepBenchmark

__all__ = [
    "console", "PIPED_WIDTH", "count", "percent", "ROLE_LABELS", "METRIC_LABELS", "net_cost_table", "mammoth_cost_table", "sweep_table",
    "best_net_lines", "bench_table", "status_tables",
]

SHORT_METRIC_LABELS = {
    "classification_error_pct": "Wrong %",
    "steering_deviation_pct": "Deviation %",
}
METRIC_LABELS = {
    "classification_error_pct": "Classification error %",
    "steering_deviation_pct": "Steering deviation %",
}

ROLE_LABELS: dict[Role, str] = {
    "fenn": "FeNN",
    "tasknet": "Task Net",
    "monolith": "Monolith",
    "net": "Net",
}

_CAPTION = (
    "Weights = connections between layers, biases not counted. "
    "One weight adjustment = one weight updated once (one epoch of batch training)."
)
_MAMMOTH_CAPTION = (
    "Sequential = slowest FeNN + Task Net (the FeNNs train in parallel). "
    "Total = all FeNNs + Task Net. " + _CAPTION
)


PIPED_WIDTH = 1000  # columns a table may take when the output is not a terminal


def console(stderr: bool = False) -> Console:
    """The console the CLI prints on. Piped or redirected (not a terminal) and with no ``COLUMNS``
    set, tables take their full width instead of squeezing into 80 columns ("mono…"), without
    colours; ``--json`` is there for scripts."""
    stream = sys.stderr if stderr else sys.stdout
    piped = not (hasattr(stream, "isatty") and stream.isatty()) and not os.environ.get("COLUMNS")
    return Console(stderr=stderr, width=PIPED_WIDTH if piped else None)


def count(n: int | None) -> str:
    """``4347000`` -> ``"4,347,000"``; None -> ``"—"``."""
    return "—" if n is None else f"{n:,}"


def percent(ratio: float | None) -> str:
    """``0.6537`` -> ``"65.4%"``; None -> ``"—"``."""
    return "—" if ratio is None else f"{ratio:.1%}"


def _cost_columns(title: str, caption: str, roles: bool) -> Table:
    table = Table(title=title, caption=caption, caption_justify="left")
    if roles:
        table.add_column("Role", no_wrap=True)
    table.add_column("Net", no_wrap=True)
    table.add_column("Epochs", justify="right", no_wrap=True)
    table.add_column("Weights", justify="right", no_wrap=True)
    table.add_column("Weight adjustments", justify="right", no_wrap=True)
    return table


def _cells(cost: NetCost) -> tuple[str, str, str, str]:
    return cost.net, count(cost.epochs), count(cost.connections), count(cost.weight_adjustments)


def net_cost_table(costs: Iterable[NetCost], title: str = "Weight adjustments") -> Table:
    """A row per net; a total row when there is more than one."""
    rows = list(costs)
    table = _cost_columns(title, _CAPTION, roles=False)
    for cost in rows:
        table.add_row(*_cells(cost))
    if len(rows) > 1:
        table.add_section()
        total = sum(c.weight_adjustments for c in rows)
        table.add_row("Total", "", "", count(total), style="bold")
    return table


def mammoth_cost_table(cost: MammothCost, title: str = "MAMMOTH: weight adjustments") -> Table:
    """FeNNs (the slowest marked), Task Net, monolith; then sequential, total and the ratio."""
    table = _cost_columns(title, _MAMMOTH_CAPTION, roles=True)
    slowest = cost.slowest_fenn  # identity, not equality: two identical FeNNs get one mark
    for fenn in cost.fenns:
        mark = " (slowest)" if fenn is slowest and len(cost.fenns) > 1 else ""
        table.add_row(ROLE_LABELS["fenn"] + mark, *_cells(fenn))
    extra = f" (+{cost.additional_inputs} raw)" if cost.additional_inputs else ""
    table.add_row(ROLE_LABELS["tasknet"] + extra, *_cells(cost.task_net))
    if cost.monolith_net is not None:
        table.add_row(ROLE_LABELS["monolith"], *_cells(cost.monolith_net))
    table.add_section()
    table.add_row("MAMMOTH sequential", "", "", "", count(cost.mammoth_sequential), style="bold")
    table.add_row("MAMMOTH total", "", "", "", count(cost.mammoth_total))
    if cost.monolith is not None:
        table.add_row("Sequential/monolith", "", "", "", percent(cost.ratio), style="bold")
    return table


def _err(x: float | None, digits: int = 2) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:,.{digits}f}"


def sweep_table(summary: SweepSummary, title: str = "Fitness by hidden units") -> Table:
    """One row per hidden-unit count: best test error across seeds (mean ± spread, min), epochs, cost."""
    metric = summary.metric_name
    table = Table(title=title, caption=(
        f"Test error: mean over seeds of each net's best summed squared output error on the "
        f"{summary.n_test} test exemplars; best epoch: mean epoch of that error. ★ lowest single error; "
        f"◆ lowest mean across seeds (the consistently good size)."),
        caption_justify="left")
    for col in ("Hidden", "Nets", "Test error", "± std", "Min", "Best epoch"):
        table.add_column(col, justify="right", no_wrap=True)
    if metric:
        table.add_column(SHORT_METRIC_LABELS.get(metric, metric), justify="right", no_wrap=True)
    for row in summary.by_hidden:
        mark = (" ★" if row.hidden == summary.best.hidden else "") + (
            " ◆" if row.hidden == summary.consistent_hidden else "")
        cells = [f"{row.hidden}{mark}", str(row.nets), _err(row.mean_best_test_error), _err(row.std_best_test_error),
                 _err(row.min_best_test_error), f"{row.mean_best_epoch:,.0f}"]
        if metric:
            cells.append(_err(row.mean_metric))
        table.add_row(*cells)
    return table


def best_net_lines(summary: SweepSummary) -> list[str]:
    b = summary.best
    lines = [
        f"Best net: {b.net} (seed {b.seed}), test error {_err(b.best_test_error)} at epoch {b.best_epoch}, "
        f"{count(b.weight_adjustments_to_best)} weight adjustments to reach it",
    ]
    if summary.metric_name and b.metric is not None:
        lines.append(f"          {METRIC_LABELS.get(summary.metric_name, summary.metric_name)}: {b.metric:.2f}")
    lines.append(
        f"Consistently best size: {summary.consistent_hidden} hidden units. "
        f"{len(summary.nets)} nets, {count(summary.weight_adjustments)} weight adjustments in "
        f"{summary.seconds:.1f} s ({summary.weight_adjustments / max(summary.seconds, 1e-9) / 1e6:,.1f} M/s)."
    )
    return lines


def bench_table(result: SweepBenchmark) -> Table:
    best_of = f", best of {result.repeat} runs" if result.repeat > 1 else ""
    table = Table(
        title=f"Figure 4 sweep: {result.nets} nets {result.inputs}-H-11, {result.epochs} epochs, "
              f"{result.n_train}+{result.n_test} exemplars, {result.threads} threads{best_of}",
        caption=(f"Per-net PyTorch loop: {_seconds(result.per_net_seconds)}. FP32 floor: "
                 f"{result.flops / 1e12:.2f} TFLOP at the measured FP32 GEMM rate for these shapes, "
                 f"{result.gemm_gflops:,.0f} GFLOP/s sustained over the workload = {result.floor_seconds:.2f} s "
                 f"({result.gemm_gflops_burst:,.0f} GFLOP/s in short bursts = {result.floor_seconds_burst:.2f} s). "
                 "'dual' trains layer 1 in exemplar coordinates: the same trajectory with fewer FLOPs."),
        caption_justify="left")
    for col in ("Engine", "Seconds", "Speed-up", "Weight adj./s", "GFLOP/s run", "% of GEMM rate",
                "% of burst rate", "× floor", "Best-error Δ vs fp32"):
        table.add_column(col, justify="right", no_wrap=True)
    for v in result.variants:
        delta = "—" if v.max_best_error_rel_diff_vs_fp32 is None else f"{v.max_best_error_rel_diff_vs_fp32:.2%}"
        table.add_row(f"{v.engine}/{v.precision}", f"{v.seconds:.2f}",
                      "—" if v.speedup is None else f"{v.speedup:.1f}×",
                      f"{v.weight_adjustments_per_second / 1e6:,.1f} M", f"{v.executed_gflops:,.0f}",
                      f"{v.fraction_of_gemm:.0%}", f"{v.fraction_of_gemm_burst:.0%}", f"{v.vs_fp32_floor:.2f}", delta)
    return table


def _seconds(s: float | None) -> str:
    return "not run" if s is None else f"{s:.2f} s"


def _age(s: float) -> str:
    return f"{s:.1f} s" if s < 10 else f"{s:.0f} s" if s < 120 else f"{s / 60:.0f} min"


def _ago(t: float | None) -> str:
    import time

    if t is None:
        return "—"
    s = max(0.0, time.time() - t)
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.0f} min"


def status_tables(st: StatusReply, nets: bool = True, workers: bool = True) -> list[Table]:
    """Runs, workers and nets of an ``angel status`` reply."""
    out = []
    runs = Table(title="Runs")
    for col in ("Run", "Name", "State", "Nets", "Done", "Running", "Queued", "Failed", "Best net", "Best test error"):
        runs.add_column(col, no_wrap=col in ("Run", "Best net"))
    for r in st.runs:
        state = f"{r.state}: {r.message}" if r.message else r.state
        done = f"{r.done} ({r.pruned} pruned)" if r.pruned else str(r.done)
        runs.add_row(r.run_id, r.name, state, str(r.nets), done, str(r.running), str(r.queued),
                     str(r.failed), r.best or "—", _err(r.best_test_error, 4))
    out.append(runs)
    if workers:
        w = Table(title=f"Workers (coordinator pid {st.coordinator.get('pid')}, up {_ago(time_ago(st))})")
        for col in ("Worker", "Host", "Speed (M w.a./s)", "Available", "Action", "Slots", "Threads", "Jobs", "Reason",
                    "Seen"):
            w.add_column(col)
        for x in sorted(st.workers, key=lambda x: -x.speed):
            jobs = [j + "".join(f" ({t})" for t in (x.job_devices.get(j), x.job_threads.get(j) and
                                                     f"{x.job_threads[j]} thr.") if t) for j in x.jobs]
            speed = f"{x.speed / 1e6:,.1f}"
            if len(x.devices) > 1:  # each device's own speed and slots
                speed = ", ".join(f"{d.device} {d.speed / 1e6:,.1f} x{d.slots}" for d in x.devices)
            w.add_row(x.worker_id, x.host, speed, "yes" if x.available else "no", x.action,
                      str(x.slots), str(x.threads) if x.threads else "—", ", ".join(jobs) or "—", x.reason,
                      _ago(x.seen))
        out.append(w)
    if workers and st.modules:
        m = Table(title="Modules")
        for col in ("Module", "Host", "PID", "Up", "Heartbeat", "Holds", "Doing"):
            m.add_column(col)
        for mod in st.modules:
            waited = [f"{k[:-4]} waits p95 {mod.waited_ms[k]:,.0f} ms" for k in mod.waited_ms if k.endswith("_p95")]
            m.add_row(mod.name, mod.host, str(mod.pid), _age(mod.uptime), _age(mod.heartbeat_age),
                      ", ".join(f"{k} {v:,}" for k, v in mod.queues.items()), "; ".join([mod.doing, *waited]))
        out.append(m)
    if nets and st.nets:
        shown = len(st.nets)
        title = "Nets" if st.nets_total <= shown else f"Nets ({shown} of {st.nets_total:,}: running first, then the " \
                                                      f"most recently updated; --limit 0 for all)"
        n = Table(title=title)
        routines = list(dict.fromkeys(k for row in st.nets for k in (row.fitness or {})))
        for col in ("Net", "Stage", "State", "Epoch", "Test error", "Best test error", "Best epoch", *routines,
                    "Worker", "Moves", "Updated"):
            n.add_column(col, no_wrap=col == "Net")
        for row in st.nets:
            got = row.fitness or {}
            n.add_row(row.net_id, row.stage, row.state, str(row.epoch), _err(row.test_error, 4),
                      _err(row.best_test_error, 4), "—" if row.best_epoch is None else str(row.best_epoch),
                      *(_err(got.get(r), 4) for r in routines), row.worker or "—", str(row.moves), _ago(row.updated))
        out.append(n)
    return out


def time_ago(st: StatusReply) -> float:
    import time

    return time.time() - float(st.coordinator.get("uptime", 0.0))
