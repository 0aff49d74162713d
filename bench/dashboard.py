"""The dashboard with 50,000 nets in a run: the page's first load and each update, in headless
Chromium, against the same page with 500 nets (a baseline in the same run).

    python bench/dashboard.py                      # 50,000 nets, baseline 500
    python bench/dashboard.py --nets 20000 --updates 10 --json

The Monitor is stood in for: the dashboard's poller gets status replies (as the Monitor's JSON)
made before the clock starts, a new one every second with every net 10 epochs on, so what is
measured is the dashboard's own work (parsing the 50,000 rows, keeping their curves, sorting a
page, making the surfaces) and the page's (fetching and drawing), on one machine. What a real
Monitor spends making a full status for 50,000 nets (about 1 s, bench/fleet.py) is apart from
it: the page never waits for it (the poller does, in the background).

* first load: from navigation to the page showing its first data (modules, runs, workers, the
  first page of nets): ``performance.now()`` when it first sets ``data-ready``; and to its plots
  drawn too (plotly.js, 4.8 MB, loads after the tables): ``data-plots``;
* update: each refresh after a pushed event (status, the nets page, the surface, drawn),
  ``data-refresh-ms``, over ``--updates`` of them; the median and the worst.

Nothing here asserts a time: it prints the figures and their ratio to the baseline.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
WORKERS = 500  # the simulated fleet bench/fleet.py runs
sys.path.insert(0, str(REPO))


def _snapshots(nets: int, count: int) -> list[bytes]:
    """``count`` status replies (JSON bytes) of one run of ``nets`` nets, each 10 epochs on."""
    hidden = 10
    per = max(1, nets // hidden)
    now = time.time()
    out = []
    for k in range(count):
        epoch = 10 * (k + 1)
        rows = []
        for h in range(1, hidden + 1):
            for i in range(per):
                err = 50.0 / h + 100.0 * math.exp(-epoch / (200.0 + i % 97)) + (i % 13) * 0.1
                rows.append({"net_id": f"s/49-{h}-1/lr{0.05 + 0.001 * (i % 100):.3f}/r{i // 100}", "run_id": "bench-run",
                             "stage": "s", "state": "running", "epoch": epoch, "best_test_error": err,
                             "best_epoch": epoch, "test_error": err, "worker": f"w{(h * per + i) % 500}",
                             "updated": now + k, "moves": 0, "fitness": None})
        out.append(json.dumps({
            "kind": "status_reply", "coordinator": {"pid": 1, "host": "bench", "runs_dir": "runs"},
            "runs": [{"run_id": "bench-run", "name": "bench", "state": "running", "nets": len(rows), "done": 0,
                      "running": len(rows), "queued": 0, "failed": 0, "best": rows[-1]["net_id"],
                      "best_test_error": 5.0, "created": now, "work_done": epoch, "work_planned": 10_000,
                      "stages": {"s": [epoch, 10_000]}}],
            "workers": [{"worker_id": f"w{i}", "host": "bench", "speed": 1e7, "available": True, "action": "run",
                         "reason": "", "slots": 1, "jobs": [], "seen": now} for i in range(WORKERS)],
            "modules": [], "nets": rows}).encode())
    return out


def measure(nets: int, updates: int) -> dict[str, float]:
    import uvicorn

    from angel.dashboard import DashboardView, Poller, make_app
    from tests.browser import Page

    snaps = _snapshots(nets, updates + 12)
    light = [json.dumps({**json.loads(s), "nets": []}).encode() for s in snaps]
    feed = itertools.count()
    state = {"k": 0}

    def ask(full: bool) -> dict[str, Any]:
        k = min(next(feed) // 1, len(snaps) - 1) if full else state["k"]
        state["k"] = k
        import pydantic_core

        out: dict[str, Any] = pydantic_core.from_json(snaps[k] if full else light[k])  # as angel.dashboard.serve
        return out

    view, lock = DashboardView(), threading.Lock()
    poller = Poller(view, lock, ask, every=1.0)
    nop = lambda *a: None  # noqa: E731  (no actions here)
    app = make_app(view, lock, "t", kill=nop, restart=nop, submit=nop, poller=poller)
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="off"))
    threading.Thread(target=server.run, daemon=True).start()
    while not server.started:
        time.sleep(0.05)
    poller.start()
    while not view._surfaces:  # the first full status is in and its surfaces made: a dashboard up a moment
        time.sleep(0.05)
    with tempfile.TemporaryDirectory() as tmp:
        page = Page(Path(tmp) / "profile", "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
                    "--proxy-server=127.0.0.1:9", "--proxy-bypass-list=127.0.0.1")
        try:
            page.goto(f"http://127.0.0.1:{port}/")
            first = float(page.wait("document.body && document.body.dataset.firstMs", timeout=60))
            plots = float(page.wait("document.body.dataset.plots === '1' && performance.now()", timeout=60))
            seen = int(page.eval("Number(document.body.dataset.refreshes || 0)"))
            times: list[float] = []
            parts: list[dict[str, float]] = []  # each update's steps: status, overview drawn, nets, surface
            deadline = time.monotonic() + 30 * updates
            while len(times) < updates and time.monotonic() < deadline:
                got = int(page.eval("Number(document.body.dataset.refreshes || 0)"))
                if got > seen:
                    seen = got
                    times.append(float(page.eval("document.body.dataset.refreshMs")))
                    parts.append(json.loads(page.eval("JSON.stringify(window.__angelTimes)")))
                time.sleep(0.02)
            errors = list(page.errors)
        finally:
            page.close()
            poller.stopping.set()
            server.should_exit = True
    if errors:
        raise SystemExit(f"the page raised: {errors[:3]}")
    steps = {k: statistics.median(p.get(k, math.nan) for p in parts) for k in ("status", "overview", "nets_fetch", "nets", "surface_fetch", "surface")} \
        if parts else {}
    return {"nets": float(len(view.nets)), "first_load_ms": first, "plots_drawn_ms": plots, "updates": float(len(times)),
            **{f"update_{k}_median_ms": v for k, v in steps.items()},
            "update_median_ms": statistics.median(times) if times else math.nan,
            "update_max_ms": max(times) if times else math.nan, "full_status_parse_s": poller.full_seconds}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nets", type=int, default=50_000)
    ap.add_argument("--baseline", type=int, default=500)
    ap.add_argument("--updates", type=int, default=8)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    base = measure(a.baseline, a.updates)
    big = measure(a.nets, a.updates)
    out = {"baseline": base, "big": big, "first_load_ratio": big["first_load_ms"] / base["first_load_ms"],
           "update_ratio": big["update_median_ms"] / base["update_median_ms"]}
    if a.json:
        print(json.dumps(out))
        return
    for name, r in (("baseline", base), ("big", big)):
        print(f"{int(r['nets']):>7,} nets: first load {r['first_load_ms']:7.1f} ms (plots by {r['plots_drawn_ms']:.0f} ms); updates ({int(r['updates'])}): median "
              f"{r['update_median_ms']:6.1f} ms, worst {r['update_max_ms']:6.1f} ms; the dashboard parsed a full "
              f"status in {r['full_status_parse_s']:.2f} s")
        print("          update steps (median ms): " + ", ".join(f"{k[7:-10]} {v:.0f}" for k, v in r.items()
                                                          if k.startswith("update_") and k.endswith("_median_ms")
                                                          and k != "update_median_ms"))
    print(f"ratios, {int(big['nets']):,} / {int(base['nets']):,} nets: first load {out['first_load_ratio']:.2f}x, "
          f"update {out['update_ratio']:.2f}x")


if __name__ == "__main__":
    main()
