"""Intruders that speak the protocol correctly: a real coordinator (``angel up``) and a scripted
genuine worker ``w1`` holding the jobs, while a third Zenoh client sends well-formed lies about
them — results for attempts that were never given, failures of someone else's job, fitness on its
own key about w1's job, a Trainer token for w1's job, statuses that would divide by zero or that
address every worker at once. Nothing of it may count, and nothing may crash: the run's record is
exactly what w1 reported.

(Without TLS the key's worker id is a sender's only name, so these intruders use names of their
own or w1's name with attempts w1 was never given; ``test_tls_intruder.py`` has the intruder
with a valid worker certificate.)
"""

from __future__ import annotations

import json
import os
import textwrap
import time
from dataclasses import replace
from pathlib import Path

import pytest

from angel import events as E
from angel import protocol as P
from angel.bus import Bus, BusConfig
from angel.local import LocalFarm
from angel.store import FileRunStore
from mammoth_core.state import NetStatus
from tests.system.conftest import wait_for
from tests.system.scripted import GENUINE, ScriptedWorker, finish_at_once, finished_states, upload

pytestmark = [pytest.mark.system, pytest.mark.timeout(180)]

FORGED = 0.000123  # the test error an intruder claims


def _descriptor(tmp: Path, name: str) -> Path:
    """Two data sets, so two jobs (bundles) run at once on w1's two slots."""
    p = tmp / f"{name}.yaml"
    p.write_text(textwrap.dedent(f"""\
        name: {name}
        data:
          a: {{generate: {{scenario: edges, exemplars: 100, seed: 3}}}}
          b: {{generate: {{scenario: edges, exemplars: 100, seed: 4}}}}
        stages:
          sa: {{kind: plain, data: a, hidden: [2, 3], train: {{max_epochs: 20, learning_rate: 0.1}}}}
          sb: {{kind: plain, data: b, hidden: [2], train: {{max_epochs: 20, learning_rate: 0.1}}}}
        """))
    return p


def fail(bus: Bus, sender: str, a: P.Assign, job_id: str) -> P.SimpleReply:
    msg = P.JobFailed(run_id=a.run_id, job_id=job_id, worker_id=sender, reason="Trainer exited with code 1",
                      last_epoch=3, exit_code=1)
    return P.SimpleReply.model_validate_json(bus.ask(P.coord_report(sender), b"",
                                                     attachment=msg.model_dump_json().encode(), timeout=10))


def fitness(a: P.Assign, sender: str, job_id: str, error: float) -> bytes:
    ids = [n.net_id for n in a.nets]
    return P.FitnessReport(run_id=a.run_id, job_id=job_id, worker_id=sender, epoch=5, net_ids=ids, epochs=[5] * len(ids),
                           train_error=[error] * len(ids), test_error=[error] * len(ids)).model_dump_json().encode()


def holder(w: ScriptedWorker, a: P.Assign) -> bool:
    """w1: accept, start a Trainer (its token), and hold the job until the test uploads its result."""
    w.start_trainer(a)
    return True


def _log(farm: LocalFarm) -> str:
    return (farm.log_dir / "coordinator.log").read_text(errors="replace")


