"""An intruder with a valid worker certificate ("evil", on the lab's roster) against a real TLS
farm: ``angel up --tls`` (router with the access list, coordinator) and ``angel worker --tls`` w1,
as real processes. The router lets evil write only keys that name it; the coordinator must believe
nothing evil says about w1's work. First the tester's own forgeries (a result for attempt
``~4242``, a result and failures for w1's current attempt, fitness under its own name), then a
seeded fuzzer of well-formed lies on every key while runs train: their results must equal a clean
run's, and no log may hold a traceback.

``ANGEL_FUZZ_SECONDS=600 pytest tests/system/test_tls_intruder.py -k forged`` fuzzes for 10 minutes
(submitting runs back to back); CI fuzzes for 20 s.
"""

from __future__ import annotations

import os
import textwrap
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import pytest

from angel import events as E
from angel import protocol as P
from angel import security as S
from angel.bus import Bus, BusConfig
from angel.client import Client
from angel.store import FileRunStore
from tests.system.conftest import Procs, free_port, wait_for
from tests.system.forger import Forger, Known, spec_from_id
from tests.system.scripted import finished_states, upload

FUZZ_SECONDS = float(os.environ.get("ANGEL_FUZZ_SECONDS", "20"))
pytestmark = [pytest.mark.system, pytest.mark.timeout(int(FUZZ_SECONDS) + 420)]
pytest.importorskip("cryptography")


@dataclass
class TlsFarm:
    endpoint: str
    lab: Path
    runs: Path
    alice: Client
    procs: Procs

    @property
    def store(self) -> FileRunStore:
        return FileRunStore(self.runs / "runs")

    def evil(self) -> dict[str, object]:
        return S.client_config(S.SecuritySettings(tls=self.lab / "workers" / "evil"), "worker", "evil")

    def logs(self) -> dict[str, str]:
        out = {name: self.procs.log(name) for name in self.procs.logs}
        router = self.runs / "router.log"
        out["router"] = router.read_text(errors="replace") if router.exists() else ""
        return out


@pytest.fixture
def farm(tmp_path: Path, procs: Procs) -> TlsFarm:
    lab = tmp_path / "lab"
    S.init_lab(lab, ["localhost"])
    for wid in ("w1", "evil"):
        S.issue_worker(lab, wid)
    S.issue_user(lab, "alice")
    port = free_port()
    runs = tmp_path / "runs"
    procs.start("up", "up", "--tls", str(lab), "--listen", f"tls/127.0.0.1:{port}", "--runs", str(runs),
                "--data-root", str(tmp_path))
    procs.start("worker", "worker", "--tls", str(lab / "workers" / "w1"), "--connect", f"tls/localhost:{port}",
                "--threads", "1", "--cache-dir", str(tmp_path / "cache"))
    endpoint = f"tls/localhost:{port}"
    alice = Client((endpoint,), timeout=60,
                   extra=S.client_config(S.SecuritySettings(tls=lab / "users" / "alice"), "operator"))
    alice.wait_for_coordinator(90)
    wait_for(lambda: any(w.worker_id == "w1" for w in alice.status().workers), timeout=90, every=0.5,
             what="w1 in the farm")
    yield TlsFarm(endpoint, lab, runs, alice, procs)  # type: ignore[misc]
    alice.close()


def _descriptor(tmp: Path, name: str, epochs: int, repeats: int = 1) -> Path:
    p = tmp / f"{name}.yaml"
    p.write_text(textwrap.dedent(f"""\
        name: {name}
        concurrency: 100
        max_bundle: 4
        data: {{edges: {{generate: {{scenario: edges, exemplars: 300, seed: 5}}}}}}
        stages:
          s:
            kind: plain
            data: edges
            hidden: [2, 3, 4, 5]
            repeats: {repeats}
            train: {{max_epochs: {epochs}, learning_rate: 0.1, eval_every: 10, checkpoint_every: 500}}
        """))
    return p


def _results(store: FileRunStore, run_id: str) -> dict[str, tuple[str, int, float | None]]:
    out: dict[str, tuple[str, int, float | None]] = {}
    seen: Counter[str] = Counter()
    for ev in store.replay(run_id):
        if isinstance(ev, E.NetFinished):
            for r in ev.results:
                seen[r.net_id] += 1
                out[r.net_id] = (r.outcome, r.best_epoch or -1, r.best_test_error)
        assert not isinstance(ev, E.NetFailed), ev
    assert set(seen.values()) == {1}, seen  # every net finished exactly once
    return out


def _curves(store: FileRunStore, run_id: str) -> dict[str, list[str]]:
    table = store.fitness(run_id)
    return {n.net_id: [repr(float(x)) for c in (table.curve(n.net_id),) for x in (*c.train_error, *c.test_error)]
            for n in store.nets(run_id)}


def _no_tracebacks(farm: TlsFarm) -> None:
    for name, text in farm.logs().items():
        assert "Traceback" not in text, f"{name} logged a traceback:\n{text[-4000:]}"


