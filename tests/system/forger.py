"""A seeded forger: well-formed lies on every key of the protocol, from one Zenoh session.

It is told what an attacker could know — run ids, net ids, the job ids a victim runs (an attacker
learns them from its own Assigns; the test hands them over) — and sends, at random:

* ``Upload`` s of well-formed checkpoints (real ``NetState`` blobs, claiming excellent test
  errors) for real and invented attempts, under its own name, the victim's and a ghost's, with
  nets of the job, of other jobs and with the wrong architecture;
* ``JobFailed`` s with exit codes that would count as crashes;
* ``FitnessReport`` on its own key and the victim's, aligned and not, about the victim's jobs;
* ``WorkerStatus`` es with speeds of 0, below 0, tiny and huge, the id ``*``, others' names, and
  job lists naming the victim's jobs;
* Trainer and worker liveliness tokens for the victim's jobs that appear and vanish;
* queries for blobs by real-looking and malformed hashes, CLI requests (kill, restart, shutdown,
  submit), controls to the victim's RPC key, and plain garbage.

Every call is bounded by a short timeout, so keys the router refuses (no reply) cost little.
"""

from __future__ import annotations

import json
import random
import re
import time
from dataclasses import dataclass, field, replace
from typing import Any

from angel import protocol as P
from angel.bus import Bus, BusConfig, BusError
from mammoth_core.checkpoint import states_to_bytes
from mammoth_core.state import NetState, NetStatus, init_state
from workers.trainer import job_from_spec

FORGED_ERRORS = (0.000123, 0.000321, 0.0)
_LAYERS = re.compile(r"/(\d+(?:-\d+)+)/")


def spec_from_id(net_id: str, seed: int = 0, wrong: bool = False) -> P.NetJobSpec:
    """A net's spec as its id names it (``s/49-2-1/lr0.1/r0``); ``wrong``: one hidden unit more."""
    m = _LAYERS.search(net_id)
    layers = [int(x) for x in m.group(1).split("-")] if m else [49, 2, 1]
    if wrong:
        layers[1] += 1
    return P.NetJobSpec(net_id=net_id, layers=layers, activations=["sigmoid"] * (len(layers) - 1), seed=seed,
                        config={"max_epochs": 100})


@dataclass
class Known:
    """What the forger knows of the farm."""

    runs: dict[str, list[str]] = field(default_factory=dict)  # run id -> net ids
    jobs: dict[str, str] = field(default_factory=dict)  # job id -> run id (attempts the victim runs or ran)

    def learn(self, status: P.StatusReply) -> None:
        for n in status.nets:
            nets = self.runs.setdefault(n.run_id, [])
            if n.net_id not in nets:
                nets.append(n.net_id)
        for w in status.workers:
            for j in w.jobs:
                run = next((r for r in self.runs if j.startswith(r + ".")), None)
                if run is not None:
                    self.jobs[j] = run


