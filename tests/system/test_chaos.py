"""Chaos: a 100-net run while Trainers and workers are SIGKILLed, a machine hangs (SIGSTOP past its
lease), the NetMaker and the Executor are SIGKILLed (angel up starts new ones), and the coordinator
is killed and restarted twice. Real processes on 127.0.0.1.

Afterwards: every net finished exactly once, its fitness curve equals a fault-free run's bit for
bit, the event log replays to that final state, and no process of the farm is left behind.
"""

from __future__ import annotations

import os
import random
import signal
import textwrap
import time
from pathlib import Path

import pytest

from angel import events as E
from angel import protocol as P
from angel.local import LocalFarm
from angel.store import FileRunStore, RunState

pytestmark = [pytest.mark.system, pytest.mark.timeout(600)]

DESCRIPTOR = """\
    name: chaos
    concurrency: 100
    max_bundle: 5
    data:
      edges: {generate: {scenario: edges, exemplars: 300, seed: 5}}
    stages:
      s:
        kind: plain
        data: edges
        hidden: {from: 1, to: 10}
        repeats: 10
        train: {max_epochs: 3000, learning_rate: 0.1, checkpoint_every: 100, eval_every: 10}
    """


def _curves(store: FileRunStore, run_id: str) -> dict[str, list[str]]:
    table = store.fitness(run_id)
    return {n.net_id: [repr(float(x)) for x in (*table.curve(n.net_id).train_error, *table.curve(n.net_id).test_error)]
            for n in store.nets(run_id)}


def _trainer_pids(farm: LocalFarm, client, wid: str) -> list[int]:  # type: ignore[no-untyped-def]
    for r in client.bus.query(P.worker_rpc(wid), P.WorkerStatusRequest().model_dump_json().encode(), timeout=3):
        if r.ok:
            return [j.pid for j in P.WorkerStatus.model_validate_json(r.payload).jobs if j.pid]
    return []


def _our_processes(root: Path) -> list[int]:
    """PIDs whose command line names this test's directory (read from /proc, never matched by name)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if str(root) in cmd:
            out.append(int(d.name))
    return out


def _run(root: Path, desc: Path, workers: int, chaos: bool, seen_pids: set[int]) -> str:
    farm = LocalFarm(root, workers, threads=1)
    farm.start()
    client = farm.client(timeout=60)
    rng = random.Random(7)
    try:
        farm.wait_for_workers(client, timeout=90)
        reply = client.submit(desc)
        assert reply.ok and reply.run_id
        run_id = reply.run_id
        kills = {"trainer": 0, "worker": 0, "hang": 0, "netmaker": 0, "executor": 0, "coordinator": 0}
        deadline = time.monotonic() + 420
        step = 0
        while chaos and time.monotonic() < deadline:
            time.sleep(rng.uniform(0.5, 1.5))
            try:
                st = client.status(run_id, nets=False)
            except Exception:  # the coordinator may be restarting
                continue
            if st.runs and st.runs[0].state == "finished":
                break
            step += 1
            wid = f"local-{rng.randrange(workers) + 1}"
            name = f"worker-{wid.split('-')[1]}"
            plan = ["trainer", "worker", "netmaker", "coordinator", "hang", "trainer", "executor", "hang",
                    "coordinator", "trainer"]  # steps 1-10, the coordinator's kills where they always were
            action = plan[step - 1] if step <= len(plan) else "none"
            if action == "coordinator" and kills["coordinator"] >= 2:
                action = "trainer"
            if action == "trainer":
                for pid in _trainer_pids(farm, client, wid):
                    seen_pids.add(pid)
                    os.kill(pid, signal.SIGKILL)
                    kills["trainer"] += 1
            elif action == "worker":
                seen_pids.update(_trainer_pids(farm, client, wid))
                os.kill(farm.procs[name].pid, signal.SIGKILL)  # its Trainers live on and hand their work back
                farm.procs[name].wait(10)
                kills["worker"] += 1
                farm._spawn(name, "worker", "--connect", farm.endpoint, "--id", wid, "--threads", "1",
                            "--cache-dir", str(farm.runs / "worker-cache" / wid))
            elif action == "hang":  # the whole machine stops past its lease, then comes back
                pids = [farm.procs[name].pid, *_trainer_pids(farm, client, wid)]
                seen_pids.update(pids[1:])
                for pid in pids:
                    os.kill(pid, signal.SIGSTOP)
                time.sleep(5.0)  # lease 3 s: the coordinator notices and moves the work
                for pid in pids:
                    try:
                        os.kill(pid, signal.SIGCONT)
                    except ProcessLookupError:
                        pass
                kills["hang"] += 1
            elif action in ("netmaker", "executor"):
                pids = [m.pid for m in st.modules if m.name == action]
                for pid in pids:
                    os.kill(pid, signal.SIGKILL)
                    kills[action] += 1
            elif action == "coordinator":
                coord = farm.procs["coordinator"]
                os.kill(coord.pid, signal.SIGKILL)
                coord.wait(10)
                kills["coordinator"] += 1
                time.sleep(0.5)
                farm._spawn("coordinator", "up", "--listen", farm.endpoint, "--runs", str(farm.runs))
                client.wait_for_coordinator(60)
        if chaos:
            assert step >= 10, f"the run finished at chaos step {step} of 10: lengthen the run, not the test's patience"
            assert all(kills[k] >= 1 for k in ("trainer", "worker", "hang", "netmaker", "executor")), kills
            assert kills["coordinator"] == 2, kills
        client.wait(run_id, timeout=420)
        return run_id
    finally:
        client.close()
        farm.stop()


def test_chaos_loses_nothing_and_changes_nothing(tmp_path: Path) -> None:
    desc = tmp_path / "chaos.yaml"
    desc.write_text(textwrap.dedent(DESCRIPTOR))
    seen: set[int] = set()
    chaos_root = tmp_path / "chaos"
    run = _run(chaos_root, desc, 3, chaos=True, seen_pids=seen)
    store = FileRunStore(chaos_root / "runs")
    state = store.state(run)
    assert len(state.nets) == 100
    assert not state.running() and not state.pending() and not state.failed()
    finished: dict[str, int] = {}
    for ev in store.replay(run):
        if isinstance(ev, E.NetFinished):
            for r in ev.results:
                finished[r.net_id] = finished.get(r.net_id, 0) + 1
    assert set(finished) == set(state.nets) and set(finished.values()) == {1}, "a net finished twice or never"
    assert RunState.fold(store.replay(run)).finished() == state.finished()
    time.sleep(1.0)
    leftovers = _our_processes(tmp_path)
    assert not leftovers, f"processes of the farm left running: {leftovers}"
    ref_root = tmp_path / "ref"
    ref = _run(ref_root, desc, 2, chaos=False, seen_pids=set())
    got, want = _curves(store, run), _curves(FileRunStore(ref_root / "runs"), ref)
    assert got.keys() == want.keys()
    differ = [n for n in want if got[n] != want[n]]
    assert not differ, f"{len(differ)} curves differ from a fault-free run, e.g. {differ[:3]}"
