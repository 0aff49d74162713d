"""The coordinator at scale: a real `angel up` and a simulated fleet (angel/fleet.py), baseline at 1/10.

    python bench/fleet.py                                  # 500 workers / 50,000 nets, baseline 50 / 5,000
    python bench/fleet.py --workers 100 --nets 5000        # a couple of minutes on 2 cores
    python bench/fleet.py --sizes 50:2000,100:5000,200:20000 --json
    python bench/fleet.py --workers 100 --nets 5000 --baseline-scale 0 --profile prof/   # cProfile the coordinator
    git worktree add /tmp/base <commit>                    # a baseline: that commit's `angel up`,
    python bench/fleet.py --baseline-scale 0 --coordinator-code /tmp/base   # this checkout's fleet

Each size starts a coordinator as a real process (`python -m angel.cli up`, which starts its own
router), N simulated workers in `python -m angel.fleet` processes of `--per-process` each, and
submits one grid descriptor: a `plain` stage on the built-in edge images whose hidden units x
learning rates x repeats give M nets, bundled `--max-bundle` at a time. It waits for the run to
finish and reports, per size:

* starts/s: `net_started` events (one per bundle started) over the run, from the event log;
* fitness/s: fitness messages the coordinator counted (`messages` in its status) over the run;
* event-log bytes per net: the run's MCAP segments over its nets (and the fitness table,
  nets.jsonl and checkpoints, apart);
* `angel status` latency: StatusRequest without net rows (every `--sample-every` s) and with them
  (every `--nets-every` s), sampled during the run (these requests load the coordinator too), and
  of that latency the part spent waiting for the Monitor's loop (its own `waited_ms.rpc_p95`), as
  well as how long fitness messages and uploads waited there;
* the coordinator's peak RSS (VmHWM) and CPU seconds, from /proc;
* wall time from submit to `run_finished`, and worker utilisation (bundle-seconds on workers over
  workers x wall).

Sizes run one after another, smallest first; every figure is also given as its ratio to the first
size, next to what a coordinator whose costs grow linearly would give. Nothing here asserts a speed.
"""

from __future__ import annotations

import argparse
import json
import os
import pstats
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from angel import events as E
from angel.client import Client
from angel.exceptions import BusError
from angel.fleet import Fleet
from angel.local import free_endpoint, stop_router
from angel.router import read_pidfile
from angel.store import FileRunStore


@dataclass(frozen=True)
class Options:
    max_bundle: int = 20
    max_epochs: int = 50
    eval_every: int = 5
    checkpoint_every: int = 0  # 0: max_epochs (one snapshot, at the last epoch before it is evaluated)
    epochs_per_second: float = 50.0
    per_process: int = 50
    exemplars: int = 300
    sample_every: float = 1.0
    nets_every: float = 5.0
    timeout: float = 900.0
    profile: Path | None = None
    keep: Path | None = None
    coordinator_code: Path | None = None  # a checkout whose `angel up` runs (a baseline); the fleet is this one's


