"""A real coordinator (`angel up`, its own router) and a simulated fleet (angel/fleet.py): twenty
workers in two processes that speak the wire protocol but do not train. The run finishes, every
net finishes exactly once, every Trainer token is gone at the end, and no process outlives the test.
"""

from __future__ import annotations

import contextlib
import os
import textwrap
import time
from collections import Counter
from pathlib import Path

import pytest

from angel import events as E
from angel import protocol as P
from angel.client import Client
from angel.exceptions import BusError
from angel.fleet import Fleet
from angel.router import read_pidfile
from angel.store import FileRunStore
from tests.system.conftest import Procs, free_port, wait_for

pytestmark = [pytest.mark.system, pytest.mark.timeout(120)]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie has exited; only its parent has not reaped it yet
        return Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0] != "Z"
    except OSError:
        return False


def test_twenty_simulated_workers_finish_500_nets_exactly_once(tmp_path: Path, procs: Procs) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    runs = tmp_path / "runs"
    coord = procs.start("coordinator", "up", "--listen", ep, "--runs", str(runs))
    desc = tmp_path / "fleet.yaml"
    desc.write_text(textwrap.dedent("""\
        name: fleet
        concurrency: 400
        max_bundle: 10
        data:
          edges:
            generate: {scenario: edges, exemplars: 100, seed: 1}
        stages:
          s:
            kind: plain
            data: edges
            hidden: {from: 1, to: 10}
            repeats: 50
            train: {max_epochs: 20, eval_every: 5, checkpoint_every: 10, patience: 10, learning_rate: 0.1}
        """))
    fleet = Fleet(ep, 20, tmp_path / "fleet", per_process=10, options=["--epochs-per-second", "100"])
    with Client((ep,), timeout=30) as client:
        try:
            client.wait_for_coordinator(60)
            fleet.start()
            fleet.wait_ready(client.bus, timeout=60)
            wait_for(lambda: sum(w.available for w in client.status(nets=False).workers) >= 20, 30,
                     what="20 available workers")
            reply = client.submit(desc)
            assert reply.ok and reply.run_id is not None, reply.errors
            run_id = reply.run_id
            wait_for(lambda: client.status(run_id, nets=False).runs[0].state == "finished", 60, every=0.3,
                     what="the run to finish")
            rows = client.status(run_id).nets
            assert len(rows) == 500 and all(r.state in ("finished", "stopped") for r in rows)
            assert all(r.worker is not None and r.worker.startswith("sim-") for r in rows)
            page = client.status(run_id, limit=25)  # what `angel status` shows by default on a big run
            assert len(page.nets) == 25 and page.nets_total == 500
            newest = sorted((r.updated or 0.0 for r in rows), reverse=True)[:25]
            assert [r.updated for r in page.nets] == newest  # nothing runs now: the latest updates first
            # every simulated Trainer dropped its token once its result was stored
            wait_for(lambda: not client.bus.alive(P.K_ALIVE_TRAINER, timeout=1.0), 10, what="no Trainer tokens")
        finally:
            fleet.stop()
            with contextlib.suppress(BusError):  # the fixture's teardown kills it by PID anyway
                client.shutdown()
    coord.wait(30)
    store = FileRunStore(runs / "runs")
    state = store.state(run_id)
    assert len(state.nets) == 500
    assert not state.running() and not state.pending(), "nets left running or queued"
    finished: Counter[str] = Counter()
    failed = 0
    for ev in store.replay(run_id):
        if isinstance(ev, E.NetFinished):
            finished.update(r.net_id for r in ev.results)
        failed += isinstance(ev, E.NetFailed)
    assert set(finished) == set(state.nets) and max(finished.values()) == 1
    assert failed == 0
    curve = store.fitness(run_id).curve(min(state.nets))
    assert 1 <= len(curve.train_error) <= 21  # the synthetic history, epoch 0 to where it ended
    # no orphans: the fleet's processes, the coordinator and the router it started are all gone
    info = read_pidfile(runs / "router.json")
    router = info.get("pid") if info else None
    pids = [*fleet.pids(), coord.pid, *([router] if isinstance(router, int) else [])]
    deadline = time.monotonic() + 10
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in pids if _alive(p)], "processes outlived the test"
