"""The report on the terminal: rich tables from :class:`~angel.report.data.Report`, and the
number formats the HTML page shares (one way of writing each figure everywhere)."""

from __future__ import annotations

import math
from collections.abc import Iterable

from rich.console import Console, Group, RenderableType
from rich.markup import escape
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from angel.report.data import ClosedLoop, CostTable, NetPick, PointRow, Report, StageBest
from angel.report.thesis import ThesisCheck, ThesisDrive, ThesisExperiment
from angel.tables import count

__all__ = ["err", "hours", "pct", "rate", "net_at", "consistent_text", "figure46_rows", "cost_rows",
           "report_renderables", "print_report", "status_text", "warnings_panel", "cautions_panel",
           "networks_said"]


def err(x: float | None, digits: int = 4) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.{digits}g}"


def hours(x: float | None) -> str:
    """``16.25 h``; under an hour in minutes, under a minute in seconds (measured runs are quick)."""
    if x is None or not math.isfinite(x):
        return "—"
    if abs(x) >= 1 or x == 0:
        return f"{x:,.2f} h"
    if abs(x) >= 1 / 60:
        return f"{60 * x:.3g} min"
    return f"{3600 * x:.3g} s"


def pct(x: float | None, digits: int = 1) -> str:
    return "—" if x is None else f"{x:.{digits}f}%"


def rate(x: float | None) -> str:
    return "—" if x is None else f"{x:,.0f}/h"


def net_at(p: NetPick | None, relative: bool = True) -> str:
    """``"9 hidden @ 141: 0.0312"``."""
    if p is None:
        return "—"
    if p.best_epoch is None:
        return f"{p.hidden} hidden: no result ({p.outcome})"
    e = p.relative_best_test_error if relative else p.best_test_error
    extra = f" +{p.extra_layers}" if p.extra_layers else ""
    return f"{p.hidden}{extra} hidden @ {p.best_epoch}: {err(e)}"


def consistent_text(b: StageBest) -> str:
    cp: PointRow | None = b.consistent_point
    if cp is None:
        return "—"
    spread = f" ± {err(cp.std_best_test_error / b.divisor, 3)}" if cp.std_best_test_error is not None else ""
    return f"{cp.hidden} hidden: mean {err(cp.relative_mean_best_test_error)}{spread} over {cp.nets}"


def _wa(p: NetPick | None) -> str:
    return "—" if p is None else count(p.weight_adjustments_to_peak)


def best_table(report: Report) -> Table:
    t = Table(title="Best nets per stage", caption=f"Errors: each stage's summed test error (squared error; "
              "cross-entropy where its train.loss is cross_entropy) / "
              f"({report.relative_to}) at "
              "each net's best epoch; picked on: the set that chose best epochs and winners (test: no validation "
              "set, so those test errors are optimistic); consistent = lowest mean best error across repeats. "
              "Weight adjustments to peak = connections x best epoch (x updates an epoch with mini-batches).", caption_justify="left")
    for col in ("Stage", "Nets", "Picked on", "Best net", "WA to peak", "Consistent size", "Its best repeat",
                "WA to peak", "Thesis"):
        t.add_column(col, justify="right" if col in ("Nets", "WA to peak") else "left")
    for b in report.best:
        thesis = f"{b.thesis.hidden} hidden @ {b.thesis.epochs} ({b.thesis.section})" if b.thesis else ""
        t.add_row(escape(f"{b.stage} ({b.kind})"), str(b.nets), b.selected_on, net_at(b.best), _wa(b.best),
                  consistent_text(b), net_at(b.consistent), _wa(b.consistent), escape(thesis))
    return t


def routine_table(report: Report) -> Table | None:
    """Per stage and fitness routine the Trainer followed: the net with the lowest value at its best
    epoch on the set that selected it, and its test value there (None: no stage has any)."""
    rows = [(b, r, p) for b in report.best for r, p in b.by_routine.items()]
    if not rows:
        return None
    t = Table(title="Best nets per fitness routine", caption="Each net at its best epoch (picked by its error on "
              "the set in 'Picked on'); ranked by the routine's value on that set, reported also on the test set.",
              caption_justify="left")
    for col in ("Stage", "Routine", "Picked on", "Net", "Best epoch", "On the picking set", "On test"):
        t.add_column(col, justify="right" if col in ("Best epoch", "On the picking set", "On test") else "left")
    for b, r, p in rows:
        sel, test = p.fitness_selected.get(r), p.fitness.get(r)
        t.add_row(escape(b.stage), escape(r), b.selected_on, escape(p.net_id), str(p.best_epoch),
                  "—" if sel is None else f"{sel:.4g}", "—" if test is None else f"{test:.4g}")
    return t