def descriptor(nets: int, workers: int, o: Options) -> tuple[str, int]:
    """A grid giving ``nets`` nets (rounded to a multiple of 10): hidden 1..10 x rates x repeats."""
    hidden = 10
    per_hidden = max(1, nets // hidden)
    repeats = max(r for r in range(1, 101) if per_hidden % r == 0)
    rates = per_hidden // repeats
    if rates > 100:
        raise SystemExit(f"--nets {nets}: at most 100,000 nets (10 hidden sizes x 100 rates x 100 repeats)")
    lrs = ", ".join(f"{0.05 + 0.001 * i:.3f}" for i in range(rates))
    concurrency = min(10_000, max(o.max_bundle * workers * 2, o.max_bundle))
    every = o.checkpoint_every or o.max_epochs  # at most max_epochs: one snapshot, just before the result
    text = textwrap.dedent(f"""\
        name: fleet-{workers}w-{nets}n
        concurrency: {concurrency}
        max_bundle: {o.max_bundle}
        data:
          edges:
            generate: {{scenario: edges, exemplars: {o.exemplars}, seed: 1}}
        stages:
          s:
            kind: plain
            data: edges
            hidden: {{from: 1, to: {hidden}}}
            repeats: {repeats}
            train: {{max_epochs: {o.max_epochs}, eval_every: {o.eval_every}, checkpoint_every: {every},
                     learning_rate: [{lrs}]}}
        """)
    return text, hidden * repeats * rates


def _proc_status(pid: int) -> dict[str, int]:
    """VmRSS / VmHWM in bytes, and CPU seconds (user + system) x 100, of a live process."""
    out: dict[str, int] = {}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            key, _, value = line.partition(":")
            if key in ("VmRSS", "VmHWM"):
                out[key] = int(value.split()[0]) * 1024
        fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
        out["cpu_ticks"] = int(fields[11]) + int(fields[12])
    except (OSError, ValueError, IndexError):
        pass
    return out


def _pct(values: list[float], q: float) -> float | None:
    if not values:
        return None
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def _size(path: Path, pattern: str) -> int:
    return sum(p.stat().st_size for p in path.glob(pattern) if p.is_file())


def run_size(workers: int, nets: int, o: Options, root: Path) -> dict[str, object]:
    runs = root / "coord"
    logs = root / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    ep = free_endpoint()
    prof = None
    cmd = [sys.executable]
    if o.profile is not None:
        o.profile.mkdir(parents=True, exist_ok=True)
        prof = o.profile / f"coordinator-{workers}w-{nets}n.prof"
        cmd += ["-m", "cProfile", "-o", str(prof)]
    cmd += ["-m", "angel.cli", "up", "--listen", ep, "--runs", str(runs)]
    code = o.coordinator_code or REPO
    with open(logs / "coordinator.log", "ab") as out:
        coord = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, cwd=code, start_new_session=True,
                                 env={**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(code)})
    fleet = Fleet(ep, workers, logs, per_process=o.per_process,
                  options=["--epochs-per-second", str(o.epochs_per_second)])
    client: Client | None = None
    result: dict[str, object] = {"workers": workers}
    try:
        client = Client((ep,), timeout=60)
        client.wait_for_coordinator(120)
        t = time.perf_counter()
        fleet.start()
        fleet.wait_ready(client.bus, timeout=300)
        while True:  # until the coordinator has heard every worker say it is available
            st = client.status(nets=False)
            if sum(1 for w in st.workers if w.available) >= workers:
                break
            if time.perf_counter() - t > 300:
                raise BusError("the coordinator did not see every simulated worker available")
            time.sleep(0.5)
        result["fleet_up_s"] = time.perf_counter() - t
        text, made = descriptor(nets, workers, o)
        desc = root / "fleet.yaml"
        desc.write_text(text)
        before = int(client.status(nets=False).coordinator["messages"])
        t0 = time.perf_counter()
        reply = client.submit(desc)
        if not reply.ok or reply.run_id is None:
            raise SystemExit("descriptor refused:\n" + "\n".join(reply.errors))
        run_id = reply.run_id
        submit_s = time.perf_counter() - t0
        light: list[float] = []
        full: list[float] = []
        waited: dict[str, list[float]] = {}  # the Monitor's own figures: queue waits over its last 10 s
        rss_max = 0
        next_full = time.perf_counter() + o.nets_every
        finished = False
        while time.perf_counter() - t0 < o.timeout:
            t = time.perf_counter()
            try:
                st = client.status(run_id, nets=False)
            except BusError:
                continue  # a status slower than the client's timeout: try again
            light.append(time.perf_counter() - t)
            for m in st.modules:
                if m.name == "monitor":
                    for k, v in m.waited_ms.items():
                        waited.setdefault(k, []).append(v)
            rss_max = max(rss_max, _proc_status(coord.pid).get("VmRSS", 0))
            if st.runs and st.runs[0].state == "finished":
                finished = True
                break
            if time.perf_counter() >= next_full:
                t = time.perf_counter()
                try:
                    client.status(run_id, nets=True)
                    full.append(time.perf_counter() - t)
                except BusError:
                    pass
                next_full = time.perf_counter() + o.nets_every
            time.sleep(max(0.0, o.sample_every - (time.perf_counter() - t)))
        wall = time.perf_counter() - t0
        t = time.perf_counter()
        final = client.status(run_id, nets=True)
        full.append(time.perf_counter() - t)
        proc = _proc_status(coord.pid)
        messages = int(final.coordinator["messages"]) - before
        run = final.runs[0]
        result.update({
            "nets": made, "run_id": run_id, "finished": finished, "done": run.done, "failed": run.failed,
            "wall_s": wall, "submit_s": submit_s, "messages": messages, "fitness_per_s": messages / wall,
            "status_light_median_s": _pct(light, 0.5), "status_light_p95_s": _pct(light, 0.95),
            "status_light_max_s": max(light) if light else None, "status_light_samples": len(light),
            "status_nets_median_s": _pct(full, 0.5), "status_nets_max_s": max(full) if full else None,
            "status_nets_samples": len(full), "status_nets_bytes": len(final.model_dump_json()),
            "coordinator_rss_peak_bytes": proc.get("VmHWM", rss_max), "coordinator_rss_sampled_max_bytes": rss_max,
            "coordinator_cpu_s": proc.get("cpu_ticks", 0) / os.sysconf("SC_CLK_TCK"),
            # the median over the samples of the Monitor's 10-s p95: how long a status request
            # waited for the loop (rpc) and a fitness message or report for its handling
            **{f"monitor_{k}_wait_p95_ms": _pct(waited.get(f"{k}_p95", []), 0.5) for k in ("rpc", "fitness", "report")},
        })
    finally:
        fleet.stop()
        if client is not None:
            try:
                client.shutdown()
            except BusError:
                pass
            client.close()
        try:
            coord.wait(120)  # a clean exit writes the profile
        except subprocess.TimeoutExpired:
            os.killpg(coord.pid, signal.SIGKILL)
            coord.wait(10)
        info = read_pidfile(runs / "router.json")
        router = info.get("pid") if info else None
        stop_router(runs, router if isinstance(router, int) else None)
    result["orphans"] = fleet.alive() + ([coord.pid] if coord.poll() is None else [])
    result.update(_from_log(runs, str(result["run_id"]), workers, float(result["wall_s"])))  # type: ignore[arg-type]
    if prof is not None and prof.exists():
        result["profile"] = str(prof)
        result["profile_top"] = profile_top(prof)
    return result