def test_a_worker_certificate_speaks_only_for_its_own_attempts(tmp_path: Path, farm: TlsFarm) -> None:
    run = farm.alice.submit(_descriptor(tmp_path, "tls-forged", epochs=20000))
    assert run.ok and run.run_id
    job_id = wait_for(lambda: next((j for w in farm.alice.status().workers if w.worker_id == "w1" for j in w.jobs),
                                   None), timeout=60, every=0.05, what="w1 training the job")
    nets = [n.net_id for n in farm.alice.status(run.run_id).nets]
    specs = [spec_from_id(n) for n in nets]  # layers from the net ids
    a = P.Assign(run_id=run.run_id, job_id=job_id, nets=specs,
                 data=P.DataRef(hash="0" * 64, n_inputs=specs[0].layers[0], n_outputs=specs[0].layers[-1]))
    key = job_id.rpartition("~")[0]
    evil = Bus(BusConfig(connect=(farm.endpoint,), extra=farm.evil()))
    try:
        for jid in (f"{key}~4242", job_id):
            r = upload(evil, "evil", a, jid, finished_states(a, 0.000321))
            assert not r.stored and "refused" in r.reason, r
        for _ in range(3):
            msg = P.JobFailed(run_id=run.run_id, job_id=job_id, worker_id="evil", reason="Trainer exited with code 1",
                              exit_code=1)
            reply = P.SimpleReply.model_validate_json(evil.ask(P.coord_report("evil"), b"",
                                                               attachment=msg.model_dump_json().encode()))
            assert not reply.ok
        ids = [s.net_id for s in specs]
        evil.put(P.job_fitness("evil", job_id), P.FitnessReport(
            run_id=run.run_id, job_id=job_id, worker_id="evil", epoch=7, net_ids=ids, epochs=[7] * len(ids),
            train_error=[0.000321] * len(ids), test_error=[0.000321] * len(ids)).model_dump_json().encode())
        # w1's own keys are closed to evil: the router drops these
        evil.put(P.job_fitness("w1", job_id), b"{}")
        assert evil.query(P.coord_report("w1"), b"", attachment=b"{}", timeout=1.0) == []
        st = farm.alice.status(run.run_id)
        assert all(n.best_test_error is None or n.best_test_error > 0.001 for n in st.nets)
        assert {n.state for n in st.nets} == {"running"}
        farm.alice.wait(run.run_id, timeout=240)
    finally:
        evil.close()
    results = _results(farm.store, run.run_id)
    assert len(results) == 4 and all(r[2] is not None and r[2] > 0.001 for r in results.values()), results
    started = [ev for ev in farm.store.replay(run.run_id) if isinstance(ev, E.NetStarted)]
    assert len(started) == 1, "the job was restarted"  # nothing evil said made it stop or move
    assert "refused an upload from evil" in farm.procs.log("up")
    _no_tracebacks(farm)


def test_forged_messages_on_every_key_leave_the_results_of_a_clean_farm(tmp_path: Path, farm: TlsFarm) -> None:
    desc = _descriptor(tmp_path, "tls-fuzz", epochs=3000, repeats=2)  # 8 nets, two bundles, snapshots
    clean = farm.alice.submit(desc)
    assert clean.ok and clean.run_id
    farm.alice.wait(clean.run_id, timeout=240)
    want_results, want_curves = _results(farm.store, clean.run_id), _curves(farm.store, clean.run_id)

    known = Known()
    forger = Forger(farm.endpoint, farm.evil(), "evil", "w1", seed=20261217, known=known)
    fuzzed: list[str] = []
    deadline = time.monotonic() + FUZZ_SECONDS
    try:
        while True:
            run = farm.alice.submit(desc)
            assert run.ok and run.run_id
            fuzzed.append(run.run_id)
            known.runs.setdefault(clean.run_id, list(want_results))  # a finished run's ids are fair game too
            learn_at = 0.0
            while True:
                if time.monotonic() >= learn_at:
                    st = farm.alice.status()
                    known.learn(st)
                    learn_at = time.monotonic() + 0.3
                    if any(r.run_id == run.run_id and r.state == "finished" for r in st.runs):
                        break
                forger.step()
            if time.monotonic() >= deadline:
                break
    finally:
        forger.close()
    for run_id in fuzzed:
        assert _results(farm.store, run_id) == want_results, run_id
        assert _curves(farm.store, run_id) == want_curves, run_id
    sent = sum(forger.sent.values())
    print(f"\nfuzzed {FUZZ_SECONDS:g} s: {sent} forged messages ({dict(sorted(forger.sent.items()))}) over "
          f"{len(fuzzed)} runs, each equal to the clean run")
    assert sent > 50 and known.jobs, "the forger never had a job to lie about"
    assert "refused an upload from evil" in farm.procs.log("up")  # its lies reached the coordinator
    _no_tracebacks(farm)


