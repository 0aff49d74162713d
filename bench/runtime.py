"""Benchmarks of the distributed runtime, each against a baseline measured in the same run.

    python bench/runtime.py dispatch     # submit -> first epoch (runs 2.5 s apart, and back to back), and the
                                         # Trainer processes that served them, vs a bare Python+torch start
    python bench/runtime.py fitness      # fitness messages/s the coordinator ingests, vs the bus alone
    python bench/runtime.py sweep        # Figure 4 through a coordinator and 2 workers, vs fused in-process
    python bench/runtime.py sweep --repeat 3   # three rounds: the median round and the best
    python bench/runtime.py defaults     # 72 digits-like nets, default settings, `angel run`, vs fused
    python bench/runtime.py prefetch     # a job on a second data set: start -> first epoch, with the data
                                         # fetched ahead while the first stage trains vs `--no-prefetch`
    python bench/runtime.py all [--json]

Real processes on 127.0.0.1 (a router, a coordinator, worker daemons, Trainers). Nothing here
asserts a speed: it prints the figures and their ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import mammoth_core._numerics  # noqa: F401  (flush denormals before torch starts its threads)
from angel import protocol as P
from angel.bus import Bus, BusConfig, open_router
from angel.local import LocalFarm, free_endpoint


def _descriptor(path: Path, text: str) -> Path:
    path.write_text(textwrap.dedent(text))
    return path


def _farm_cpu(farm: LocalFarm) -> float:
    """CPU-seconds used so far by the farm's processes (those whose command line names its
    endpoint or its run store: the modules, the router, the workers, their Trainers)."""
    from workers.probes import PROC, _cpu_ticks

    marks, pids = (farm.endpoint.encode(), str(farm.runs).encode()), []
    for d in PROC.iterdir():
        if d.name.isdigit():
            try:
                if any(m in (d / "cmdline").read_bytes() for m in marks):
                    pids.append(int(d.name))
            except OSError:
                continue
    return sum(_cpu_ticks(pids, PROC).values()) / os.sysconf("SC_CLK_TCK")


def _settled(farm: LocalFarm, timeout: float = 60.0) -> None:
    """Wait until the farm is warm: every worker has a Trainer waiting (imports done, session
    open) and its processes use under 5% of a core for a second (the workers' speed probes and
    the Trainers' start are over). A farm is a long-running service; what a submission meets is
    a warm one."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        before = _farm_cpu(farm)
        time.sleep(1.0)
        if _farm_cpu(farm) - before < 0.05 and len(farm.trainer_pids()) >= farm.n_workers:
            return
    raise RuntimeError(f"the farm did not settle within {timeout:g} s; logs in {farm.log_dir}")


def dispatch(repeats: int = 5, gap: float = 2.5, code: Path | None = None) -> dict[str, float]:
    """Seconds from `submit` to the first reported epoch, one worker, run after run, each submitted
    ``gap`` seconds after the last one ended (0: back to back); and how many Trainer processes
    served them (each start costs ~1.2 CPU-seconds). ``code``: a checkout of another commit whose
    coordinator and worker to measure (a baseline)."""
    saved, cwd = os.environ.get("PYTHONPATH"), os.getcwd()
    if code is not None:  # the farm's processes run that code (``python -m`` looks in its folder first); this client ours
        os.environ["PYTHONPATH"] = str(code)
        os.chdir(code)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        farm = LocalFarm(root / "farm", 1)
        farm.start()
        client = farm.client()
        seen: set[int] = set()
        watching = threading.Event()

        def watch() -> None:
            while not watching.wait(0.05):
                seen.update(farm.trainer_pids())

        threading.Thread(target=watch, daemon=True).start()
        try:
            farm.wait_for_workers(client)
            _settled(farm)
            times = []
            for i in range(repeats):
                desc = _descriptor(root / f"d{i}.yaml", f"""\
                    name: dispatch{i}
                    data:
                      edges: {{generate: {{scenario: edges, exemplars: 200, seed: {i}}}}}
                    stages:
                      s: {{kind: plain, data: edges, hidden: [3], train: {{max_epochs: 2000, learning_rate: 0.1}}}}
                    """)
                got: list[float] = []
                ev = threading.Event()

                def on_fitness(m, got=got, ev=ev):  # type: ignore[no-untyped-def]
                    if not got:
                        got.append(time.perf_counter())
                        ev.set()

                client.bus.subscribe(P.K_JOB_FITNESS, on_fitness)
                time.sleep(0.3 if i == 0 else gap)  # let the subscription reach the router
                t0 = time.perf_counter()
                reply = client.submit(desc)
                assert reply.ok, reply.errors
                if not ev.wait(60):
                    raise RuntimeError(f"no epoch reported within 60 s; logs in {farm.log_dir}: "
                                       + (farm.log_dir / "coordinator.log").read_text()[-2000:])
                times.append(got[0] - t0)
                client.wait(reply.run_id or "", timeout=120)
        finally:
            watching.set()
            client.close()
            farm.stop()
            os.chdir(cwd)
            if saved is None:
                os.environ.pop("PYTHONPATH", None)
            else:
                os.environ["PYTHONPATH"] = saved
    # baseline: what any scheduler that starts a fresh process per job pays before epoch 0
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import torch; x = torch.rand(200, 49) @ torch.rand(49, 3)"], check=True)
    bare = time.perf_counter() - t0
    times.sort()
    return {"runs": float(repeats), "gap_s": gap, "dispatch_median_s": times[len(times) // 2],
            "dispatch_min_s": times[0], "dispatch_max_s": times[-1], "trainer_processes": float(len(seen)),
            "fresh_process_s": bare, "ratio_vs_fresh_process": times[len(times) // 2] / bare}


def fitness_throughput(trainers: int = 4, messages: int = 5000, nets: int = 12) -> dict[str, float]:
    """FitnessReport messages/s a coordinator ingests from many simulated Trainers (real processes)."""
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        farm = LocalFarm(root / "farm", 0)
        farm.start()
        client = farm.client()
        try:
            # a run with queued jobs (no workers) whose nets the simulated Trainers report on
            desc = _descriptor(root / "d.yaml", f"""\
                name: throughput
                concurrency: 1000
                max_bundle: {nets}
                data:
                  edges: {{generate: {{scenario: edges, exemplars: 100, seed: 0}}}}
                stages:
                  s: {{kind: plain, data: edges, hidden: [2, 3, 4], repeats: {max(1, trainers * nets // 3)},
                      train: {{max_epochs: 100000}}}}
                """)
            reply = client.submit(desc)
            assert reply.ok and reply.run_id
            jobs = _jobs(root / "farm", reply.run_id)
            before = client.status().coordinator["messages"]
            script = textwrap.dedent(f"""
                import json, sys, time
                from angel import protocol as P
                from angel.bus import Bus, BusConfig
                job, nets = sys.argv[1], json.loads(sys.argv[2])
                with Bus(BusConfig(connect=({farm.endpoint!r},))) as bus:
                    time.sleep(0.5)
                    for e in range({messages}):
                        m = P.FitnessReport(run_id={reply.run_id!r}, job_id=job, worker_id="sim", epoch=e, net_ids=nets,
                                            epochs=[e] * len(nets), train_error=[1.0] * len(nets), test_error=[1.0] * len(nets))
                        bus.put(P.job_fitness("sim", job), m.model_dump_json().encode())
                    time.sleep(1.0)
                """)
            procs = []
            t0 = time.perf_counter()
            for job, job_nets in list(jobs.items())[:trainers]:
                procs.append(subprocess.Popen([sys.executable, "-c", script, job, json.dumps(job_nets)]))
            sent = messages * len(procs)
            deadline = time.monotonic() + 300
            while time.monotonic() < deadline:
                got = int(client.status().coordinator["messages"]) - int(before)
                if got >= sent:
                    break
                time.sleep(0.05)
            seconds = time.perf_counter() - t0
            for p in procs:
                p.wait(60)
        finally:
            client.close()
            farm.stop()
    ingest = got / seconds
    # baseline: the same messages over the same bus into a subscriber that only counts them
    base = _bus_only(trainers, messages, nets)
    return {"coordinator_msgs_per_s": ingest, "received": got, "sent": sent, "bus_only_msgs_per_s": base,
            "ratio_vs_bus_only": ingest / base}


def _jobs(farm_root: Path, run_id: str) -> dict[str, list[str]]:
    from angel.store import FileRunStore

    jobs: dict[str, list[str]] = {}
    store = FileRunStore(farm_root / "runs")
    nets = {n.net_id for n in store.nets(run_id)}
    # bundles are deterministic: rebuild them the way the coordinator did
    from angel.descriptor import loads
    from angel.netmaker import History, StagedChooser
    from angel.netmaker.maker import Maker

    loaded = loads(store.descriptor(run_id))
    chooser, maker = StagedChooser(loaded), Maker(loaded)
    made = maker.make_all(chooser.propose(History(), len(nets)))
    for b in maker.bundles(made):
        jobs[f"{b.bundle_id}~0"] = [m.net_id for m in b.nets]
    return jobs


def _bus_only(trainers: int, messages: int, nets: int) -> float:
    ep = free_endpoint()
    with open_router((ep,)), Bus(BusConfig(connect=(ep,))) as sub:
        count = [0]
        done = threading.Event()
        total = trainers * messages

        def on(m):  # type: ignore[no-untyped-def]
            count[0] += 1
            if count[0] >= total:
                done.set()

        sub.subscribe(P.K_JOB_FITNESS, on)
        script = textwrap.dedent(f"""
            import sys, time
            from angel import protocol as P
            from angel.bus import Bus, BusConfig
            with Bus(BusConfig(connect=({ep!r},))) as bus:
                time.sleep(0.5)
                nets = [f"n{{i}}" for i in range({nets})]
                for e in range({messages}):
                    m = P.FitnessReport(run_id="r", job_id=sys.argv[1], worker_id="sim", epoch=e, net_ids=nets,
                                        epochs=[e] * len(nets), train_error=[1.0] * len(nets), test_error=[1.0] * len(nets))
                    bus.put(P.job_fitness("sim", sys.argv[1]), m.model_dump_json().encode())
                time.sleep(1.0)
            """)
        t0 = time.perf_counter()
        procs = [subprocess.Popen([sys.executable, "-c", script, f"j{i}~0"]) for i in range(trainers)]
        done.wait(300)
        seconds = time.perf_counter() - t0
        for p in procs:
            p.wait(60)
    return count[0] / seconds


def sweep(workers: int = 2, max_bundle: int = 12, threads: int | None = None, repeat: int = 1) -> dict[str, float]:
    """Figure 4 (12 nets 1024-H-11, 800 epochs, test every epoch) through a coordinator and N workers,
    against the same nets fused in one process on the same data.

    ``max_bundle=12``: the 12 nets are one bundle, trained by one worker with all cores (the other
    idles); ``max_bundle=6``: two balanced bundles, one per worker, a core each. Each of ``repeat``
    rounds starts a fresh farm and, once it is warm, submits the descriptor twice: the first run
    makes the data (the NetMaker generates it, the Trainer fetches it), the second finds it made
    (the same data set again, the NetMaker's and the worker's by its hash). Each farm run comes
    between two fused runs, and its ratio is against their mean (a shared machine's speed drifts
    by tens of percent for seconds at a time); the figures are the median round's and the best
    of each."""
    from mammoth_core.sim.data import make_dataset
    from mammoth_core.spec import MLPSpec
    from mammoth_core.state import NetJob, TrainConfig
    from mammoth_core.train import train

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        desc = _descriptor(root / "fig4.yaml", """\
            name: figure4
            max_bundle: MAXB
            data:
              range_world: {generate: {scenario: fenn_dirt, exemplars: 1000, seed: 0}}
            stages:
              range_fenn:
                kind: fenn
                data: range_world
                inputs: [range]
                hidden: {from: 1, to: 12}
                train: {max_epochs: 800, eval_every: 1, checkpoint_every: 800}
            """.replace("MAXB", str(max_bundle)))
        t0 = time.perf_counter()
        data = make_dataset("fenn_dirt", exemplars=1000, seed=0).select(["range"])
        gen = time.perf_counter() - t0
        jobs = [NetJob(f"h{h}", MLPSpec((1024, h, 11)), seed=h, config=TrainConfig(max_epochs=800)) for h in range(1, 13)]
        train(jobs[:1], data)  # warm up
        if threads is None:
            threads = max(1, (os.cpu_count() or 1) // (12 // max_bundle))

        def fused_run() -> float:
            t0 = time.perf_counter()
            train(jobs, data)
            return time.perf_counter() - t0

        rounds: list[dict[str, float]] = []
        timeline: list[tuple[str, float]] = []
        for r in range(repeat):
            farm = LocalFarm(root / f"farm{r}", workers, threads=threads)
            farm.start()
            client = farm.client()
            took, fused = [], []
            try:
                farm.wait_for_workers(client)
                _settled(farm)
                # each farm run between two fused runs (the farm idle meanwhile: it costs them nothing)
                fused.append(fused_run())
                for _ in range(2):  # data made by this run, then already made
                    t0 = time.perf_counter()
                    reply = client.submit(desc)
                    client.wait(reply.run_id or "", every=0.05, timeout=600)
                    took.append(time.perf_counter() - t0)
                    fused.append(fused_run())
                    from angel.store import FileRunStore

                    events = list(FileRunStore(root / f"farm{r}" / "runs").replay(reply.run_id or ""))
                    if not timeline or len(took) == 2:
                        timeline = [(e.kind, (e.time_ns - events[0].time_ns) / 1e9) for e in events if e.kind != "fitness"]
            finally:
                client.close()
                farm.stop()
            cold_base, warm_base = (fused[0] + fused[1]) / 2, (fused[1] + fused[2]) / 2
            rounds.append({"fused": min(fused), "cold": took[0], "warm": took[1],
                           "ratio_excluding_data_generation": (took[0] - gen) / cold_base,
                           "ratio_data_made": took[1] / warm_base})
            print(f"  round {r + 1}: fused {fused[0]:.3f} s, farm {took[0]:.3f} s (data made in it), fused "
                  f"{fused[1]:.3f} s, farm {took[1]:.3f} s (data made already), fused {fused[2]:.3f} s", flush=True)
    print("  the last round's second run:")
    for kind, t in timeline:
        print(f"    {t:7.3f} s  {kind}")

    def median(key: str) -> float:
        values = sorted(rd[key] for rd in rounds)
        return values[len(values) // 2]

    return {"bundles": 12 // max_bundle, "threads_per_trainer": threads, "rounds": len(rounds),
            "data_generation_s": gen, "fused_in_process_best_s": min(rd["fused"] for rd in rounds),
            "farm_best_s": min(rd["cold"] for rd in rounds), "farm_data_made_best_s": min(rd["warm"] for rd in rounds),
            "ratio_total_best": min(rd["cold"] for rd in rounds) / min(rd["fused"] for rd in rounds),
            "ratio_excluding_data_generation_median": median("ratio_excluding_data_generation"),
            "ratio_data_made_median": median("ratio_data_made"),
            "ratio_data_made_best": min(rd["warm"] for rd in rounds) / min(rd["fused"] for rd in rounds)}


def _digits_like(path: Path, seed: int = 0) -> None:
    """898 + 898 exemplars of 8x8 "images" of 10 classes (a prototype each, plus noise), one-hot
    targets: the shape of scikit-learn's digits split in halves, without scikit-learn."""
    import numpy as np
    import torch

    from mammoth_core.data.dataset import Dataset, Modality
    from mammoth_core.data.npz import save_npz

    rng = np.random.default_rng(seed)
    protos = rng.random((10, 64))
    labels = rng.integers(0, 10, 1796)
    x = np.clip(protos[labels] + rng.normal(0, 0.35, (1796, 64)), 0, 1).astype(np.float32)
    y = np.eye(10, dtype=np.float32)[labels]
    save_npz(Dataset(torch.from_numpy(x[:898]), torch.from_numpy(y[:898]), torch.from_numpy(x[898:]),
                     torch.from_numpy(y[898:]), name="digits_like", modalities=(Modality("pixels", 64),)), path)


def defaults(workers: int = 2, code: Path | None = None, patience: int | None = None) -> dict[str, float]:
    """72 nets of 64-H-10 on digits-like data (a plain stage: 12 hidden sizes x 3 repeats x 2
    learning rates, 3,000 epochs; every other setting at its default) through `angel run
    --workers N`, against the same nets fused in one process. CPU-seconds of every process each
    way (each run in a child process of its own, which reaps its own children: getrusage).
    ``code``: a checkout of another commit whose `angel run` to measure (a baseline);
    ``patience``: nets stop early after that many epochs without improvement, so they end at
    different times (the case where the cap's room opens one net at a time)."""
    import resource

    def cpu_of(cmd: list[str], cwd: Path) -> tuple[float, float, str]:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        env = {**os.environ, **({"PYTHONPATH": str(code)} if code is not None else {})}
        out = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=1800, env=env)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if out.returncode != 0:
            raise SystemExit(f"{cmd}: exit {out.returncode}\n{out.stdout[-2000:]}\n{out.stderr[-2000:]}")
        return after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime, wall, out.stdout

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        _digits_like(root / "digits.npz")
        desc = _descriptor(root / "digits.yaml", """\
            name: digits-defaults
            data:
              digits: {path: digits.npz}
            stages:
              s:
                kind: plain
                data: digits
                hidden: [2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24]
                repeats: 3
                train: {max_epochs: 3000, learning_rate: [0.01, 0.03]PATIENCE}
            """.replace("PATIENCE", f", patience: {patience}" if patience else ""))
        fused_script = textwrap.dedent("""\
            import sys
            import mammoth_core._numerics
            from angel.descriptor import load
            from angel.netmaker.maker import Maker
            from angel.netmaker._staged import StagedChooser
            from angel.netmaker._base import History
            from mammoth_core.data.npz import load_npz
            from mammoth_core.train import train
            loaded = load(sys.argv[1])
            nets = Maker(loaded).make_all(StagedChooser(loaded).propose(History(), 1000))
            print(len(nets), "nets")
            train([n.job for n in nets], load_npz(sys.argv[2]))
            """)
        fused, fused_wall, said = cpu_of([sys.executable, "-c", fused_script, str(desc), str(root / "digits.npz")],
                                         Path(__file__).resolve().parents[1])
        farm, farm_wall, _ = cpu_of([sys.executable, "-m", "angel.cli", "run", str(desc), "--workers", str(workers),
                                     "--runs", str(root / "runs"), "--json"], root)
        from angel import events as E
        from angel.store import FileRunStore

        store = FileRunStore(root / "runs" / "runs")
        (run_id,) = store.runs()
        events = list(store.replay(run_id))
        bundles = [len(e.net_ids) for e in events if isinstance(e, E.NetStarted)]
        snapshots = sum(1 for e in events if isinstance(e, E.NetCheckpointed))
        store_mb = sum(p.stat().st_size for p in (root / "runs").rglob("*") if p.is_file()) / 1e6
    return {"nets": float(said.split()[0]), "fused_cpu_s": fused, "fused_wall_s": fused_wall,
            "farm_cpu_s": farm, "farm_wall_s": farm_wall, "ratio_cpu": farm / fused,
            "bundles": float(len(bundles)), "bundle_sizes": " ".join(map(str, bundles)),  # type: ignore[dict-item]
            "checkpoint_events": float(snapshots), "store_mb": store_mb}


def prefetch(repeat: int = 3, exemplars: int = 6000) -> dict[str, float]:
    """A run of two stages on two data sets (``exemplars`` of 1024-pixel range images each) on one
    worker with one slot: the first stage's three jobs train one after another, then the second
    stage's job. How long that job waits from its start (``net_started``) to its first epoch, on a
    worker that fetches ahead the data of the jobs next in the queue and on one started with
    ``--no-prefetch``, a farm each, the rounds alternating between them (each round a fresh pair of
    data sets, so neither worker has them)."""
    from angel.store import FileRunStore

    waits: dict[str, list[float]] = {"prefetch": [], "no_prefetch": []}
    walls: dict[str, list[float]] = {"prefetch": [], "no_prefetch": []}
    size = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        farms = {"prefetch": LocalFarm(root / "on", 1, threads=1),
                 "no_prefetch": LocalFarm(root / "off", 1, threads=1, worker_args=("--no-prefetch",))}
        clients = {}
        try:
            for name, farm in farms.items():
                farm.start()
                clients[name] = farm.client()
                farm.wait_for_workers(clients[name])
                _settled(farm)
            for r in range(repeat):
                for name, farm in farms.items():
                    desc = _descriptor(root / f"{name}{r}.yaml", f"""\
                        name: prefetch{r}
                        max_bundle: 1
                        data:
                          a: {{generate: {{scenario: fenn_dirt, exemplars: {exemplars}, seed: {2 * r}}}}}
                          b: {{generate: {{scenario: fenn_dirt, exemplars: {exemplars}, seed: {2 * r + 1}}}}}
                        stages:
                          first: {{kind: fenn, data: a, inputs: [range], hidden: [2, 3, 4],
                                   train: {{max_epochs: 250, checkpoint_every: 250}}}}
                          second: {{kind: fenn, data: b, inputs: [range], hidden: [2],
                                    train: {{max_epochs: 20, checkpoint_every: 20}}}}
                        """)
                    t0 = time.perf_counter()
                    reply = clients[name].submit(desc)
                    assert reply.ok, reply.errors
                    clients[name].wait(reply.run_id or "", every=0.05, timeout=600)
                    walls[name].append(time.perf_counter() - t0)
                    events = list(FileRunStore(farm.runs / "runs").replay(reply.run_id or ""))
                    started = next(e for e in events if e.kind == "net_started" and e.bundle_id.startswith("b-"))
                    first = next(e for e in events if e.kind == "fitness" and e.bundle_id.startswith("b-"))
                    waits[name].append((first.time_ns - started.time_ns) / 1e9)
                    cached = sorted((farm.runs / "worker-cache" / "local-1" / "data").glob("*.npz"))
                    size = max(size, max(p.stat().st_size for p in cached) / 1e6)
                    print(f"  round {r + 1} {name:11s}: second data set's job start -> first epoch "
                          f"{waits[name][-1]:.3f} s, run {walls[name][-1]:.2f} s", flush=True)
            import re

            log = (farms["prefetch"].log_dir / "worker-1.log").read_text()
            fetches = [float(t) for t in re.findall(r"fetched ahead: [0-9.]+ MB in ([0-9.]+) s", log)]
        finally:
            for name, farm in farms.items():
                if name in clients:
                    clients[name].close()
                farm.stop()

    def median(xs: list[float]) -> float:
        return sorted(xs)[len(xs) // 2] if xs else float("nan")

    on, off = median(waits["prefetch"]), median(waits["no_prefetch"])
    return {"rounds": float(repeat), "data_set_mb": size, "fetched_ahead": float(len(fetches)),
            "fetch_ahead_median_s": median(fetches), "start_to_first_epoch_prefetch_median_s": on,
            "start_to_first_epoch_no_prefetch_median_s": off, "saved_median_s": off - on,
            "run_prefetch_median_s": median(walls["prefetch"]), "run_no_prefetch_median_s": median(walls["no_prefetch"])}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("which", choices=["dispatch", "fitness", "sweep", "defaults", "prefetch", "all"])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--repeat", type=int, default=1, help="sweep: rounds of fused and farm runs, best of each")
    ap.add_argument("--patience", type=int, help="defaults: with this patience (nets end at different times)")
    ap.add_argument("--code", type=Path, help="dispatch, defaults: a checkout of another commit to measure "
                                              "(`git worktree add /tmp/base <commit>`)")
    args = ap.parse_args()
    out: dict[str, dict[str, float]] = {}
    if args.which in ("dispatch", "all"):
        out["dispatch"] = dispatch(code=args.code)
        out["dispatch_back_to_back"] = dispatch(gap=0.0, code=args.code)
    if args.which in ("fitness", "all"):
        out["fitness"] = fitness_throughput()
    if args.which in ("sweep", "all"):
        out["sweep_one_bundle"] = sweep(max_bundle=12, repeat=args.repeat)
        out["sweep_two_bundles"] = sweep(max_bundle=6, repeat=args.repeat)
    if args.which in ("defaults", "all"):
        out["defaults_digits_like"] = defaults(code=args.code, patience=args.patience)
    if args.which in ("prefetch", "all"):
        out["prefetch"] = prefetch(repeat=args.repeat if args.repeat > 1 else 3)
    for name, figures in out.items():
        print(name)
        for k, v in figures.items():
            print(f"  {k:34s} {v:,.3f}" if isinstance(v, float) else f"  {k:34s} {v}")
    if args.json:
        print(json.dumps(out))


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    main()
