"""Garbage on every key: no peer's malformed or oversized message may crash a process.

A real coordinator and worker run on 127.0.0.1; a hostile client puts random bytes on every key
they subscribe to, sends random queries (payloads and attachments) to every key they serve, and
declares liveliness tokens for workers and Trainers that do not exist. Afterwards both processes
are alive, answer, and still train a run to the end.
"""

from __future__ import annotations

import json
import random
import textwrap
from pathlib import Path

import pytest

from angel import protocol as P
from angel.bus import Bus, BusConfig
from angel.local import LocalFarm
from angel.store import FileRunStore

pytestmark = [pytest.mark.system, pytest.mark.timeout(300)]


def _garbage(rng: random.Random) -> bytes:
    kind = rng.randrange(6)
    if kind == 0:
        return rng.randbytes(rng.randrange(0, 64))
    if kind == 1:
        return rng.randbytes(rng.randrange(1000, 20000))
    if kind == 2:  # JSON, but not ours
        return json.dumps({"kind": rng.choice(["assign", "submit", "fitness", "upload", "x"]),
                           "junk": rng.random()}).encode()
    if kind == 3:  # almost a message: a valid one with a field broken
        m = P.FitnessReport(run_id="r", job_id="j~0", worker_id="w", epoch=1, net_ids=["a"], epochs=[1],
                            train_error=[1.0], test_error=[1.0]).model_dump()
        m[rng.choice(list(m))] = rng.choice([None, -1, "x" * 1000, [1, 2], {"a": 1}])
        return json.dumps(m).encode()
    if kind == 4:  # oversized
        return b"{" + b" " * (P.MAX_MESSAGE_BYTES + 10) + b"}"
    return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))


def test_garbage_on_every_key_crashes_nothing(tmp_path: Path) -> None:
    farm = LocalFarm(tmp_path / "farm", 1, threads=1)
    farm.start()
    client = farm.client()
    try:
        farm.wait_for_workers(client)
        rng = random.Random(1234)
        with Bus(BusConfig(connect=(farm.endpoint,))) as evil:
            evil.announce("angel/alive/worker/ghost")
            evil.announce("angel/alive/trainer/ghost/nojob~7")
            evil.announce("angel/alive/trainer/local-1/nojob~1")
            put_keys = ["angel/worker/ghost/status", "angel/worker/local-1/status", "angel/fitness/ghost/j~0",
                        "angel/fitness/local-1/nojob~0", "angel/alive/coordinator"]
            query_keys = [P.K_COORD_RPC, P.coord_report("local-1"), P.coord_report("ghost"), "angel/coord/data/" + "0" * 64, "angel/coord/data/zz",
                          "angel/coord/ckpt/" + "f" * 64, P.worker_rpc("local-1"), P.worker_rpc("ghost")]
            for _ in range(150):
                evil.put(rng.choice(put_keys), _garbage(rng), attachment=_garbage(rng) if rng.random() < 0.3 else None)
            for _ in range(80):
                key = rng.choice(query_keys)
                replies = evil.query(key, _garbage(rng), attachment=_garbage(rng) if rng.random() < 0.5 else None,
                                     timeout=5)
                assert not any(r.ok for r in replies), f"garbage to {key} was answered as if it made sense"
        for name, proc in farm.procs.items():
            assert proc.poll() is None, f"{name} died: see {farm.log_dir / (name + '.log')}"
        st = client.status()
        assert st.coordinator["pid"] and any(w.worker_id == "local-1" for w in st.workers)
        assert not any(w.worker_id == "ghost" for w in st.workers)  # a token without a status is not a worker
        desc = tmp_path / "after.yaml"
        desc.write_text(textwrap.dedent("""\
            name: after
            data: {edges: {generate: {scenario: edges, exemplars: 200, seed: 2}}}
            stages: {s: {kind: plain, data: edges, hidden: [2, 3], train: {max_epochs: 100, learning_rate: 0.1}}}
            """))
        reply = client.submit(desc)
        assert reply.ok and reply.run_id
        client.wait(reply.run_id, timeout=120)
        state = FileRunStore(farm.runs / "runs").state(reply.run_id)
        assert len(state.finished()) == 2
        for name in ("coordinator", "worker-1"):
            log = (farm.log_dir / f"{name}.log").read_text()
            assert "Traceback" not in log, f"{name} logged a traceback"
        assert "dropped a malformed" in (farm.log_dir / "coordinator.log").read_text()
    finally:
        client.close()
        farm.stop()
