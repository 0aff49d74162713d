"""Rich tables for the terminal. Data in, ``rich.table.Table`` out; printing is the caller's.

Formatting helpers (:func:`count`, :func:`percent`) are shared so every table writes numbers
the same way: thousands separators, ratios as percents.
"""

from __future__ import annotations

from collections.abc import Iterable

from rich.table import Table

from mammoth_core.accounting import MammothCost, NetCost, Role

__all__ = ["count", "percent", "ROLE_LABELS", "net_cost_table", "mammoth_cost_table"]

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