def surface_table(report: Report) -> Table:
    t = Table(title="Fitness surfaces (hidden units x epochs)",
              caption="Lowest cell: one net's lowest test error. Lowest mean: the cell with the lowest mean over "
                      "repeats, among cells every repeat reached. Training error beside it.", caption_justify="left")
    for col in ("Surface", "Hidden", "Epochs", "Repeats", "Lowest cell (test / train)", "Lowest mean ± std (train)"):
        t.add_column(col)
    for s in report.surfaces:
        b, m = s.best_cell, s.best_mean_cell
        cell = (f"{b.hidden} @ {b.epoch}: {err(b.relative_test_error)} / {err(b.relative_train_error)}"
                if b else "—")
        mean = (f"{m.hidden} @ {m.epoch}: {err(m.mean_test)}"
                + (f" ± {err(m.std_test, 3)}" if m.std_test is not None else "")
                + f" ({err(m.mean_train)}), n={m.n}") if m else "—"
        span = f"{s.hidden[0]}-{s.hidden[-1]}" if s.hidden else "—"
        eps = f"{s.epochs[0]}-{s.epochs[-1]} ({len(s.epochs)})" if s.epochs else "—"
        t.add_row(escape(s.slug), span, eps, ",".join(map(str, sorted(set(s.repeats)))), cell, mean)
    return t


def cost_rows(c: CostTable, thesis: ThesisExperiment | None) -> list[tuple[str, ...]]:
    """(role, stage, net, epochs, weights, weight adjustments, thesis net, thesis WA) per net."""
    out: list[tuple[str, ...]] = []
    labels = {"fenn": "FeNN", "tasknet": "Task Net", "monolith": "Monolith"}
    for r in c.rows:
        tn = thesis.net(r.stage) if thesis is not None else None
        slow = " (slowest)" if r.net_id == c.slowest_fenn else ""
        out.append((labels[r.role] + slow, r.stage, r.net, count(r.epochs), count(r.connections),
                    count(r.weight_adjustments), f"{tn.net} x {tn.epochs:,}" if tn else "",
                    count(tn.weight_adjustments) if tn else ""))
    return out


def figure46_rows(c: CostTable, thesis: ThesisExperiment | None) -> list[tuple[str, str, str]]:
    """(figure, this run, thesis as printed [computed]) rows of Figure 46 for one experiment."""
    s = c.savings
    f = thesis.figure46 if thesis is not None else None

    def th(printed: str | None, computed: str) -> str:
        if thesis is None:
            return ""
        if printed is None:
            return f"[{computed}]" if computed else ""
        return f"{printed}  [{computed}]" if computed else printed

    n = s.networks if s else 25
    own = f" (Figure 46's count; this run trained {c.monolith_nets})" if c.monolith_nets else ""
    own_task = f" (this run trained {c.task_nets} Task Nets)" if c.task_nets else ""
    rows = [
        ("Monolithic weight adjustments", count(c.monolith),
         th(f.monolith_printed if f else None, count(f.computed.monolith_weight_adjustments) if f else "")),
        ("Modular (MAMMOTH) weight adjustments", count(c.mammoth_sequential),
         th(f.modular_printed if f else None, count(f.computed.mammoth_weight_adjustments) if f else "")),
        ("MAMMOTH / monolith", pct(100 * c.ratio if c.ratio is not None else None),
         th(None, pct(100 * thesis.ratio) if thesis and thesis.ratio else "")),
        (f"Time to train {n} monolithic networks{own}", hours(s.monolith_hours if s else None),
         th(f.monolith_hours_printed if f else None, hours(f.computed.monolith_hours) if f else "")),
        (f"Time to train {n} modular networks{own_task}", hours(s.mammoth_hours if s else None),
         th(f.modular_hours_printed if f else None, hours(f.computed.mammoth_hours) if f else "")),
        ("Data-gathering overhead for MAMMOTH", hours(s.overhead_hours if s else None),
         th("2 h" if f else None, "7.7")),
        ("Time savings with modular networks",
         f"{pct(s.savings_percent, 0)} ({hours(s.savings_hours)})" if s else "—",
         th(f.savings_printed if f else None,
            f"{pct(f.computed.savings_percent, 0)}, {hours(f.computed.savings_hours)}" if f else "")),
    ]
    return rows


