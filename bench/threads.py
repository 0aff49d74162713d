"""A worker's torch threads on a loaded machine: the default (chosen from the cores other
processes leave free) against each fixed `--threads` choice, on the same job.

    python bench/threads.py                  # burner on every core, edges job, --threads 0 / 1 / cores
    python bench/threads.py --burners 1      # one busy core

For each setting it starts a real `angel up` and one `angel worker --threads T` (T = 0 is the
default) while `--burners` processes spin (a CPU burner: someone else's work on the machine),
submits the same plain edges job (4 nets in one bundle) and times it from submission to the end.
Prints the seconds for each setting and the default's ratio to the best fixed choice. Nothing
here asserts a speed.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import tempfile
import textwrap
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench._farm import farm


def _burn() -> None:
    os.nice(0)
    while True:
        pass


def _one(threads: int, epochs: int, tmp: Path) -> tuple[float, int]:
    desc = tmp / "edges.yaml"
    desc.write_text(textwrap.dedent(f"""\
        name: threads
        data: {{edges: {{generate: {{scenario: edges, exemplars: 2000, seed: 1}}}}}}
        stages:
          s: {{kind: plain, data: edges, hidden: [4, 8, 12, 16], train: {{max_epochs: {epochs}, learning_rate: 0.1,
              eval_every: 10}}}}
        """))
    with farm(tmp, "--threads", str(threads), "--id", "w1", tag=f"-{threads}") as client:
        used = client.status(nets=False).workers[0].threads
        t0 = time.monotonic()
        run = client.submit(desc)
        assert run.ok and run.run_id, run.errors
        client.wait(run.run_id, timeout=3600)
        return time.monotonic() - t0, used


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    cores = os.cpu_count() or 1
    ap.add_argument("--burners", type=int, default=cores, help="spinning processes (default: one per core)")
    ap.add_argument("--epochs", type=int, default=2000)
    ap.add_argument("--threads", type=int, nargs="+", default=sorted({0, 1, cores}),
                    help="settings to time (0 = the default)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    burners = [mp.Process(target=_burn, daemon=True) for _ in range(a.burners)]
    for b in burners:
        b.start()
    times: dict[int, tuple[float, int]] = {}
    try:
        with tempfile.TemporaryDirectory(prefix="angel-threads-") as tmp:
            for t in a.threads:
                times[t] = _one(t, a.epochs, Path(tmp))
    finally:
        for b in burners:
            b.terminate()
    fixed = {t: s for t, (s, _) in times.items() if t > 0}
    best = min(fixed, key=fixed.__getitem__) if fixed else None
    fig = {"cores": cores, "burners": a.burners, "epochs": a.epochs,
           "seconds": {str(t): s for t, (s, _) in times.items()}, "threads_chosen": times.get(0, (0, 0))[1],
           "best_fixed": best, "default_over_best": times[0][0] / fixed[best] if 0 in times and best else None}
    if a.json:
        print(json.dumps(fig))
        return 0
    print(f"{cores} cores, {a.burners} burner process(es); the same edges job (4 nets x {a.epochs} epochs):")
    for t, (s, used) in sorted(times.items()):
        label = f"default (chose {used} thread{'s' if used != 1 else ''})" if t == 0 else f"--threads {t}"
        print(f"  {label:<28} {s:7.1f} s")
    if fig["default_over_best"] is not None:
        print(f"default / best fixed (--threads {best}): {fig['default_over_best']:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