def _from_log(runs: Path, run_id: str, workers: int, wall: float) -> dict[str, object]:
    store = FileRunStore(runs / "runs")
    run_dir = runs / "runs" / run_id
    starts: list[int] = []
    began: dict[str, int] = {}
    busy_ns = 0
    refused = failed = fitness_events = 0
    finished: dict[str, int] = {}
    created = ended = None
    for ev in store.replay(run_id):
        if isinstance(ev, E.RunCreated):
            created = ev.time_ns
        elif isinstance(ev, E.RunFinished):
            ended = ev.time_ns
        elif isinstance(ev, E.NetStarted):
            starts.append(ev.time_ns)
            began[ev.bundle_id] = ev.time_ns
        elif isinstance(ev, E.NetQueued) and "refused" in ev.reason:
            refused += 1
        elif isinstance(ev, E.NetFailed):
            failed += 1
        elif isinstance(ev, E.Fitness):
            fitness_events += 1
            if ev.bundle_id in began:  # a bundle's curves are written when its result arrives
                busy_ns += ev.time_ns - began.pop(ev.bundle_id)
        elif isinstance(ev, E.NetFinished):
            for r in ev.results:
                finished[r.net_id] = finished.get(r.net_id, 0) + 1
    span = ((ended or 0) - (created or 0)) / 1e9 if created and ended else wall
    nets = max(1, len(finished))
    log_bytes = _size(run_dir, "events-*.mcap")
    return {
        "starts": len(starts), "starts_per_s": len(starts) / span if span > 0 else None,
        "refusals": refused, "net_failed_events": failed, "fitness_events": fitness_events,
        "nets_finished": len(finished), "nets_finished_twice": sum(1 for v in finished.values() if v > 1),
        "log_span_s": span, "utilisation": busy_ns / 1e9 / (workers * span) if span > 0 else None,
        "event_log_bytes": log_bytes, "event_log_bytes_per_net": log_bytes / nets,
        "fitness_table_bytes_per_net": _size(run_dir, "fitness-*.bin") / nets,
        "nets_jsonl_bytes_per_net": _size(run_dir, "nets.jsonl") / nets,
        "checkpoint_bytes_per_net": _size(run_dir / "checkpoints", "*") / nets,
    }