def test_reports_about_a_job_count_only_from_the_worker_running_its_current_attempt(
        tmp_path: Path, coordinator: LocalFarm) -> None:
    client = coordinator.client()
    w1 = ScriptedWorker(coordinator.endpoint, "w1", holder, slots=2)
    intruder = Bus(BusConfig(connect=(coordinator.endpoint,)))
    token = Bus(BusConfig(connect=(coordinator.endpoint,), lease_ms=1000))
    try:
        run = client.submit(_descriptor(tmp_path, "forged"))
        assert run.ok and run.run_id
        wait_for(lambda: len(w1.assigns) == 2, timeout=60, what="both jobs on w1")
        a, b = sorted(w1.assigns, key=lambda x: len(x.nets), reverse=True)  # a: the 2-net bundle
        key = a.job_id.rpartition("~")[0]
        forged = finished_states(a, FORGED)

        # results: an invented worker, w1's name on an attempt never given, an invented worker on the
        # current attempt, and w1's current attempt carrying a net of the other job
        for sender, job_id, states in [("evil", f"{key}~4242", forged), ("w1", f"{key}~4242", forged),
                                       ("evil", a.job_id, forged),
                                       ("w1", a.job_id, forged + finished_states(b, FORGED))]:
            r = upload(intruder, sender, a, job_id, states)
            assert not r.stored, (sender, job_id, r)
            assert "refused" in r.reason
        # failures of w1's job, three times each (--max-crashes 3 would give it up)
        for sender, job_id in [("evil", a.job_id), ("w1", f"{key}~4242")] * 3:
            assert not fail(intruder, sender, a, job_id).ok
        # fitness on the intruder's own key about w1's job, and w1's with lists shorter than net_ids
        intruder.put(P.job_fitness("evil", a.job_id), fitness(a, "evil", a.job_id, FORGED))
        short = json.loads(fitness(a, "w1", a.job_id, FORGED))
        short["epochs"], short["test_error"] = [5], [FORGED]
        intruder.put(P.job_fitness("w1", a.job_id), json.dumps(short).encode())
        # a Trainer token for w1's job under the intruder's name, which then vanishes
        token.announce(P.alive_trainer("evil", a.job_id))
        time.sleep(0.5)
        token.close()
        time.sleep(2.0)  # everything above has been handled (the reports were answered in order)

        st = client.status(run.run_id)
        assert {n.state for n in st.nets} == {"running"}, [(n.net_id, n.state) for n in st.nets]
        assert all(n.best_test_error is None for n in st.nets)  # nothing counted from the forged fitness
        assert len(w1.assigns) == 2, [x.job_id for x in w1.assigns]  # never restarted ...
        assert not any(c.action == "kill" for c in w1.controls)  # ... nor its Trainers killed

        # w1 hands in the genuine results: the run's record is exactly that
        for x in (a, b):
            assert upload(w1.bus, "w1", x, x.job_id, finished_states(x, GENUINE)).stored  # type: ignore[arg-type]
            w1.end_trainer(x, w1.trainers[x.job_id])
        client.wait(run.run_id, timeout=60)
        store = FileRunStore(coordinator.runs / "runs")
        results = [r for ev in store.replay(run.run_id) if isinstance(ev, E.NetFinished) for r in ev.results]
        assert sorted(r.net_id for r in results) == sorted(n.net_id for n in a.nets + b.nets)  # once each
        assert {r.best_test_error for r in results} == {GENUINE}
        assert not any(isinstance(ev, E.NetFailed) for ev in store.replay(run.run_id))
        log = _log(coordinator)
        assert "refused an upload from evil" in log and "refused a job failure from evil" in log
        assert "dropped a malformed fitness" in log
        assert "Traceback" not in log
    finally:
        token.close()
        intruder.close()
        w1.close()
        client.close()


def test_worker_statuses_that_lie_about_speed_or_name_are_dropped_whole(
        tmp_path: Path, coordinator: LocalFarm) -> None:
    """A speed of 0 (a division by zero in the Executor), the worker id ``*`` (its Assigns would go
    to ``angel/worker/*/rpc``, every worker's key), and twenty invented workers with 3 MB reasons
    (every `angel status` reply was 62.9 MB): each status is refused or cut down on receipt."""
    client = coordinator.client()
    intruder = Bus(BusConfig(connect=(coordinator.endpoint,)))

    def status(wid: str, **kw: object) -> bytes:
        st = {"kind": "worker_status", "worker_id": wid, "host": "h", "pid": os.getpid(), "slots": 1,
              "speed": 1e9, "available": True, "event_id": P.new_id(), "sent": time.time(), **kw}
        return json.dumps(st).encode()

    w1 = None
    try:
        intruder.put(P.worker_status("slow"), status("slow", speed=0))
        intruder.put("angel/worker/*/status", status("*"))
        for i in range(20):
            intruder.put(P.worker_status(f"ghost{i}"), status(f"ghost{i}", reason="x" * 3_000_000, available=False,
                                                              speed=1.0))

        w1 = ScriptedWorker(coordinator.endpoint, "w1", finish_at_once, slots=2)
        wait_for(lambda: any(r.worker_id == "ghost19" for r in client.status().workers), timeout=30,
                 what="the invented workers' statuses handled")
        run = client.submit(_descriptor(tmp_path, "statuses"))
        assert run.ok and run.run_id
        client.wait(run.run_id, timeout=60)
        reply = client.bus.ask(P.K_COORD_RPC, P.StatusRequest().model_dump_json().encode(), timeout=10)
        print(f"\nstatus reply with 20 workers with 3 MB reasons: {len(reply):,} bytes")
        assert len(reply) < 200_000, f"a status reply of {len(reply):,} bytes"
        st = P.StatusReply.model_validate_json(reply)
        ids = {w.worker_id for w in st.workers}
        assert "*" not in ids and "slow" not in ids and "w1" in ids
        assert {n.worker for n in st.nets} == {"w1"}
        log = _log(coordinator)
        assert "dropped a malformed worker status" in log
        assert "Traceback" not in log and "ZeroDivisionError" not in log
    finally:
        if w1 is not None:
            w1.close()
        intruder.close()
        client.close()