def test_no_worker_speaks_as_a_module_nor_one_module_as_another(tmp_path: Path, farm: TlsFarm) -> None:
    """Each module has its own certificate and its own keys in the access list: a worker's forged
    orders, answers, heartbeats, liveliness and queryables never reach a module, nor does one
    module's speech on another's keys; the real modules' traffic does, and the run trains."""
    mark = b'{"kind":"forged-by-the-test"}'

    def as_module(name: str) -> Bus:
        return Bus(BusConfig(connect=(farm.endpoint,), extra=S.client_config(S.SecuritySettings(tls=farm.lab), name)))

    heard: dict[str, list[bytes]] = {}
    alive: list[str] = []
    ex, nm, mon = as_module("executor"), as_module("netmaker"), as_module("coordinator")
    evil = Bus(BusConfig(connect=(farm.endpoint,), extra=farm.evil()))
    try:
        for bus, key in ((ex, P.K_EXECUTOR_ORDERS), (nm, P.K_NETMAKER_ASKS), (mon, P.K_NETMAKER_MADE),
                         (mon, P.K_EXECUTOR_DECISIONS), (mon, P.K_MODULE_STATUS)):
            bus.subscribe(key, lambda m, k=key: heard.setdefault(k, []).append(m.payload))
        mon.watch(P.K_ALIVE_MODULE, lambda k, a: alive.append(k) if a else None)
        # forgeries: a worker on every module key; each module on keys that are another's
        for key in (P.K_EXECUTOR_ORDERS, P.K_NETMAKER_ASKS, P.K_NETMAKER_MADE, P.K_EXECUTOR_DECISIONS,
                    P.module_status("executor"), P.module_status("netmaker")):
            evil.put(key, mark)
        for bus, key in ((nm, P.K_EXECUTOR_ORDERS), (nm, P.K_EXECUTOR_DECISIONS), (nm, P.module_status("executor")),
                         (ex, P.K_NETMAKER_MADE), (ex, P.K_NETMAKER_ASKS), (ex, P.module_status("netmaker"))):
            bus.put(key, mark)
        evil.announce(P.alive_module("executor", "0"))  # the lowest instance would win the election
        ex.announce(P.alive_module("netmaker", "0"))
        evil.serve(P.K_COORD_DATA, lambda r: mark)  # poisoned data for Trainers
        evil.serve(P.K_COORD_RPC, lambda r: mark)  # answers for operators
        nm.serve(P.K_COORD_RPC, lambda r: mark)
        run = farm.alice.submit(_descriptor(tmp_path, "tls-modules", epochs=600))
        assert run.ok and run.run_id
        # the Executor may ask a worker for its status (on the probe key), and nothing more: its
        # kill of the worker's running job on the rpc key (the Monitor's) never reaches the worker
        wait_for(lambda: any(w.jobs for w in farm.alice.status().workers), timeout=120, what="a job on w1")
        job = next(j for w in farm.alice.status().workers for j in w.jobs)
        kill = P.Control(job_id=job, action="kill", reason="forged by the test").model_dump_json().encode()
        assert ex.query(P.worker_rpc("w1"), kill, timeout=5) == []
        probe = ex.query(P.worker_probe("w1"), P.WorkerStatusRequest().model_dump_json().encode(), timeout=20)
        assert probe and probe[0].ok and P.WorkerStatus.model_validate_json(probe[0].payload).worker_id == "w1"
        assert ex.query(P.worker_probe("w1"), kill, timeout=20)[0].ok is False  # a probe answers nothing else
        unknown = P.Control(job_id="no-such-job~1", action="kill").model_dump_json().encode()
        (told,) = mon.query(P.worker_rpc("w1"), unknown, timeout=20)  # the Monitor's key, open to the Monitor
        assert told.ok and not P.ControlReply.model_validate_json(told.payload).ok
        for _ in range(3):  # every answer an operator gets is the Monitor's
            replies = farm.alice.bus.query(P.K_COORD_RPC, P.StatusRequest().model_dump_json().encode(), timeout=20)
            assert replies and all(r.ok and r.payload != mark for r in replies), replies
        farm.alice.wait(run.run_id, timeout=240)
        for key in (P.K_EXECUTOR_ORDERS, P.K_NETMAKER_ASKS, P.K_NETMAKER_MADE, P.K_EXECUTOR_DECISIONS,
                    P.K_MODULE_STATUS):
            wait_for(lambda k=key: heard.get(k), timeout=30, what=f"the real modules' traffic on {key}")
            assert mark not in heard[key], f"a forgery on {key} reached a module"
        modules = farm.alice.status().modules
        assert sorted(m.name for m in modules) == ["executor", "monitor", "netmaker"], modules
        assert not any(k.endswith("/0") for k in alive), alive  # neither forged token was seen
        assert "stands by" not in farm.procs.log("up")
    finally:
        for b in (ex, nm, mon, evil):
            b.close()
    results = _results(farm.store, run.run_id)
    assert len(results) == 4 and all(r[2] is not None for r in results.values()), results
    _no_tracebacks(farm)