def networks_said(c: CostTable) -> str:
    """Where Figure 46's count of nets comes from, beside this run's own."""
    n = c.savings.networks if c.savings else 25
    return (f"{n} nets of each kind (the thesis's assumption, 7.7: five architectures, five nets each, to find one "
            f"good design; this run trained {c.monolith_nets} in {c.monolith_stage} and {c.task_nets} in "
            f"{c.experiment})")


def cost_table(c: CostTable, thesis: ThesisExperiment | None) -> Group:
    t = Table(title=escape(f"Cost to peak: {c.experiment} (MAMMOTH) vs {c.monolith_stage}"),
              caption="Epochs = best epoch. MAMMOTH = slowest FeNN + Task Net (FeNNs train in parallel). "
                      + (f"Thesis: {thesis.section}, nets recomputed from their architectures." if thesis else ""),
              caption_justify="left")
    heads = ["Role", "Stage", "Net", "Epochs", "Weights", "Weight adjustments"]
    if thesis:
        heads += ["Thesis net", "Thesis WA"]
    for h in heads:
        t.add_column(h, justify="right" if h in ("Epochs", "Weights", "Weight adjustments", "Thesis WA") else "left")
    for row in cost_rows(c, thesis):
        t.add_row(*[escape(x) for x in (row if thesis else row[:6])])
    t.add_row("MAMMOTH", "sequential", "", "", "", count(c.mammoth_sequential), *(
        ["", count(thesis.mammoth_sequential)] if thesis else []), style="bold")
    t.add_row("MAMMOTH", "total (all FeNNs)", "", "", "", count(c.mammoth_total), *(
        ["", count(thesis.mammoth_total)] if thesis else []))
    f = Table(title=escape(f"Time savings with MAMMOTH (Figure 46): {c.throughput.detail}"), caption_justify="left",
              caption=escape(f"{c.savings.networks if c.savings else 25} nets of each kind (the thesis's assumption, 7.7: "
                             "five architectures x five nets) at the throughput above; "
                             "MAMMOTH adds the data-gathering overhead. Thesis column: as printed [recomputed from "
                             "its architectures at 10 million an hour with its 2 h overhead]."))
    f.add_column("")
    f.add_column("This run", justify="right")
    if thesis:
        f.add_column(f"Thesis: {thesis.title}", justify="right")
    for a, b, c_ in figure46_rows(c, thesis):
        f.add_row(a, b, *([escape(c_)] if thesis else []))
    return Group(t, f)


def checks_table(checks: Iterable[ThesisCheck], title: str) -> Table:
    t = Table(title=escape(title), caption="Printed: as the thesis prints it. Computed: from the architecture it states "
              "(mammoth_core.accounting).", caption_justify="left")
    for h in ("Section", "Figure", "Printed", "Computed", "Why"):
        t.add_column(h, overflow="fold")
    for c in checks:
        t.add_row(c.section, escape(c.what), escape(c.printed), escape(c.computed_text), escape(c.note or ""))
    return t


