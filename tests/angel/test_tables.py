"""``angel status`` tables: what a user reads, rendered by rich as the terminal shows it."""

from __future__ import annotations

from rich.console import Console

from angel import protocol as P
from angel.tables import status_tables


def _reply(nets: int, total: int, state: str = "running", message: str = "") -> P.StatusReply:
    rows = [P.NetRow(net_id=f"s/49-{i}-1/lr0.1/r0", run_id="r", stage="s", state="running", epoch=10 * i,
                     best_test_error=0.5, best_epoch=i, test_error=0.6, worker="w1", updated=None)
            for i in range(nets)]
    run = P.RunRow(run_id="r", name="demo", state=state, nets=total, done=0, running=nets, queued=total - nets,
                   failed=0, best=None, best_test_error=None, created=0.0, message=message)
    return P.StatusReply(coordinator={"pid": 1}, runs=[run], workers=[], nets=rows, nets_total=total)


def _text(st: P.StatusReply) -> str:
    console = Console(record=True, width=200)
    for t in status_tables(st):
        console.print(t)
    return console.export_text()


def test_a_page_of_nets_says_how_many_there_are() -> None:
    text = _text(_reply(3, 50_000))
    assert "Nets (3 of 50,000: running first, then the most recently updated; --limit 0 for all)" in text
    assert "s/49-2-1/lr0.1/r0" in text


def test_all_nets_shown_plainly() -> None:
    text = _text(_reply(3, 3))
    assert "Nets" in text and "of 3" not in text


def test_a_paused_run_says_why() -> None:
    text = _text(_reply(0, 4, state="paused", message="No space left on device (runs/runs/r)"))
    assert "paused: No space left on device" in text


def test_module_rows_say_how_long_messages_waited() -> None:
    from angel import protocol as P
    from angel.tables import status_tables

    row = P.ModuleRow(name="monitor", host="h", pid=1, uptime=5.0, heartbeat_age=0.1, doing="2 nets",
                      waited_ms={"fitness_p50": 1.0, "fitness_p95": 12.4, "fitness_max": 30.0})
    st = P.StatusReply(coordinator={"pid": 1}, runs=[], workers=[], nets=[], modules=[row])
    text = "".join(str(t.columns[-1]._cells) for t in status_tables(st, workers=True, nets=False)
                   if t.title == "Modules")
    assert "fitness waits p95 12 ms" in text
