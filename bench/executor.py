"""The Executor's placement decisions alone: how many starts per second it can decide, and what a
tick costs with a long queue and no free machine, at a fleet's size against a tenth of it.

    python bench/executor.py            # 500 machines x 2 slots, 50,000 queued jobs; baseline 50 / 5,000
    python bench/executor.py --json

Pure state (no bus, no processes): what is left is the scheduling algorithm itself. A linear
algorithm keeps "decisions per second" flat from the baseline to the full size; the per-tick cost
with nothing free must not grow with the queue.
"""

from __future__ import annotations

import argparse
import json
import random
import time

from angel.executor import ExecutorState


def measure(machines: int, jobs: int, slots: int = 2) -> dict[str, float]:
    rng = random.Random(0)
    ex = ExecutorState()
    for i in range(machines):
        ex.worker_status(f"w{i}", rng.uniform(1e6, 1e7), slots, True, 0.0)
    for j in range(jobs):
        ex.enqueue(f"job{j}", 1e6, 0.0)
    started, now = 0, 1.0
    t0 = time.perf_counter()
    while ex.queue:  # fill every slot, finish everything, repeat: the whole queue goes through
        cmds = ex.tick(now)
        starts = [c for c in cmds if type(c).__name__ == "StartJob"]
        started += len(starts)
        for c in starts:
            ex.started(c.job_id, c.worker_id, now)
            ex.finished(c.job_id)
        now += 0.2
    placing = time.perf_counter() - t0
    for j in range(jobs):  # a long queue and every slot busy: the common case on a busy farm
        ex.enqueue(f"wait{j}", 1e6, now)
    ex.tick(now)
    reps = 50
    t0 = time.perf_counter()
    for _ in range(reps):
        now += 0.2
        ex.tick(now)
    idle_tick = (time.perf_counter() - t0) / reps
    return {"machines": machines, "jobs": jobs, "starts": started, "placing_s": placing,
            "decisions_per_s": started / placing, "busy_tick_ms": idle_tick * 1e3}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--machines", type=int, default=500)
    ap.add_argument("--jobs", type=int, default=50_000)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    base = measure(max(1, a.machines // 10), max(1, a.jobs // 10))
    full = measure(a.machines, a.jobs)
    out = {"baseline": base, "full": full,
           "decisions_ratio": full["decisions_per_s"] / base["decisions_per_s"],
           "busy_tick_ratio": full["busy_tick_ms"] / base["busy_tick_ms"]}
    if a.json:
        print(json.dumps(out, indent=1))
        return
    for name, r in (("baseline", base), ("full", full)):
        print(f"{name:>8}: {r['machines']} machines, {r['jobs']:,} jobs: {r['decisions_per_s']:,.0f} starts decided/s, "
              f"a tick with every slot busy {r['busy_tick_ms']:.2f} ms")
    print(f"full / baseline: decisions/s x{out['decisions_ratio']:.2f} (flat = linear), "
          f"busy tick x{out['busy_tick_ratio']:.2f} (10x the jobs)")


if __name__ == "__main__":
    main()