def profile_top(path: Path, n: int = 30) -> list[dict[str, object]]:
    """The coordinator's functions (angel/, mammoth_core/) with the most cumulative time."""
    st = pstats.Stats(str(path))
    rows = []
    for (file, line, func), (cc, nc, tt, ct, _) in st.stats.items():  # type: ignore[attr-defined]
        if "/angel/" in file or "/mammoth_core/" in file or "pydantic" in file:
            where = file.split("/main/", 1)[-1] if "/main/" in file else file.rsplit("/", 2)[-1]
            rows.append({"function": f"{where}:{line}({func})", "calls": nc, "tottime_s": tt, "cumtime_s": ct})
    rows.sort(key=lambda r: -float(r["cumtime_s"]))  # type: ignore[arg-type]
    return rows[:n]


# -- reporting -------------------------------------------------------------------------------
FIGURES = [  # (key, label, how a linear coordinator scales it: "k" workers ratio, "n" nets ratio, "1" constant)
    ("wall_s", "wall time, submit to finished (s)", "1"),
    ("starts_per_s", "bundles started / s", "k"),
    ("fitness_per_s", "fitness messages ingested / s", "k"),
    ("utilisation", "worker utilisation", "1"),
    ("event_log_bytes_per_net", "event-log bytes / net", "1"),
    ("checkpoint_bytes_per_net", "checkpoint bytes / net", "1"),
    ("status_light_median_s", "status latency, no net rows, median (s)", "n"),
    ("status_light_p95_s", "status latency, no net rows, p95 (s)", "n"),
    ("status_light_max_s", "status latency, no net rows, max (s)", "n"),
    ("monitor_rpc_wait_p95_ms", "of which in the Monitor's queue, p95 (ms)", "n"),
    ("monitor_fitness_wait_p95_ms", "fitness wait in the Monitor's queue, p95 (ms)", "n"),
    ("monitor_report_wait_p95_ms", "upload wait in the Monitor's queue, p95 (ms)", "n"),
    ("status_nets_median_s", "status latency, with net rows, median (s)", "n"),
    ("status_nets_max_s", "status latency, with net rows, max (s)", "n"),
    ("coordinator_rss_peak_bytes", "coordinator peak RSS (MB)", "n"),
    ("coordinator_cpu_s", "coordinator CPU (s)", "n"),
    ("refusals", "assignments refused", "n"),
]


