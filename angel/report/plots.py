"""Drawing the report's data: matplotlib PNGs for papers, plotly figures for the HTML page.

Both libraries are imported inside the functions (matplotlib through its object API and the Agg
canvas, never pyplot's global state), so importing :mod:`angel.report` costs neither. Everything
drawn comes from :mod:`angel.report.data`; nothing here computes a figure the data does not hold.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from angel.report.data import CostTable, FitnessSurface, PointRow, StageBest

__all__ = [
    "MAX_SURFACE_EPOCHS", "surface_png", "best_png", "cost_png", "surface_figure", "heatmap_figure",
    "plotly_available",
]

F64 = npt.NDArray[np.float64]
MAX_SURFACE_EPOCHS = 240  # epoch columns drawn in 3-D (the thesis's Figure 4 drew 80); heat maps take 4x
_BEST = "#d62728"  # the lowest single cell
_MEAN = "#111111"  # the lowest mean cell


def _array(cells: Sequence[Sequence[float | None]]) -> F64:
    return np.array([[np.nan if x is None else x for x in row] for row in cells], dtype=float).reshape(
        len(cells), len(cells[0]) if cells else 0)


def _stride(n: int, most: int) -> npt.NDArray[np.int64]:
    """Column indexes to draw: every k-th, always the last."""
    if n <= most:
        return np.arange(n)
    idx = np.arange(0, n, math.ceil(n / most))
    return idx if idx[-1] == n - 1 else np.append(idx, n - 1)


def _hold(a: F64) -> F64:
    """Each row's NaNs after its first value replaced by the last value before them (a net that
    stopped keeps its last error), for 3-D surfaces that cannot draw holes."""
    out = a.copy()
    for row in out:
        last = np.nan
        for j, x in enumerate(row):
            if math.isfinite(x):
                last = x
            elif math.isfinite(last):
                row[j] = last
    return out


def _colour_range(*arrays: F64) -> tuple[float, float]:
    """Colour scale: the lowest value to the 90th percentile, so the first epochs' large errors
    do not flatten the region where the nets differ (higher values saturate)."""
    values = np.concatenate([a[np.isfinite(a)] for a in arrays]) if arrays else np.empty(0)
    if not values.size:
        return 0.0, 1.0
    lo, hi = float(values.min()), float(np.percentile(values, 90))
    return (lo, hi) if hi > lo else (lo, float(values.max()) if values.max() > lo else lo + 1.0)


def _short(label: str) -> str:
    return label.split(" (")[0] if "(SSE /" in label else label


# ------------------------------------------------------------------------------------------------
# matplotlib
# ------------------------------------------------------------------------------------------------
def _figure(w: float, h: float) -> Any:
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), dpi=110, layout="constrained")


def surface_png(s: FitnessSurface, path: str | Path) -> Path:
    """Figure 4 for one surface: the mean test error in 3-D (hidden units x epochs), heat maps of
    the mean test and training errors, and the curves of the best sizes, best cells marked."""
    import mpl_toolkits.mplot3d  # type: ignore[import-untyped,unused-ignore]  # noqa: F401  (the 3-D projection)

    path = Path(path)
    fig = _figure(13, 9.5)
    test, train = _array(s.mean_test), _array(s.mean_train)
    std = _array(s.std_test)
    epochs = np.asarray(s.epochs, dtype=float)
    hidden = np.asarray(s.hidden, dtype=float)
    fig.suptitle(f"{s.label}\n{s.z_label}", fontsize=10)
    if not s.epochs or not s.hidden:
        fig.text(0.5, 0.5, "no evaluated epochs", ha="center")
        fig.savefig(path)
        return path
    lo, hi = _colour_range(test, train)

    ax = fig.add_subplot(2, 2, 1, projection="3d")
    cols = _stride(len(epochs), MAX_SURFACE_EPOCHS)
    if len(hidden) > 1 and len(cols) > 1:
        x, y = np.meshgrid(epochs[cols], hidden)
        z = _hold(test)[:, cols]
        ax.plot_surface(x, y, np.ma.masked_invalid(z), cmap="viridis", vmin=lo, vmax=hi, linewidth=0.2,
                        edgecolor="k", alpha=0.9, antialiased=True)
    else:
        for i, h in enumerate(hidden):
            ok = np.isfinite(test[i])
            ax.plot(epochs[ok], np.full(ok.sum(), h), test[i][ok], color="C0")
    marks = []
    if s.best_cell is not None:
        marks.append((s.best_cell.epoch, s.best_cell.hidden, s.best_cell.relative_test_error, _BEST, "o"))
    if s.best_mean_cell is not None:
        marks.append((s.best_mean_cell.epoch, s.best_mean_cell.hidden, s.best_mean_cell.mean_test, _MEAN, "*"))
    for e, h, zval, colour, marker in marks:
        ax.scatter([e], [h], [zval], color=colour, s=50, marker=marker, depthshade=False)
    ax.set_xlabel("epochs")
    ax.set_ylabel("hidden units")
    ax.set_yticks(hidden if len(hidden) <= 12 else hidden[:: math.ceil(len(hidden) / 12)])
    ax.set_zlabel(_z_axis(s))
    ax.set_title("mean test error over repeats", fontsize=9)
    ax.view_init(elev=28, azim=-125)

    wide = _stride(len(epochs), 4 * MAX_SURFACE_EPOCHS)
    extent = (float(epochs[0]) - 0.5, float(epochs[-1]) + 0.5, float(hidden[0]) - 0.5, float(hidden[-1]) + 0.5)
    for k, (data, title) in enumerate(((test, "test error (mean over repeats)"),
                                       (train, "training error (mean over repeats)"))):
        hax = fig.add_subplot(2, 2, 2 + k)
        m = data[:, wide]
        mesh = hax.pcolormesh(_edges(epochs[wide]), _edges(hidden), np.ma.masked_invalid(m), cmap="viridis",
                              vmin=lo, vmax=hi, shading="flat")
        hax.set_xlim(extent[0], extent[1])
        hax.set_xlabel("epochs")
        hax.set_ylabel("hidden units")
        hax.set_yticks(hidden)
        hax.set_title(title, fontsize=9)
        if k == 1 and s.routine:  # a routine is followed on the held-out sets only
            hax.text(0.5, 0.5, f"{s.routine}: no training curve\n(followed on the validation and test sets)",
                     ha="center", va="center", transform=hax.transAxes, fontsize=9)
        _mark(hax, s)
        fig.colorbar(mesh, ax=hax, shrink=0.85, extend="max", label="clipped at the 90th percentile")

    cax = fig.add_subplot(2, 2, 4)
    shown = []
    for cell in (s.best_mean_cell, s.best_cell):
        if cell is not None and cell.hidden not in shown:
            shown.append(cell.hidden)
    for c, h in enumerate(shown[:2]):
        i = s.hidden.index(h)
        ok = np.isfinite(test[i])
        colour = f"C{c}"
        cax.plot(epochs[ok], test[i][ok], color=colour, label=f"{h} hidden: test (mean of {s.repeats[i]})")
        band = ok & np.isfinite(std[i])
        if band.any():
            cax.fill_between(epochs[band], (test[i] - std[i])[band], (test[i] + std[i])[band], color=colour,
                             alpha=0.2, linewidth=0)
        okt = np.isfinite(train[i])
        cax.plot(epochs[okt], train[i][okt], color=colour, linestyle="--", label=f"{h} hidden: training")
    _mark(cax, s, curves=True)
    # zoom to where the nets differ: the first epochs' large errors would flatten the rest
    plotted = np.concatenate([a[np.isfinite(a)] for a in (test[[s.hidden.index(h) for h in shown]],
                                                          train[[s.hidden.index(h) for h in shown]])]) if shown \
        else np.empty(0)
    if plotted.size:
        bottom, top = float(plotted.min()), max(hi, float(np.percentile(plotted, 75)))
        if top > bottom:
            cax.set_ylim(bottom - 0.05 * (top - bottom), top + 0.05 * (top - bottom))
    cax.set_xlabel("epochs")
    cax.set_ylabel(_short(s.z_label))
    cax.set_title("test vs training error (band: +/- 1 std across repeats; zoomed)", fontsize=9)
    cax.legend(fontsize=7, loc="upper right")
    fig.savefig(path)
    return path


def _edges(centres: F64) -> F64:
    if len(centres) == 1:
        return np.array([centres[0] - 0.5, centres[0] + 0.5])
    mid = (centres[1:] + centres[:-1]) / 2
    return np.concatenate([[centres[0] - (mid[0] - centres[0])], mid, [centres[-1] + (centres[-1] - mid[-1])]])


def _mark(ax: Any, s: FitnessSurface, curves: bool = False) -> None:
    if s.best_cell is not None:
        b = s.best_cell
        y = b.relative_test_error if curves else b.hidden
        ax.scatter([b.epoch], [y], color=_BEST, marker="o", s=36, zorder=5, edgecolor="white",
                   label=f"lowest net: {b.hidden} hidden @ {b.epoch}")
    if s.best_mean_cell is not None:
        m = s.best_mean_cell
        y = m.mean_test if curves else m.hidden
        ax.scatter([m.epoch], [y], color=_MEAN, marker="*", s=70, zorder=6, edgecolor="white",
                   label=f"lowest mean: {m.hidden} hidden @ {m.epoch}")
    if not curves:
        ax.legend(fontsize=7, loc="upper right")


def best_png(b: StageBest, path: str | Path) -> Path:
    """Best test error of every point's repeats against hidden units (mean +/- std), the
    consistent point and the best net marked: which size is consistently good."""
    path = Path(path)
    fig = _figure(7, 4.2)
    ax = fig.add_subplot(1, 1, 1)
    series: dict[tuple[object, ...], list[Any]] = {}
    for p in b.points:
        series.setdefault((tuple(p.extra_layers), p.learning_rate, p.momentum, tuple(p.parents)), []).append(p)
    for k, (key, pts) in enumerate(series.items()):
        pts = [p for p in pts if p.relative_mean_best_test_error is not None]
        if not pts:
            continue
        x = [p.hidden for p in pts]
        y = [p.relative_mean_best_test_error for p in pts]
        e = [(p.std_best_test_error or 0.0) / b.divisor for p in pts]
        extra = key[0]
        label = f"lr {key[1]}, m {key[2]}" + (f", extra {extra}" if extra else "")
        ax.errorbar(x, y, yerr=e, marker="o", capsize=3, color=f"C{k}", label=label)
        ax.scatter(x, [(p.min_best_test_error or math.nan) / b.divisor for p in pts], marker="v", color=f"C{k}",
                   alpha=0.5, s=18)
    if b.best is not None and b.best.relative_best_test_error is not None:
        ax.scatter([b.best.hidden], [b.best.relative_best_test_error], color=_BEST, s=60, zorder=5,
                   label=f"best net: {b.best.hidden} hidden @ {b.best.best_epoch}")
    if b.consistent_point is not None and b.consistent_point.relative_mean_best_test_error is not None:
        cp = b.consistent_point
        ax.scatter([cp.hidden], [cp.relative_mean_best_test_error], color=_MEAN, marker="*", s=120, zorder=6,
                   label=f"consistent: {cp.hidden} hidden (mean of {cp.nets})")
    sizes = sorted({p.hidden for p in b.points})
    if sizes and len(sizes) <= 24:
        ax.set_xticks(sizes)
    ax.set_xlabel("hidden units")
    ax.set_ylabel("best test error, relative" if b.divisor != 1.0 else "best test error (SSE)")
    ax.set_title(f"{b.stage} ({b.kind} on {b.data}): best test error, mean +/- std across repeats\n"
                 "(triangles: each architecture's best repeat)", fontsize=9)
    ax.legend(fontsize=7)
    fig.savefig(path)
    return path


def cost_png(t: CostTable, path: str | Path) -> Path:
    """Weight adjustments to peak: the monolith against MAMMOTH (slowest FeNN + Task Net) and
    every FeNN, and the hours for 25 nets of each where a throughput is known."""
    path = Path(path)
    panels = 2 if t.savings is not None else 1
    fig = _figure(6.5 * panels, 3.4)
    ax = fig.add_subplot(1, panels, 1)
    task = next(r for r in t.rows if r.role == "tasknet")
    slow = next(r for r in t.rows if r.net_id == t.slowest_fenn)
    labels, values, colours = [], [], []
    for r in t.rows:
        if r.role == "fenn":
            labels.append(f"FeNN {r.stage}\n{r.net} x {r.epochs}")
            values.append(r.weight_adjustments)
            colours.append("C2" if r.net_id == t.slowest_fenn else "C8")
    ax.barh(labels, values, color=colours)
    ax.barh([f"Task Net\n{task.net} x {task.epochs}"], [task.weight_adjustments], color="C1")
    ax.barh(["MAMMOTH\n(slowest FeNN + Task Net)"], [slow.weight_adjustments], color="C2")
    ax.barh(["MAMMOTH\n(slowest FeNN + Task Net)"], [task.weight_adjustments], left=[slow.weight_adjustments],
            color="C1")
    mono = next(r for r in t.rows if r.role == "monolith")
    ax.barh([f"monolith\n{mono.net} x {mono.epochs}"], [mono.weight_adjustments], color="C0")
    ax.set_xlabel("weight adjustments to peak")
    ratio = f" ({t.ratio:.0%} of the monolith)" if t.ratio is not None else ""
    ax.set_title(f"{t.experiment}: MAMMOTH {t.mammoth_sequential:,}{ratio}", fontsize=9)
    ax.tick_params(axis="y", labelsize=7)
    if t.savings is not None:
        s = t.savings
        bx = fig.add_subplot(1, 2, 2)
        bx.bar(["monolith"], [s.monolith_hours], color="C0")
        bx.bar(["MAMMOTH"], [s.mammoth_hours], color="C2", label="training")
        bx.bar(["MAMMOTH"], [s.overhead_hours], bottom=[s.mammoth_hours], color="C7", label="data gathering")
        bx.set_ylabel(f"hours for {s.networks} nets")
        pct = f"{s.savings_percent:.0f}%" if s.savings_percent is not None else "?"
        bx.set_title(f"at {s.throughput:,.0f} an hour: saves {pct} ({s.savings_hours:,.3g} h)", fontsize=9)
        bx.legend(fontsize=7)
    fig.savefig(path)
    return path


# ------------------------------------------------------------------------------------------------
# plotly
# ------------------------------------------------------------------------------------------------
def plotly_available() -> bool:
    try:
        import plotly  # type: ignore[import-untyped,import-not-found,unused-ignore]  # noqa: F401
    except ImportError:
        return False
    return True


def _go() -> Any:
    import plotly.graph_objects as go  # type: ignore[import-untyped,import-not-found,unused-ignore]

    return go


def _json_cells(a: F64) -> list[list[float | None]]:
    return [[None if not math.isfinite(x) else float(x) for x in row] for row in a.tolist()]


def surface_figure(s: FitnessSurface) -> Any:
    """An interactive 3-D surface of the mean test error (training error as a second surface,
    shown from the legend), the best cells marked. Returns a ``plotly.graph_objects.Figure``."""
    go = _go()
    test, train = _array(s.mean_test), _array(s.mean_train)
    cols = _stride(len(s.epochs), MAX_SURFACE_EPOCHS)
    x = [s.epochs[i] for i in cols]
    lo, hi = _colour_range(test, train)
    fig = go.Figure()
    fig.add_trace(go.Surface(x=x, y=s.hidden, z=_json_cells(test[:, cols]), colorscale="Viridis", name="test (mean)",
                             cmin=lo, cmax=hi,
                             showlegend=True, colorbar={"title": {"text": "test"}, "len": 0.7},
                             hovertemplate="%{y} hidden, epoch %{x}: %{z:.4g}<extra>test</extra>"))
    fig.add_trace(go.Surface(x=x, y=s.hidden, z=_json_cells(train[:, cols]), colorscale="Greys", opacity=0.6,
                             name="training (mean)", showlegend=True, showscale=False, visible="legendonly",
                             hovertemplate="%{y} hidden, epoch %{x}: %{z:.4g}<extra>training</extra>"))
    if s.best_cell is not None:
        b = s.best_cell
        fig.add_trace(go.Scatter3d(x=[b.epoch], y=[b.hidden], z=[b.relative_test_error], mode="markers",
                                   marker={"size": 6, "color": _BEST},
                                   name=f"lowest net: {b.hidden} hidden @ {b.epoch}"))
    if s.best_mean_cell is not None:
        m = s.best_mean_cell
        fig.add_trace(go.Scatter3d(x=[m.epoch], y=[m.hidden], z=[m.mean_test], mode="markers",
                                   marker={"size": 7, "color": _MEAN, "symbol": "diamond"},
                                   name=f"lowest mean: {m.hidden} hidden @ {m.epoch}"))
    fig.update_layout(
        title={"text": s.label, "font": {"size": 13}}, height=560, margin={"l": 0, "r": 0, "t": 40, "b": 0},
        legend={"x": 0, "y": 1},
        scene={"xaxis": {"title": {"text": "epochs"}}, "yaxis": {"title": {"text": "hidden units"}, "dtick": 1},
               "zaxis": {"title": {"text": _z_axis(s)}},
               "camera": {"eye": {"x": -1.6, "y": -1.6, "z": 0.9}}},
    )
    return fig


def heatmap_figure(s: FitnessSurface) -> Any:
    """Heat maps of the mean test and training errors over hidden units x epochs, one colour
    scale; hover shows the spread and the number of repeats. A ``plotly`` Figure."""
    go = _go()
    from plotly.subplots import make_subplots  # type: ignore[import-untyped,import-not-found,unused-ignore]

    test, train, std = _array(s.mean_test), _array(s.mean_train), _array(s.std_test)
    cols = _stride(len(s.epochs), 4 * MAX_SURFACE_EPOCHS)
    x = [s.epochs[i] for i in cols]
    n = np.asarray(s.n, dtype=float).reshape(test.shape)[:, cols]
    custom = np.dstack([np.nan_to_num(std[:, cols], nan=-1.0), n]).tolist()
    lo, hi = _colour_range(test, train)
    fig = make_subplots(rows=1, cols=2, shared_yaxes=True, horizontal_spacing=0.04,
                        subplot_titles=("test error, mean over repeats", "training error, mean over repeats"))
    fig.add_trace(go.Heatmap(x=x, y=s.hidden, z=_json_cells(test[:, cols]), customdata=custom, coloraxis="coloraxis",
                             hovertemplate="%{y} hidden, epoch %{x}: %{z:.4g} (std %{customdata[0]:.3g}, "
                                           "n %{customdata[1]})<extra>test</extra>"), row=1, col=1)
    fig.add_trace(go.Heatmap(x=x, y=s.hidden, z=_json_cells(train[:, cols]), coloraxis="coloraxis",
                             hovertemplate="%{y} hidden, epoch %{x}: %{z:.4g}<extra>training</extra>"), row=1, col=2)
    for col in (1, 2):
        if s.best_cell is not None:
            fig.add_trace(go.Scatter(x=[s.best_cell.epoch], y=[s.best_cell.hidden], mode="markers",
                                     marker={"color": _BEST, "size": 10, "line": {"color": "white", "width": 1}},
                                     name=f"lowest net: {s.best_cell.hidden} hidden @ {s.best_cell.epoch}",
                                     showlegend=col == 1, legendgroup="best"), row=1, col=col)
        if s.best_mean_cell is not None:
            fig.add_trace(go.Scatter(x=[s.best_mean_cell.epoch], y=[s.best_mean_cell.hidden], mode="markers",
                                     marker={"color": _MEAN, "size": 13, "symbol": "star",
                                             "line": {"color": "white", "width": 1}},
                                     name=f"lowest mean: {s.best_mean_cell.hidden} hidden @ {s.best_mean_cell.epoch}",
                                     showlegend=col == 1, legendgroup="mean"), row=1, col=col)
    fig.update_layout(height=380, margin={"l": 50, "r": 10, "t": 40, "b": 40},
                      coloraxis={"colorscale": "Viridis", "cmin": lo, "cmax": hi,
                                 "colorbar": {"title": {"text": "clipped at<br>90th pct"}}},
                      legend={"orientation": "h", "y": -0.2})
    fig.update_xaxes(title_text="epochs")
    fig.update_yaxes(title_text="hidden units", dtick=1, row=1, col=1)
    return fig


def pareto_figure(b: StageBest) -> Any:
    """Each ranked point of a stage: its mean best test error against the weight adjustments its
    repeats trained, the Pareto front drawn as a line (what an ``nsga2`` chooser searches for), the
    stage's chosen point marked. A ``plotly`` Figure."""
    go = _go()
    rows = [p for p in b.points if p.relative_mean_best_test_error is not None]
    front = sorted((p for p in rows if p.pareto), key=lambda p: p.mean_weight_adjustments)

    def text(p: PointRow) -> str:
        extra = (f" ({' + '.join(p.inputs)})" if p.inputs else "") + (f" 1/{p.resolution}" if p.resolution != 1 else "")
        extra += f" {p.connectivity}" if p.connectivity != "full" else ""
        return f"{p.net}{extra} lr {p.learning_rate:g}" if p.learning_rate is not None else f"{p.net}{extra}"

    fig = go.Figure()
    fig.add_trace(go.Scatter(x=[p.mean_weight_adjustments for p in rows],
                             y=[p.relative_mean_best_test_error for p in rows], mode="markers",
                             marker={"size": 8, "color": "#9aa5b1"}, name="points", text=[text(p) for p in rows],
                             hovertemplate="%{text}: %{y:.4g} for %{x:.3s} w.a.<extra></extra>"))
    fig.add_trace(go.Scatter(x=[p.mean_weight_adjustments for p in front],
                             y=[p.relative_mean_best_test_error for p in front], mode="lines+markers",
                             line={"shape": "hv", "color": _BEST}, marker={"size": 9, "color": _BEST},
                             name="Pareto front", text=[text(p) for p in front],
                             hovertemplate="%{text}: %{y:.4g} for %{x:.3s} w.a.<extra>front</extra>"))
    c = b.consistent_point
    if c is not None and c.relative_mean_best_test_error is not None:
        fig.add_trace(go.Scatter(x=[c.mean_weight_adjustments], y=[c.relative_mean_best_test_error], mode="markers",
                                 marker={"size": 13, "color": _MEAN, "symbol": "diamond-open"},
                                 name=f"consistent: {text(c)}"))
    fig.update_layout(title={"text": f"{b.stage}: error against cost", "font": {"size": 13}}, height=420,
                      margin={"l": 60, "r": 10, "t": 40, "b": 90}, legend={"orientation": "h", "y": -0.25},
                      xaxis={"title": {"text": "mean weight adjustments trained"}, "type": "log"},
                      yaxis={"title": {"text": "mean best test error (relative)"}})
    return fig


def _z_axis(s: FitnessSurface) -> str:
    """A surface's z axis in a few words: its routine, or its error (SSE or cross-entropy)."""
    if s.routine:
        return s.routine.replace("_", " ")
    if s.loss == "cross_entropy":
        return "cross-entropy / exemplar" if s.relative_to != "none" else "cross-entropy"
    return "relative summed error" if s.relative_to != "none" else "SSE"