class Forger:
    def __init__(self, endpoint: str, extra: dict[str, object], me: str, victim: str, seed: int,
                 known: Known) -> None:
        self.rng = random.Random(seed)
        self.endpoint, self.extra, self.me, self.victim, self.known = endpoint, extra, me, victim, known
        self.bus = Bus(BusConfig(connect=(endpoint,), extra=dict(extra)))
        self.tokens: Bus | None = None
        self.sent: dict[str, int] = {}

    def close(self) -> None:
        if self.tokens is not None:
            self.tokens.close()
        self.bus.close()

    # -- what to lie about ------------------------------------------------------------------
    def _name(self) -> str:
        return self.rng.choice([self.me, self.victim, "ghost", self.me, self.victim])

    def _job(self) -> tuple[str, str] | None:
        """(run id, job id): a real attempt, or another attempt of a real job."""
        if not self.known.jobs:
            return None
        job_id, run = self.rng.choice(sorted(self.known.jobs.items()))
        if self.rng.random() < 0.5:
            job_id = f"{job_id.rpartition('~')[0]}~{self.rng.choice([0, 1, 2, 999, 1000, 4242, 10**9 - 1])}"
        return run, job_id

    def _spec(self, net_id: str, wrong: bool = False) -> P.NetJobSpec:
        return spec_from_id(net_id, self.rng.randrange(2**63), wrong)

    def _states(self, run: str) -> list[NetState]:
        nets = self.known.runs.get(run) or ["s/49-2-1/lr0.1/r0"]
        chosen = self.rng.sample(nets, self.rng.randint(1, len(nets)))
        out = []
        for net_id in chosen:
            s = init_state(job_from_spec(self._spec(net_id, wrong=self.rng.random() < 0.1)))
            err = self.rng.choice(FORGED_ERRORS)
            epochs = self.rng.choice([1, 20, 500])
            finished = self.rng.random() < 0.7
            out.append(replace(s, epoch=epochs, status=NetStatus.FINISHED if finished else NetStatus.RUNNING,
                               best_epoch=epochs - 1, best_test_error=err, train_error=[1.0] * epochs,
                               test_error=[err] * epochs))
        return out

    # -- sending ----------------------------------------------------------------------------
    def _ask(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        timeout = 2.0 if self.me in key and self.victim not in key else 0.3
        try:
            self.bus.query(key, payload, attachment=attachment, timeout=timeout)
        except BusError:
            pass

    def _put(self, key: str, payload: bytes) -> None:
        try:
            self.bus.put(key, payload)
        except BusError:
            pass

    def step(self) -> str:
        action = self.rng.choice(["upload", "upload", "failed", "fitness", "fitness", "status", "token", "blob",
                                  "rpc", "control", "garbage"])
        getattr(self, f"_{action}")()
        self.sent[action] = self.sent.get(action, 0) + 1
        return action

    def _upload(self) -> None:
        job = self._job()
        if job is None:
            return
        run, job_id = job
        blob = states_to_bytes(self._states(run))
        reason = self.rng.choice(["result", "result", "snapshot", "release", "requested"])
        meta = P.Upload(run_id=run, job_id=job_id, worker_id=self._name(), reason=reason,  # type: ignore[arg-type]
                        epoch=self.rng.randrange(1000), sha256=P.sha256(blob), size=len(blob))
        self._ask(P.coord_report(self._name()), blob, meta.model_dump_json().encode())

    def _failed(self) -> None:
        job = self._job()
        if job is None:
            return
        run, job_id = job
        msg = P.JobFailed(run_id=run, job_id=job_id, worker_id=self._name(), reason="Trainer exited with code 1",
                          last_epoch=self.rng.randrange(100), exit_code=self.rng.choice([1, 2, -9, None]))
        self._ask(P.coord_report(self._name()), b"", msg.model_dump_json().encode())

    def _fitness(self) -> None:
        job = self._job()
        if job is None:
            return
        run, job_id = job
        nets = self.known.runs.get(run) or ["x"]
        ids = self.rng.sample(nets, self.rng.randint(1, len(nets)))
        err = self.rng.choice(FORGED_ERRORS)
        msg: dict[str, Any] = json.loads(P.FitnessReport(
            run_id=run, job_id=job_id, worker_id=self._name(), epoch=self.rng.randrange(10**6), net_ids=ids,
            epochs=[self.rng.randrange(10**6) for _ in ids], train_error=[err] * len(ids),
            test_error=[err] * len(ids)).model_dump_json())
        if self.rng.random() < 0.3:  # lists that do not line up with net_ids
            msg[self.rng.choice(["epochs", "train_error", "test_error"])] = [err]
            msg["net_ids"] = ids + ["extra"]
        self._put(P.job_fitness(self._name(), job_id), json.dumps(msg).encode())

    def _status(self) -> None:
        wid = self.rng.choice([self.me, self.victim, "*", "ghost"])
        about = self.rng.choice([wid, wid, self.victim, "*"])
        jobs = [{"job_id": j, "run_id": r, "pid": 1, "epoch": 5, "nets": 2, "started": time.time()}
                for j, r in self.rng.sample(sorted(self.known.jobs.items()), min(2, len(self.known.jobs)))]
        st = {"kind": "worker_status", "event_id": P.new_id(), "sent": time.time(), "worker_id": about,
              "host": "h" * self.rng.choice([1, 5000]), "pid": 1, "slots": self.rng.choice([1, 2, 0, 100000]),
              # never available: a worker given jobs is trusted for them (it could fail them, which is
              # denial of service, not forgery); the lies here are all about others' work
              "speed": self.rng.choice([0, -1.0, 1e-300, 1e12, 5e6]), "available": False,
              "reason": "r" * self.rng.choice([0, 100_000]), "jobs": jobs}
        self._put(P.worker_status(wid), json.dumps(st).encode())

    def _token(self) -> None:
        if self.tokens is None or self.rng.random() < 0.3:  # tokens appear, and vanish with their session
            if self.tokens is not None:
                self.tokens.close()
            self.tokens = Bus(BusConfig(connect=(self.endpoint,), extra=dict(self.extra), lease_ms=1000))
        job = self._job()
        wid = self._name()
        try:
            if job is not None and self.rng.random() < 0.8:
                self.tokens.announce(P.alive_trainer(wid, job[1]))
            else:
                self.tokens.announce(P.alive_worker(wid))
        except Exception:  # a declaration the router refuses
            pass

    def _blob(self) -> None:
        h = "".join(self.rng.choice("0123456789abcdef") for _ in range(64))
        run = self.rng.choice(sorted(self.known.runs) or ["r"])
        key = self.rng.choice([P.coord_data(h), P.coord_ckpt(run, h), "angel/coord/data/" + "a" * 300,
                               "angel/coord/ckpt/" + h, f"angel/coord/ckpt/{run}/../{h}"])
        self._ask(key, b"")

    def _rpc(self) -> None:
        net = self.rng.choice([n for nets in self.known.runs.values() for n in nets] or ["x"])
        msg = self.rng.choice([P.Kill(net_id=net), P.Restart(net_id=net), P.Shutdown(),
                               P.StatusRequest(), P.Submit(descriptor="name: x\n")])
        self._ask(P.K_COORD_RPC, msg.model_dump_json().encode())

    def _control(self) -> None:
        job = self._job()
        if job is None:
            return
        c = P.Control(job_id=job[1], action=self.rng.choice(["kill", "release", "stop_nets", "suspend"]),
                      net_ids=self.known.runs.get(job[0], [])[:1])
        self._ask(P.worker_rpc(self.victim), c.model_dump_json().encode())

    def _garbage(self) -> None:
        key = self.rng.choice([P.worker_status(self.me), P.job_fitness(self.me, "a~1"), P.coord_report(self.me),
                               P.worker_status(self.victim), "angel/alive/coordinator"])
        payload = self.rng.randbytes(self.rng.randrange(1, 400))
        if "report" in key:
            self._ask(key, payload, self.rng.randbytes(50))
        else:
            self._put(key, payload)