def report(results: list[dict[str, object]]) -> str:
    base = results[0]
    lines = [f"machine: {os.cpu_count()} CPUs; sizes: "
             + ", ".join(f"{r['workers']} workers / {r['nets']} nets" for r in results)]
    head = f"{'figure':<44}" + "".join(f"{str(r['workers']) + 'w/' + str(r['nets']):>14}" for r in results)
    if len(results) > 1:
        head += f"{'ratio':>10}{'linear':>9}"
    lines.append(head)
    k = float(results[-1]["workers"]) / float(base["workers"])  # type: ignore[arg-type]
    n = float(results[-1]["nets"]) / float(base["nets"])  # type: ignore[arg-type]
    for key, label, ideal in FIGURES:
        vals = [r.get(key) for r in results]
        scale = 1e6 if key.endswith("rss_peak_bytes") else 1.0
        cells = "".join(f"{'-' if v is None else f'{float(v) / scale:.4g}':>14}" for v in vals)  # type: ignore[arg-type]
        line = f"{label:<44}{cells}"
        if len(results) > 1 and vals[0] not in (None, 0) and vals[-1] is not None:
            line += f"{float(vals[-1]) / float(vals[0]):>10.3g}"  # type: ignore[arg-type]
            line += f"{ {'k': k, 'n': n, '1': 1.0}[ideal]:>9.3g}"
        lines.append(line)
    for r in results:
        lines.append(f"{r['workers']}w/{r['nets']}: finished={r['finished']} nets finished {r['nets_finished']} "
                     f"(twice: {r['nets_finished_twice']}), failed events {r['net_failed_events']}, "
                     f"fleet up {float(r['fleet_up_s']):.1f} s, orphans {r['orphans']}")  # type: ignore[arg-type]
        for row in r.get("profile_top", [])[:15]:  # type: ignore[attr-defined]
            lines.append(f"    {row['cumtime_s']:8.2f} s cum {row['tottime_s']:8.2f} s own {row['calls']:>9}  "
                         f"{row['function']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=500)
    ap.add_argument("--nets", type=int, default=50_000)
    ap.add_argument("--baseline-scale", type=float, default=10.0,
                    help="also run workers/S and nets/S first, as the baseline (0: no baseline)")
    ap.add_argument("--sizes", default="", help="W:M,W:M,... instead of --workers/--nets/--baseline-scale")
    ap.add_argument("--max-bundle", type=int, default=Options.max_bundle)
    ap.add_argument("--max-epochs", type=int, default=Options.max_epochs)
    ap.add_argument("--eval-every", type=int, default=Options.eval_every)
    ap.add_argument("--checkpoint-every", type=int, default=Options.checkpoint_every)
    ap.add_argument("--epochs-per-second", type=float, default=Options.epochs_per_second)
    ap.add_argument("--per-process", type=int, default=Options.per_process, help="simulated workers per process")
    ap.add_argument("--sample-every", type=float, default=Options.sample_every)
    ap.add_argument("--nets-every", type=float, default=Options.nets_every)
    ap.add_argument("--timeout", type=float, default=Options.timeout, help="give up on a size after this many s")
    ap.add_argument("--profile", type=Path, help="run each coordinator under cProfile, writing its .prof here")
    ap.add_argument("--coordinator-code", type=Path,
                    help="a checkout of another commit whose `angel up` to measure (a baseline: "
                         "`git worktree add /tmp/base <commit>`); the simulated fleet stays this checkout's")
    ap.add_argument("--keep", type=Path, help="keep each size's runs and logs under this folder")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.sizes:
        sizes = [(int(w), int(m)) for w, m in (s.split(":") for s in a.sizes.split(","))]
    elif a.baseline_scale > 0:
        sizes = [(max(1, round(a.workers / a.baseline_scale)), max(10, round(a.nets / a.baseline_scale))),
                 (a.workers, a.nets)]
    else:
        sizes = [(a.workers, a.nets)]
    o = Options(a.max_bundle, a.max_epochs, a.eval_every, a.checkpoint_every, a.epochs_per_second, a.per_process,
                sample_every=a.sample_every, nets_every=a.nets_every, timeout=a.timeout, profile=a.profile,
                coordinator_code=a.coordinator_code,
                keep=a.keep)
    results = []
    for w, m in sizes:
        print(f"-- {w} simulated workers, {m} nets", file=sys.stderr, flush=True)
        if a.keep is not None:
            root = a.keep / f"{w}w-{m}n"
            root.mkdir(parents=True, exist_ok=True)
            results.append(run_size(w, m, o, root))
        else:
            with tempfile.TemporaryDirectory(prefix="angel-fleet-") as tmp:
                results.append(run_size(w, m, o, Path(tmp)))
        print(json.dumps({k: v for k, v in results[-1].items() if k != "profile_top"}), file=sys.stderr, flush=True)
    if a.json:
        print(json.dumps({"cpus": os.cpu_count(), "options": {k: str(v) for k, v in vars(a).items()},
                          "sizes": results}, indent=1))
    else:
        print(report(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