def test_a_checkpoint_is_served_from_the_run_that_owns_it(tmp_path: Path, coordinator: LocalFarm) -> None:
    """Two runs of one descriptor make byte-identical checkpoints. Run A's snapshots are pruned as
    newer ones arrive; run B's job then resumes from its own copy of one of them, which it must be
    given (it was looked up by hash across runs, found in A, and A's file was gone)."""
    from mammoth_core.checkpoint import states_from_bytes
    from workers.trainer import fetch_blob

    got: list[bytes] = []

    def snapshots(w: ScriptedWorker, a: P.Assign) -> bool:
        def later() -> None:
            t = w.start_trainer(a)
            assert w.bus is not None
            if a.resume is not None:  # the restart: fetch what to resume from, as a Trainer does
                got.append(fetch_blob(w.bus, P.coord_ckpt(a.run_id, a.resume), a.resume, None))
                return
            first_run = len({x.run_id for x in w.assigns}) == 1
            base = finished_states(a, GENUINE)
            for epoch in range(1, 6 if first_run else 2):  # A: 5 snapshots (the first pruned); B: one
                snap = [replace(s, epoch=epoch, status=NetStatus.RUNNING, best_epoch=epoch - 1, train_error=[1.0] * epoch,
                                test_error=[GENUINE] * epoch) for s in base]
                assert upload(w.bus, w.wid, a, a.job_id, snap, reason="snapshot").stored
            if first_run:
                upload(w.bus, w.wid, a, a.job_id, base)
            w.end_trainer(a, t)  # B's Trainer dies after its first snapshot

        w.script(later)
        return True

    desc = tmp_path / "same.yaml"
    desc.write_text(textwrap.dedent("""\
        name: same
        data: {edges: {generate: {scenario: edges, exemplars: 100, seed: 3}}}
        stages: {s: {kind: plain, data: edges, hidden: [2], train: {max_epochs: 20, learning_rate: 0.1}}}
        """))
    client = coordinator.client()
    w = ScriptedWorker(coordinator.endpoint, "w1", snapshots)
    try:
        first = client.submit(desc)
        assert first.ok and first.run_id
        client.wait(first.run_id, timeout=60)
        second = client.submit(desc)
        assert second.ok and second.run_id
        wait_for(lambda: bool(got), timeout=60, what="the second run's job resumed")
        resumed = [x for x in w.assigns if x.resume is not None]
        assert resumed and resumed[0].run_id == second.run_id
        (state,) = states_from_bytes(got[0], "resumed")
        assert state.epoch == 1
        a_files = list((coordinator.runs / "runs" / first.run_id / "checkpoints").glob("*-e000001-snapshot-*"))
        assert not a_files, "run A's first snapshot should have been pruned for this test to mean anything"
    finally:
        w.close()
        client.close()


def test_blob_keys_that_are_not_hashes_get_a_plain_refusal(coordinator: LocalFarm) -> None:
    """A 300-character 'hash' made the data service report an OSError with the run store's path."""
    client = coordinator.client()
    try:  # data sets are the NetMaker's to serve: once it is up
        wait_for(lambda: any(m.name == "netmaker" for m in client.status().modules), timeout=60, what="the netmaker")
        for key in ("angel/coord/data/" + "a" * 300, "angel/coord/data/..", "angel/coord/ckpt/x/" + "b" * 300,
                    "angel/coord/ckpt/../" + "c" * 64, "angel/coord/data/" + "d" * 64):
            replies = client.bus.query(key, timeout=5)  # (a key no queryable matches gets no reply at all)
            assert not any(r.ok for r in replies), key
            for r in replies:
                assert str(coordinator.runs) not in r.text and "Errno" not in r.text, r.text
        assert client.bus.query("angel/coord/data/" + "a" * 300, timeout=5)  # refused, with a reply
    finally:
        client.close()
