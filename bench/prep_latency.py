"""`angel status` while a large data set is made: does the Monitor wait for the data work?

    python bench/prep_latency.py                                     # edges, 100,000 exemplars per split (the most a descriptor may ask)
    python bench/prep_latency.py --scenario conflicting_site2 --exemplars 5000

Starts a real `angel up` (no workers: a run's data set is made as soon as its first job is) and
asks it `angel status` (no net rows) every `--every` s: first for `--idle` s with nothing to do
(the baseline), then from the submission of a one-net run whose data set takes seconds to make
until it is made. Prints the p50, p95 and max of both, the ratio of busy to idle, and how long
the data took. A Monitor that makes data sets on its own loop, or in its own process (where the
work holds the interpreter lock), answers late meanwhile; one whose NetMaker makes them does not.
Nothing here asserts a speed.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from angel.client import Client
from angel.local import free_endpoint, stop_router
from angel.router import read_pidfile


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def _sample(client: Client, until: object, every: float) -> list[float]:
    out = []
    while True:
        t = time.perf_counter()
        st = client.status(nets=False)
        out.append(time.perf_counter() - t)
        if until(st):  # type: ignore[operator]
            return out
        time.sleep(every)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="edges")
    ap.add_argument("--exemplars", type=int, default=100_000)
    ap.add_argument("--idle", type=float, default=5.0, help="seconds of baseline before the submission")
    ap.add_argument("--every", type=float, default=0.05)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="angel-prep-") as tmp:
        runs, ep = Path(tmp) / "runs", free_endpoint()
        desc = Path(tmp) / "prep.yaml"
        desc.write_text(textwrap.dedent(f"""\
            name: prep
            data: {{d: {{generate: {{scenario: {a.scenario}, exemplars: {a.exemplars}, seed: 1}}}}}}
            stages:
              s: {{kind: plain, data: d, hidden: [2], train: {{max_epochs: 1}}}}
            """))
        with open(Path(tmp) / "up.log", "ab") as out:
            up = subprocess.Popen([sys.executable, "-m", "angel.cli", "up", "--listen", ep, "--runs", str(runs)],
                                  stdout=out, stderr=subprocess.STDOUT, cwd=REPO, start_new_session=True)
        client = Client((ep,), timeout=60)
        try:
            client.wait_for_coordinator(120)
            time.sleep(3.0)  # the modules start and settle
            t0 = time.monotonic()
            idle = _sample(client, lambda st: time.monotonic() - t0 > a.idle, a.every)
            reply = client.submit(desc)
            assert reply.ok, reply.errors
            t1 = time.monotonic()
            seen = [False]

            def made(st: object) -> bool:  # its job appeared and its data is made
                rows = [r for r in st.runs if r.run_id == reply.run_id]  # type: ignore[attr-defined]
                preparing = int(st.coordinator.get("preparing_jobs", 0))  # type: ignore[attr-defined]
                seen[0] |= preparing > 0
                return seen[0] and preparing == 0 and bool(rows)

            busy = _sample(client, made, a.every)
            prep_s = time.monotonic() - t1
        finally:
            client.close()
            os.killpg(up.pid, signal.SIGINT)
            up.wait(60)
            info = read_pidfile(runs / "router.json")
            stop_router(runs, info.get("pid") if info else None)  # type: ignore[arg-type]
    fig = {"scenario": a.scenario, "exemplars": a.exemplars, "prep_s": prep_s, "cpus": os.cpu_count(),
           "idle_p50_ms": 1000 * _pct(idle, 0.5), "idle_p95_ms": 1000 * _pct(idle, 0.95),
           "idle_max_ms": 1000 * max(idle), "busy_p50_ms": 1000 * _pct(busy, 0.5),
           "busy_p95_ms": 1000 * _pct(busy, 0.95), "busy_max_ms": 1000 * max(busy), "busy_samples": len(busy)}
    fig["p95_ratio"] = fig["busy_p95_ms"] / max(1e-9, fig["idle_p95_ms"])
    if a.json:
        print(json.dumps(fig))
    else:
        print(f"data set: {a.scenario} x {a.exemplars} per split, made in {prep_s:.1f} s ({len(busy)} status samples)")
        print(f"angel status while idle:      p50 {fig['idle_p50_ms']:.1f} ms  p95 {fig['idle_p95_ms']:.1f} ms  "
              f"max {fig['idle_max_ms']:.1f} ms")
        print(f"angel status while it is made: p50 {fig['busy_p50_ms']:.1f} ms  p95 {fig['busy_p95_ms']:.1f} ms  "
              f"max {fig['busy_max_ms']:.1f} ms  (p95 {fig['p95_ratio']:.2f}x idle)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
