"""``report.html``: one self-contained page -- plotly.js embedded, the PNGs inline as data URIs,
no request to any network.

Each plot's figure is a JSON ``<script type="application/json">`` block that a small script hands
to ``Plotly.newPlot``; when every plot has rendered the script sets ``data-plots-rendered`` on
``<body>`` to the number drawn, and any script error lands in ``<pre id="report-errors">`` (and in
``data-report-errors``), so a headless browser can tell a rendered page from a broken one (see
``tests/angel/report/test_browser.py``). Without plotly installed the page still has every table
and PNG, and says why the interactive plots are missing.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from angel.report import tables as fmt
from angel.report.data import ClosedLoop, CostTable, FitnessSurface, Report, StageBest, StageRow
from angel.report.thesis import ThesisCheck, ThesisExperiment
from angel.tables import count

__all__ = ["render_html"]

_CSS = """
body { font: 14px/1.45 system-ui, -apple-system, "Segoe UI", sans-serif; margin: 0 auto; max-width: 1280px;
       padding: 16px 24px 64px; color: #1b1b1b; background: #fff; }
h1 { font-size: 22px; margin: 8px 0 4px; } h2 { font-size: 18px; margin: 28px 0 8px; border-bottom: 1px solid #ddd; }
h3 { font-size: 15px; margin: 20px 0 6px; }
table { border-collapse: collapse; margin: 6px 0 10px; font-variant-numeric: tabular-nums; }
th, td { border: 1px solid #d5d5d5; padding: 3px 8px; vertical-align: top; }
th { background: #f3f3f3; text-align: left; } td.num { text-align: right; white-space: nowrap; }
tr.total td { font-weight: 600; } tr.bad td { background: #fff1f0; } .ok { color: #1a7f37; } .bad { color: #c62828; }
.caption { color: #555; font-size: 12px; max-width: 1100px; } .plot { width: 100%; }
img.png { max-width: 100%; border: 1px solid #eee; } details { margin: 6px 0; }
.note { color: #8a5a00; } pre#report-errors { color: #c62828; white-space: pre-wrap; }
.warnings { border: 2px solid #c62828; background: #fff1f0; padding: 4px 14px; margin: 10px 0; }
.warnings h2 { border: 0; color: #c62828; margin: 6px 0; } .warnings li { margin: 3px 0; }
.cautions { border: 2px solid #b26a00; background: #fff8e1; padding: 4px 14px; margin: 10px 0; }
.cautions h2 { border: 0; color: #8a5300; margin: 6px 0; } .cautions li { margin: 3px 0; }
.grid { display: grid; grid-template-columns: 1fr; gap: 4px; }
.scroll { overflow-x: auto; max-width: 100%; } /* a wide table scrolls inside the page, not off it */
.pngs { display: flex; flex-wrap: wrap; gap: 8px; } .pngs img.png { width: calc(50% - 8px); }
"""

_BOOT = """
(function () {
  var errors = [];
  function record(text) {
    errors.push(text);
    if (document.body) { document.body.setAttribute('data-report-errors', String(errors.length)); }
    var pre = document.getElementById('report-errors');
    if (pre) { pre.textContent = errors.join('\\n'); }
  }
  window.addEventListener('error', function (e) { record('error: ' + e.message); });
  window.addEventListener('unhandledrejection', function (e) { record('rejected: ' + e.reason); });
  window.__angelReport = { record: record, errors: errors };
})();
"""

_DRAW = """
(function () {
  var blocks = document.querySelectorAll('script[type="application/json"][data-plot]');
  if (typeof Plotly === 'undefined') {
    if (blocks.length) { window.__angelReport.record('plotly.js is not on the page'); }
    document.body.setAttribute('data-plots-rendered', '0');
    return;
  }
  var jobs = [];
  blocks.forEach(function (block) {
    var fig = JSON.parse(block.textContent);
    var config = { responsive: true, displaylogo: false, showLink: false, toImageButtonOptions: { format: 'png' } };
    jobs.push(Plotly.newPlot(block.getAttribute('data-plot'), fig.data, fig.layout || {}, config));
  });
  Promise.all(jobs).then(function () {
    document.body.setAttribute('data-plots-rendered', String(jobs.length));
  }, function (e) { window.__angelReport.record('plot failed: ' + e); });
})();
"""


def _e(x: object) -> str:
    return html.escape(str(x), quote=True)


def _table(heads: Sequence[str], rows: Sequence[Sequence[object]], numeric: Sequence[int] = (),
           row_class: Sequence[str] | None = None, caption: str = "") -> str:
    out = ['<div class="scroll"><table><thead><tr>', *(f"<th>{_e(h)}</th>" for h in heads), "</tr></thead><tbody>"]
    for k, r in enumerate(rows):
        cls = f' class="{row_class[k]}"' if row_class and row_class[k] else ""
        out.append(f"<tr{cls}>")
        out.extend(f'<td class="num">{_e(c)}</td>' if i in numeric else f"<td>{_e(c)}</td>" for i, c in enumerate(r))
        out.append("</tr>")
    out.append("</tbody></table></div>")
    if caption:
        out.append(f'<div class="caption">{_e(caption)}</div>')
    return "".join(out)


def _png(path: Path | None, alt: str) -> str:
    if path is None or not path.is_file():
        return ""
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<img class="png" alt="{_e(alt)}" title="{_e(path.name)}" src="data:image/png;base64,{data}">'


def _fig_block(fig: Any, div: str) -> str:
    text = fig.to_json()
    text = text.replace("</", "<\\/")  # a JSON string may not end the script element
    return (f'<div id="{div}" class="plot"></div>'
            f'<script type="application/json" data-plot="{div}">{text}</script>')


def _pruning_text(s: StageRow) -> str:
    if s.pruner == "none":
        return ""
    if s.shadow:
        grid = s.weight_adjustments_full
        saved = f" ({s.would_save / grid:.0%} of every net to max_epochs)" if grid else ""
        won = (f"; it would have pruned the chosen net {s.pruned_winner}" if s.pruned_winner
               else "; the chosen net is not among them")
        return (f", shadow pruner {s.pruner}: would have pruned {len(s.would_prune)} of {s.nets} nets, saving "
                f"{count(s.would_save)} weight adjustments{saved}{won}")
    full = (f" of the {count(s.weight_adjustments_full)} every net to max_epochs would have"
            + (f" ({s.weight_adjustments_spent / s.weight_adjustments_full:.0%})" if s.weight_adjustments_full else "")
            if s.weight_adjustments_full is not None else "")
    rungs = "; ".join(f"epoch {r.epoch}: {r.pruned} of {r.judged} pruned" for r in s.rungs)
    return (f", pruner {s.pruner}: {len(s.pruned)} nets pruned, "
            f"{count(s.weight_adjustments_spent)} weight adjustments spent{full}" + (f" ({rungs})" if rungs else ""))


def _summary(r: Report) -> str:
    phases = ", ".join(f"{v} {k}" for k, v in sorted(r.phases.items())) or "none"
    rows = [
        ("Run", r.run_id), ("Descriptor", r.name or "(no name)"), ("Status", fmt.status_text(r)),
        ("Nets", f"{r.nets} ({phases})"),
        ("Stages", "; ".join(f"{s.name}: {s.kind} on {s.data}, {s.nets} nets"
                             + (f", {s.n_test} test exemplars" if s.n_test else "")
                             + f", trained {s.precision} ({s.engine} engine)" + _pruning_text(s) for s in r.stages)),
        ("Relative error", f"summed squared test error / ({r.relative_to})" if r.relative_to != "none"
         else "plain summed squared error (test-set size unknown)"),
        ("Work seen in the log", f"{count(r.work.weight_adjustments)} weight adjustments, {r.work.workers} workers, "
                                 f"{r.work.busy_hours * 3600:,.1f} s busy"),
        ("Throughput assumed", r.throughput.detail),
    ]
    if r.anomalies:
        rows.append(("Log anomalies", str(r.anomalies)))
    return _table(("", ""), rows)


def _best(r: Report) -> str:
    heads = ("Stage", "Kind", "Nets", "Picked on", "Best net", "WA to peak", "Consistent size", "Its best repeat",
             "WA to peak", "Chosen (winners.by)", "Thesis")
    rows = []
    for b in r.best:
        rows.append((b.stage, f"{b.kind} on {b.data}", b.nets, b.selected_on, fmt.net_at(b.best),
                     count(b.best.weight_adjustments_to_peak) if b.best else "—", fmt.consistent_text(b),
                     fmt.net_at(b.consistent), count(b.consistent.weight_adjustments_to_peak) if b.consistent else "—",
                     f"{b.chosen.net_id if b.chosen else '—'} ({b.winners_by})",
                     b.thesis.text if b.thesis else ""))
    return _table(heads, rows, numeric=(2, 5, 8), caption=(
        "Best net: the lowest best error of any net. Consistent: the architecture with the lowest mean best "
        "error across repeats (a failed repeat counts as infinitely bad), and that architecture's best repeat. "
        "Picked on: the set whose error chose best epochs and winners (test: no validation set, so the test "
        "errors shown are optimistic); the errors shown are test errors at the picked epochs, relative; weight "
        "adjustments to peak = connections x best epoch (x updates an epoch with mini-batches).")) + _by_routine(r)


def _by_routine(r: Report) -> str:
    """Per stage and fitness routine the Trainer followed, the net that routine ranks first."""
    rows = [(b.stage, name, b.selected_on, p.net_id, p.best_epoch,
             "—" if p.fitness_selected.get(name) is None else f"{p.fitness_selected[name]:.4g}",
             "—" if p.fitness.get(name) is None else f"{p.fitness[name]:.4g}")
            for b in r.best for name, p in b.by_routine.items()]
    if not rows:
        return ""
    return "<h3>Best nets per fitness routine</h3>" + _table(
        ("Stage", "Routine", "Picked on", "Net", "Best epoch", "On the picking set", "On test"), rows,
        numeric=(4, 5, 6), caption="Each net at its best epoch (picked by its error on the set in 'Picked on'); "
        "ranked by the routine's value on that set, reported also on the test set.")


def _repeats(r: Report, pngs: Mapping[str, Path], interactive: bool) -> str:
    images = "".join(_png(pngs.get(f"best-{b.stage}.png"), f"best test error per net of {b.stage}") for b in r.best)
    return f'<div class="pngs">{images}</div>' + "".join(_pareto(b, k, interactive) + _points(b)
                                                         for k, b in enumerate(r.best))


def _pareto(b: StageBest, k: int, interactive: bool) -> str:
    """The stage's points, error against cost, with their Pareto front (two ranked points or more)."""
    if not interactive or sum(p.relative_mean_best_test_error is not None for p in b.points) < 2:
        return ""
    from angel.report.plots import pareto_figure

    return _fig_block(pareto_figure(b), f"pareto-{k}")


def _points(b: StageBest) -> str:
    rows = [(p.net + (f" ({p.connectivity})" if p.connectivity != "full" else ""), p.learning_rate, p.momentum,
             " + ".join(p.parents) or " + ".join(p.inputs),
             "" if p.resolution == 1 else f"1/{p.resolution}", p.nets, p.failed,
             fmt.err(p.relative_mean_best_test_error),
             fmt.err(p.std_best_test_error / b.divisor if p.std_best_test_error is not None else None, 3),
             fmt.err(p.min_best_test_error / b.divisor if p.min_best_test_error is not None else None),
             f"{p.mean_best_epoch:.0f}" if p.mean_best_epoch is not None else "—", count(p.connections),
             count(round(p.mean_weight_adjustments)), "yes" if p.pareto else "")
            for p in b.points]
    marks = ["total" if b.consistent_point is not None and p == b.consistent_point else "" for p in b.points]
    return (f"<details><summary>{_e(b.stage)}: every architecture across repeats</summary>"
            + _table(("Net", "lr", "momentum", "Inputs", "Resolution", "Repeats", "Failed", "Mean best", "Std", "Min",
                      "Mean best epoch", "Weights", "Mean w.a. trained", "Pareto"), rows,
                     numeric=(5, 6, 7, 8, 9, 10, 11, 12), row_class=marks,
                     caption="Bold: the consistent architecture. Inputs: a Task Net's FeNNs, or the raw "
                             "modalities where the stage chooses them; resolution: the factor its images were "
                             "reduced by. Mean w.a. trained: weight adjustments its repeats "
                             "trained (connections x epochs), their mean; Pareto: no other architecture is as good on "
                             "both mean best error and that cost and better on one.") + "</details>")


def _cost(c: CostTable, thesis: ThesisExperiment | None, pngs: Mapping[str, Path]) -> str:
    heads = ["Role", "Stage", "Net", "Epochs to peak", "Weights", "Weight adjustments"]
    if thesis:
        heads += ["Thesis net", "Thesis WA (recomputed)"]
    rows: list[Sequence[object]] = [r if thesis else r[:6] for r in fmt.cost_rows(c, thesis)]
    extra = ["", count(thesis.mammoth_sequential)] if thesis else []
    rows.append(("MAMMOTH", "sequential: slowest FeNN + Task Net", "", "", "", count(c.mammoth_sequential), *extra))
    rows.append(("MAMMOTH", "total: all FeNNs + Task Net", "", "", "", count(c.mammoth_total),
                 *(["", count(thesis.mammoth_total)] if thesis else [])))
    classes = [""] * (len(rows) - 2) + ["total", ""]
    out = [f"<h3>{_e(c.experiment)} (MAMMOTH) against {_e(c.monolith_stage)}</h3>",
           _table(heads, rows, numeric=(3, 4, 5, 7), row_class=classes,
                  caption="Each net at its best epoch (the chosen nets of each stage's winners rule; the FeNNs are "
                          "the ones the chosen Task Net was trained on).")]
    heads46 = ["", "This run"] + ([f"Thesis: {thesis.title} (as printed [recomputed])"] if thesis else [])
    rows46 = [r if thesis else r[:2] for r in fmt.figure46_rows(c, thesis)]
    out.append(_table(heads46, rows46, numeric=(1, 2), caption=(
        f"Figure 46 for this run: {fmt.networks_said(c)}, throughput: "
        f"{c.throughput.detail}. Savings = monolith hours - (MAMMOTH hours + data-gathering overhead).")))
    out.append(_png(pngs.get(f"cost-{c.experiment}.png"), f"cost of {c.experiment}"))
    return "".join(out)


def _checks(checks: Sequence[ThesisCheck]) -> str:
    rows = [(c.section, c.what, c.printed, c.computed_text, "holds" if c.holds else "does not follow", c.note or "")
            for c in checks]
    return _table(("Section", "Figure", "Printed", "Computed from the architecture", "", "Why"), rows,
                  row_class=["" if c.holds else "bad" for c in checks])


def _thesis(t: ThesisExperiment) -> str:
    bad = t.discrepancies
    out = [f"<p>The thesis's {_e(t.title)} experiment ({_e(t.section)}): its nets, recomputed with "
           "<code>mammoth_core.accounting</code>.</p>",
           _table(("Role", "Stage", "Net", "Epochs", "Weights", "Weight adjustments"),
                  [(n.label, n.stage, n.net, n.epochs, count(n.connections), count(n.weight_adjustments))
                   for n in t.nets], numeric=(3, 4, 5))]
    if bad:
        out.append(f'<p class="bad">{len(bad)} printed figure{"s" if len(bad) != 1 else ""} do not follow from '
                   "the architectures:</p>")
        out.append(_checks(bad))
    else:
        out.append('<p class="ok">Every printed figure follows from the architectures.</p>')
    rows = [*t.checks, *(t.figure46.checks if t.figure46 else [])]
    out.append(f"<details><summary>Every figure checked ({len(rows)})</summary>{_checks(rows)}</details>")
    return "".join(out)


def _loop(loop: ClosedLoop) -> str:
    out = []
    for sc in loop.scenarios:
        rows = [r for r in loop.rows if r.scenario == sc]
        thesis = next((d for d in loop.thesis if d.scenario == sc), None)
        heads = ["", *(r.driver for r in rows)]
        body = [
            ("Deviation", *(f"{r.mean_deviation:.1f}%" for r in rows)),
            ("Avg minimum distance", *(f"{r.mean_min_distance:.2f} m" for r in rows)),
            ("# of collisions", *(f"{r.collisions:,}/{r.cycles:,}" for r in rows)),
            ("per 1,000,000 cycles", *(f"{r.collisions_per_million:,.0f}" for r in rows)),
        ]
        out.append(f"<h3>{_e(sc)}</h3>")
        out.append(_table(heads, body, numeric=tuple(range(1, len(heads))), caption=(
            "Deviation: |net - IODA| steering, % of the steering range; distance: to the nearest obstacle to avoid; "
            f"collisions per cycles driven. Source: {loop.source or 'given'}.")))
        zs = [z for z in loop.z if z.scenario == sc]
        if zs:
            out.append(_table(("Sample 1", "Sample 2", "z", "p", "Significant at 1%"),
                              [(z.sample1, z.sample2, fmt.err(z.z), fmt.err(z.p_value, 3),
                                "—" if z.significant_1pct is None else ("yes" if z.significant_1pct else "no"))
                               for z in zs], numeric=(2, 3)))
        if thesis is not None:
            trow = [
                ("Deviation", *(f"{x.mean_deviation}%" if x.mean_deviation is not None else "n/a" for x in thesis.rows)),
                ("Avg minimum distance", *(f"{x.mean_min_distance} m" if x.mean_min_distance is not None else "—"
                                           for x in thesis.rows)),
                ("# of collisions", *(f"{x.collisions:,}/{x.cycles:,}" if x.collisions is not None and x.cycles
                                      else "—" for x in thesis.rows)),
            ]
            z = f" z = {thesis.z} (monolith minus MAMMOTH)." if thesis.z is not None else ""
            out.append(_table(["Thesis " + thesis.section, *(x.driver for x in thesis.rows)], trow,
                              numeric=tuple(range(1, len(thesis.rows) + 1)), caption=f"As printed.{z}"))
            if thesis.checks:
                out.append(_checks(thesis.checks))
    return "".join(out)


def _surface(s: FitnessSurface, k: int, pngs: Mapping[str, Path], interactive: bool) -> str:
    out = [f'<h3 id="surface-{_e(s.slug)}">{_e(s.label)}</h3>']
    b, m = s.best_cell, s.best_mean_cell
    facts = []
    if b is not None:
        facts.append(f"lowest net: {b.hidden} hidden units at epoch {b.epoch}, test {fmt.err(b.relative_test_error)} "
                     f"(training {fmt.err(b.relative_train_error)}), {b.net_id}")
    if m is not None:
        spread = f" ± {fmt.err(m.std_test, 3)}" if m.std_test is not None else ""
        facts.append(f"lowest mean: {m.hidden} hidden units at epoch {m.epoch}, {fmt.err(m.mean_test)}{spread} over "
                     f"{m.n} repeat{'s' if m.n != 1 else ''} (training {fmt.err(m.mean_train)})")
    out.append(f'<div class="caption">{_e(s.z_label)}; ' + _e("; ".join(facts)) + "</div>")
    if interactive:
        from angel.report.plots import heatmap_figure, surface_figure

        out.append('<div class="grid">')
        out.append(_fig_block(surface_figure(s), f"plot-surface-{k}"))
        out.append(_fig_block(heatmap_figure(s), f"plot-heatmap-{k}"))
        out.append("</div>")
    out.append(_png(pngs.get(f"surface-{s.slug}.png"), f"fitness surface of {s.label}"))
    return "".join(out)


def _box(css: str, box_id: str, count: int, what: str, title: str, items: list[str], alert: bool = False) -> str:
    """A titled list above the report (record warnings, cautions); empty when there is nothing."""
    if not items:
        return ""
    role = ' role="alert"' if alert else ""
    return (f'<div class="{css}" id="{box_id}"{role} data-{css}="{count}">'
            f"<h2>{_e(title)} ({count} {what}{'s' if count != 1 else ''})</h2><ul>{''.join(items)}</ul></div>")


def _cautions(r: Report) -> str:
    return _box("cautions", "cautions", len(r.cautions), "caution", "Before you trust the winners",
                [f'<li data-kind="{_e(c.kind)}">{_e(c.message)}</li>' for c in r.cautions])


def _warnings(r: Report) -> str:
    return _box("warnings", "record-warnings", len(r.warnings), "warning",
                "The run's record is incomplete or inconsistent",
                [f"<li>{f'<b>{_e(w.file)}</b>: ' if w.file else ''}{_e(w.detail)}</li>" for w in r.warnings], alert=True)


def render_html(report: Report, pngs: Mapping[str, str | Path] | None = None) -> str:
    """The page for ``report``; ``pngs`` maps file names (``surface-<slug>.png``, ``best-<stage>.png``,
    ``cost-<experiment>.png``) to files to inline."""
    from angel.report.plots import plotly_available

    files = {k: Path(v) for k, v in (pngs or {}).items()}
    interactive = plotly_available() and bool(report.surfaces)
    title = f"ANGEL report: {report.name or report.run_id}"
    body = [f"<h1>{_e(title)}</h1>", _warnings(report), _summary(report), _cautions(report)]
    if report.notes:
        body.append("".join(f'<p class="note">note: {_e(n)}</p>' for n in report.notes))
    if not plotly_available() and report.surfaces:
        body.append('<p class="note">plotly is not installed here, so the interactive plots are missing '
                    "(pip install plotly); the PNGs below show the same data.</p>")
    if report.best:
        body += ["<h2>Best nets</h2>", _best(report)]
    if report.costs:
        body += ["<h2>Weight adjustments and time: MAMMOTH against the monolith</h2>"]
        body += [_cost(c, report.thesis, files) for c in report.costs]
    if report.thesis is not None:
        body += ["<h2>The thesis's arithmetic</h2>", _thesis(report.thesis)]
    if report.closed_loop is not None:
        body += ["<h2>Closed-loop driving</h2>", _loop(report.closed_loop)]
    if report.surfaces:
        body.append("<h2>Fitness surfaces: test error over hidden units x epochs</h2>")
        body.append('<div class="caption">As the thesis\'s Figure 4, one surface per stage and combination of extra '
                    "hidden layers, learning rate and momentum: the mean over repeats; training error beside test "
                    "error, so over-training shows where test error rises as training error falls. Red: the lowest "
                    "single net; black: the lowest mean. In 3-D, epochs after a net stopped hold its last value "
                    "(PNG) or are left empty (interactive).</div>")
        body += [_surface(s, k, files, interactive) for k, s in enumerate(report.surfaces)]
    if report.best:
        body += ["<h2>Consistency across repeats</h2>", _repeats(report, files, interactive)]
    body.append('<pre id="report-errors"></pre>')
    scripts = [f"<script>{_BOOT}</script>"]
    if interactive:
        from plotly.offline import get_plotlyjs  # type: ignore[import-untyped,import-not-found,unused-ignore]

        scripts.append(f"<script>{get_plotlyjs()}</script>")
    head = (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{_e(title)}</title>'
            '<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<style>{_CSS}</style>{''.join(scripts)}</head>")
    data = json.dumps({"run_id": report.run_id, "surfaces": len(report.surfaces)})
    return (f'{head}<body data-report="{_e(data)}">{"".join(body)}<script>{_DRAW}</script></body></html>')
