"""DashboardView, the dashboard's pure state: net rows paged, sorted and filtered; curves from the
live rows; a stage's surface as the mean over repeats of each net's latest value at each epoch."""

from __future__ import annotations

import math

import pytest

from angel.dashboard import MAX_POINTS, DashboardView, hidden_of


def _row(net: str, epoch: int, err: float | None, state: str = "running", run: str = "r", stage: str = "s") -> dict:
    return {"run_id": run, "net_id": net, "stage": stage, "state": state, "epoch": epoch, "test_error": err,
            "best_test_error": err, "updated": float(epoch), "worker": "w1", "moves": 0}


def test_hidden_units_come_from_the_net_id() -> None:
    assert hidden_of("fenn/range/res2/256-3-11/lr0.1/r0") == 3
    assert hidden_of("task/w1.0/5-2-3/lr0.2/r0") == 2
    assert hidden_of("s/49-1/lr0.1/r0") == 0 and hidden_of("no-architecture") is None


def test_pages_sort_filter_and_put_missing_values_last() -> None:
    v = DashboardView()
    v.take_nets([_row(f"s/49-{h}-1/lr0.1/r{r}", 10 * h + r, None if h == 3 else 100.0 - h - r, run="r")
                 for h in (1, 2, 3) for r in (0, 1)] + [_row("t/9-2-1/lr0.1/r0", 5, 1.0, run="other")])
    page = v.page("r", 0, 4, "test_error", desc=False)
    assert page["total"] == 6 and [x["net_id"] for x in page["rows"]] == [
        "s/49-2-1/lr0.1/r1", "s/49-1-1/lr0.1/r1", "s/49-2-1/lr0.1/r0", "s/49-1-1/lr0.1/r0"]  # 97, 98, 98 (by id), 99
    last = v.page("r", 4, 4, "test_error", desc=True)["rows"]
    assert [x["test_error"] for x in last] == [None, None]  # no value: last, whichever way it sorts
    assert v.page("r", text="49-2")["total"] == 2 and v.page(None)["total"] == 7
    assert v.page("r", state="finished")["total"] == 0
    assert v.page("r", sort="no_such_column")["sort"] == "updated"


def test_curves_grow_by_new_epochs_and_are_thinned_when_full() -> None:
    v = DashboardView(max_points=8)
    for e in range(0, 200, 10):
        v.take_nets([_row("s/9-2-1/lr0.1/r0", e, 100.0 - e / 10)])
    v.take_nets([_row("s/9-2-1/lr0.1/r0", 190, 1.0)])  # the same epoch again: no new point
    c = v.curve("r", "s/9-2-1/lr0.1/r0")
    assert len(c["epochs"]) <= 8 and c["epochs"][0] == 0 and c["epochs"][-1] == 190
    assert c["epochs"] == sorted(c["epochs"]) and c["test_error"][-1] == 100.0 - 19
    assert MAX_POINTS >= 100


def test_the_surface_is_the_mean_over_repeats_of_each_net_s_latest_value() -> None:
    v = DashboardView()
    # h=2: two repeats; r1 arrives later. h=4: one net
    for e, a, b, c in ((0, 10.0, None, 8.0), (40, 6.0, 9.0, 4.0), (80, 2.0, 5.0, None)):
        rows = [_row("s/9-2-1/lr0.1/r0", e, a)]
        if b is not None:
            rows.append(_row("s/9-2-1/lr0.1/r1", e, b))
        if c is not None:
            rows.append(_row("s/9-4-1/lr0.1/r0", e, c))
        v.take_nets(rows)
    s = v.surface("r", "s")
    assert s["hidden"] == [2, 4] and s["nets"] == 3 and s["epochs"][0] == 0 and s["epochs"][-1] == 80
    col = {e: i for i, e in enumerate(s["epochs"])}
    assert s["z"][0][col[0]] == 10.0  # r1 had no point yet
    assert s["z"][0][col[40]] == pytest.approx((6.0 + 9.0) / 2)
    assert s["z"][0][col[80]] == pytest.approx((2.0 + 5.0) / 2)
    assert s["z"][1][col[80]] == 4.0  # its latest point, at 40
    mid = [e for e in s["epochs"] if 40 < e < 80][0]
    assert s["z"][0][col[mid]] == pytest.approx(7.5)
    assert v.surface("r", "s") is s  # kept until the next full status
    v.take_nets([_row("s/9-2-1/lr0.1/r0", 120, 1.0)])
    assert v.surface("r", "s") is not s and v.surface("r", "nothing")["nets"] == 0
    assert all(x is None or math.isfinite(x) for row in v.surface("r", "s")["z"] for x in row)
