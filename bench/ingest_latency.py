"""Fitness ingest while the NetMaker makes a MAMMOTH run's data and harvests its Task Net's:
does the Monitor's handling of live fitness wait for that work?

    python bench/ingest_latency.py                        # conflicting_site2, 20,000 exemplars per split
    python bench/ingest_latency.py --exemplars 5000

Starts a real `angel up` and one worker (2 slots, 1 thread each) and submits a long plain run
whose two jobs stream live fitness (10 messages a second each). After `--idle` s it reads the
Monitor's own figure of how long fitness messages waited in its queue before it handled them
(`waited_ms` of the monitor row in `angel status --json`, over the last 10 s): the baseline. Then
it submits a MAMMOTH run (a range FeNN and a Task Net, 1 epoch each) whose data set takes
seconds to make and whose Task Net data is harvested through the FeNN, and reads the same figure
when that run has finished (the last 10 s are then the busy ones, when the run took longer than
that). Prints both, and `angel status` latency in both windows. Nothing here asserts a speed.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import textwrap
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from angel.client import Client
from bench._farm import farm


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def _monitor_waits(client: Client) -> dict[str, float]:
    st = client.status(nets=False)
    row = next(m for m in st.modules if m.name == "monitor")
    return dict(row.waited_ms)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--exemplars", type=int, default=20_000)
    ap.add_argument("--idle", type=float, default=12.0, help="seconds of streaming before the MAMMOTH run")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="angel-ingest-") as tmp:
        stream, harvest = Path(tmp) / "stream.yaml", Path(tmp) / "harvest.yaml"
        stream.write_text(textwrap.dedent("""\
            name: stream
            max_bundle: 1
            data: {d: {generate: {scenario: edges, exemplars: 200, seed: 1}}}
            stages:
              s: {kind: plain, data: d, hidden: [2, 3], train: {max_epochs: 1000000, learning_rate: 0.1,
                  eval_every: 1, checkpoint_every: 0}}
            """))
        harvest.write_text(textwrap.dedent(f"""\
            name: harvest
            data: {{site2: {{generate: {{scenario: conflicting_site2, exemplars: {a.exemplars}, seed: 0}}}}}}
            stages:
              range_fenn: {{kind: fenn, data: site2, inputs: [range], hidden: [4], train: {{max_epochs: 1}}}}
              task: {{kind: tasknet, data: site2, fenns: [range_fenn], hidden: [2], train: {{max_epochs: 1}}}}
            """))
        with farm(Path(tmp), "--slots", "3", "--threads", "1") as client:
            s = client.submit(stream)
            assert s.ok, s.errors
            while sum(r.running for r in client.status(nets=False).runs) < 2:
                time.sleep(0.2)
            t0, idle_status = time.monotonic(), []
            while time.monotonic() - t0 < a.idle:
                t = time.perf_counter()
                client.status(nets=False)
                idle_status.append(time.perf_counter() - t)
                time.sleep(0.1)
            idle = _monitor_waits(client)
            h = client.submit(harvest)
            assert h.ok, h.errors
            t1, busy_status = time.monotonic(), []
            while True:
                t = time.perf_counter()
                st = client.status(nets=False)
                busy_status.append(time.perf_counter() - t)
                if any(r.run_id == h.run_id and r.state in ("finished", "failed") for r in st.runs):
                    break
                time.sleep(0.1)
            busy_s = time.monotonic() - t1
            time.sleep(1.0)  # the figure is recomputed once a second
            busy = _monitor_waits(client)
            state = next(r for r in client.status(nets=False).runs if r.run_id == h.run_id).state
    fig = {"exemplars": a.exemplars, "cpus": os.cpu_count(), "harvest_run_s": busy_s, "harvest_run": state,
           "idle_fitness_wait_ms": idle, "busy_fitness_wait_ms": busy,
           "idle_status_p95_ms": 1000 * _pct(idle_status, 0.95), "busy_status_p95_ms": 1000 * _pct(busy_status, 0.95)}
    if a.json:
        print(json.dumps(fig))
    else:
        def waits(w: dict[str, float]) -> str:
            return " ".join(f"{k.removeprefix('fitness_')} {w[k]:.1f} ms" for k in ("fitness_p50", "fitness_p95",
                                                                                   "fitness_max") if k in w) or "none"
        print(f"MAMMOTH run (conflicting_site2 x {a.exemplars} per split, FeNN + Task Net harvest): {state} in "
              f"{busy_s:.1f} s" + ("" if busy_s >= 10 else " (under 10 s: the busy figure also covers idle time)"))
        print(f"fitness waited in the Monitor's queue, idle:  {waits(idle)}")
        print(f"fitness waited in the Monitor's queue, busy:  {waits(busy)}")
        print(f"angel status p95: idle {fig['idle_status_p95_ms']:.1f} ms, busy {fig['busy_status_p95_ms']:.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