def drive_tables(loop: ClosedLoop) -> list[RenderableType]:
    out: list[RenderableType] = []
    for sc in loop.scenarios:
        rows = [r for r in loop.rows if r.scenario == sc]
        thesis = next((d for d in loop.thesis if d.scenario == sc), None)
        t = Table(title=f"Closed loop on {sc}" + (f" (thesis {thesis.section} in brackets)" if thesis else ""),
                  caption="Deviation: |net - IODA| steering, % of the steering range. Distance: to the nearest "
                          "obstacle to avoid. Collisions per cycles driven.", caption_justify="left")
        t.add_column("")
        for r in rows:
            t.add_column(escape(r.driver), justify="right")

        def th(driver: str, what: str, thesis: ThesisDrive | None = thesis) -> str:
            if thesis is None:
                return ""
            row = next((x for x in thesis.rows if x.driver == driver), None)
            v = getattr(row, what) if row is not None else None
            if v is None:
                return ""
            return f" [{v:,}{'' if what == 'collisions' else ('%' if what == 'mean_deviation' else ' m')}]"

        t.add_row("Deviation", *[f"{r.mean_deviation:.1f}%{th(r.driver, 'mean_deviation')}" for r in rows])
        t.add_row("Avg minimum distance", *[f"{r.mean_min_distance:.2f} m{th(r.driver, 'mean_min_distance')}"
                                             for r in rows])
        t.add_row("# of collisions", *[f"{r.collisions:,}/{r.cycles:,}{th(r.driver, 'collisions')}" for r in rows])
        t.add_row("  per 1,000,000 cycles", *[f"{r.collisions_per_million:,.0f}" for r in rows])
        out.append(t)
        for z in (z for z in loop.z if z.scenario == sc):
            verdict = ("" if z.significant_1pct is None else
                       (" significant at 1%" if z.significant_1pct else " not significant at 1%"))
            out.append(Text(f"z ({z.sample1} minus {z.sample2}) = {err(z.z)}{verdict}"))
        if thesis is not None and thesis.z is not None:
            out.append(Text(f"thesis {thesis.section}: z = {thesis.z} (monolith minus MAMMOTH, a million cycles each)"))
    return out


def status_text(report: Report) -> str:
    """``finished``; otherwise the status with why (``active (being written by pid 7 on h)``)."""
    if report.status == "finished" or not report.status_detail:
        return report.status
    return f"{report.status} ({report.status_detail})"


def warnings_panel(report: Report) -> Panel | None:
    """What the report could not read or found inconsistent, for the top of the page; None if nothing."""
    if not report.warnings:
        return None
    n = len(report.warnings)
    body = Text("\n").join(Text.assemble("• ", (f"{w.file}: ", "bold") if w.file else "", w.detail)
                           for w in report.warnings)
    return Panel(body, title=f"The run's record is incomplete or inconsistent ({n} warning{'s' if n != 1 else ''})",
                 title_align="left", border_style="red", expand=False)


def cautions_panel(report: Report) -> Panel | None:
    """What to know before trusting the winners (chance level, still improving, ties); None if nothing."""
    if not report.cautions:
        return None
    n = len(report.cautions)
    body = Text("\n").join(Text.assemble("• ", c.message) for c in report.cautions)
    return Panel(body, title=f"Before you trust the winners ({n} caution{'s' if n != 1 else ''})",
                 title_align="left", border_style="yellow", expand=False)


def report_renderables(report: Report) -> list[RenderableType]:
    """Everything ``angel report`` prints, in order: the warnings first."""
    phases = ", ".join(f"{v} {k}" for k, v in sorted(report.phases.items()))
    head = Text.assemble((f"Run {report.run_id}", "bold"), f" ({report.name or 'unnamed descriptor'}): "
                         f"{status_text(report)}, {report.nets} nets ({phases or 'none'})")
    out: list[RenderableType] = [head]
    panel = warnings_panel(report)
    if panel is not None:
        out.insert(0, panel)
    caution = cautions_panel(report)
    if caution is not None:
        out.append(caution)
    if report.best:
        out.append(best_table(report))
        per_routine = routine_table(report)
        if per_routine is not None:
            out.append(per_routine)
    if report.surfaces:
        out.append(surface_table(report))
    for c in report.costs:
        out.append(cost_table(c, report.thesis))
    if report.thesis is not None:
        bad = report.thesis.discrepancies
        if bad:
            out.append(checks_table(bad, f"Where the thesis's arithmetic does not follow from its architectures "
                                         f"({report.thesis.title}, {report.thesis.section})"))
        else:
            out.append(Text(f"Thesis {report.thesis.section}: every printed figure follows from its architectures."))
    if report.closed_loop is not None:
        out.extend(drive_tables(report.closed_loop))
    out.append(Text(f"Throughput: {report.throughput.detail}"))
    for n in report.notes:
        out.append(Text(f"note: {n}", style="yellow"))
    return out


def print_report(report: Report, console: Console | None = None) -> None:
    console = console or Console()
    for r in report_renderables(report):
        console.print(r)
