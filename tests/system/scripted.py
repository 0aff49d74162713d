"""A scripted worker for tests of the coordinator: a real Zenoh client that speaks the worker
protocol but does exactly what a test tells it (accept and sit on a job, crash its Trainers after
their token is gone, hang and come back, upload what the test hands it)."""

from __future__ import annotations

import os
import socket
import threading
import time
from collections.abc import Callable

from dataclasses import replace

from angel import protocol as P
from angel.bus import Bus, BusConfig, Request
from mammoth_core.checkpoint import states_to_bytes
from mammoth_core.state import NetState, NetStatus, init_state
from workers.trainer import job_from_spec

GENUINE = 0.25  # the test error a scripted worker's results claim


class ScriptedWorker:
    """A worker id on its own Zenoh session: status every ``beat`` s, RPCs recorded and answered by ``on_assign``."""

    def __init__(self, endpoint: str, wid: str,
                 on_assign: Callable[[ScriptedWorker, P.Assign], bool | P.AssignReply], beat: float = 0.3,
                 slots: int = 1) -> None:
        self.endpoint, self.wid, self.on_assign, self.beat, self.slots = endpoint, wid, on_assign, beat, slots
        self.assigns: list[P.Assign] = []
        self.assign_times: list[float] = []
        self.controls: list[P.Control] = []
        self.jobs: list[P.JobInfo] = []  # what its status claims to run
        self.trainers: dict[str, Bus] = {}
        self.bus: Bus | None = None
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.connect()
        threading.Thread(target=self._beat, daemon=True).start()

    def _session(self) -> Bus:
        return Bus(BusConfig(connect=(self.endpoint,), lease_ms=1000))

    def connect(self) -> None:
        bus = self._session()
        bus.serve(P.worker_rpc(self.wid), self._rpc)
        bus.announce(P.alive_worker(self.wid))
        self.bus = bus
        self.publish()

    def vanish(self) -> None:
        """The machine hangs: its sessions (worker and Trainers) drop off the network."""
        with self.lock:
            bus, self.bus = self.bus, None
        assert bus is not None
        bus.close()
        for t in self.trainers.values():
            t.close()

    def publish(self) -> None:
        with self.lock:
            bus = self.bus
            st = P.WorkerStatus(worker_id=self.wid, host=socket.gethostname(), pid=os.getpid(), slots=self.slots,
                                speed=1e6, available=True, jobs=list(self.jobs))
        if bus is not None:
            bus.put(P.worker_status(self.wid), st.model_dump_json().encode())

    def _beat(self) -> None:
        while not self.stop.wait(self.beat):
            try:
                self.publish()
            except Exception:  # a session closing under us
                pass

    def _rpc(self, req: Request) -> bytes:
        msg = P.parse(P.WorkerRequest, req.payload)
        if isinstance(msg, P.Assign):
            self.assigns.append(msg)
            self.assign_times.append(time.monotonic())
            ok = self.on_assign(self, msg)
            reply = ok if isinstance(ok, P.AssignReply) else P.AssignReply(accepted=ok, reason="" if ok else "scripted refusal")
            return reply.model_dump_json().encode()
        if isinstance(msg, P.Control):
            self.controls.append(msg)
            if msg.action == "kill" and msg.job_id in self.trainers:
                self.trainers.pop(msg.job_id).close()
                self.jobs = [j for j in self.jobs if j.job_id != msg.job_id]
            return P.ControlReply(ok=True).model_dump_json().encode()
        return P.WorkerStatus(worker_id=self.wid, host="h", pid=os.getpid(), slots=self.slots, speed=1e6,
                              available=True, jobs=list(self.jobs)).model_dump_json().encode()

    def script(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` in the background; errors once the test has closed this worker are expected."""

        def run() -> None:
            try:
                fn()
            except Exception:
                if not self.stop.is_set():
                    raise

        threading.Thread(target=run, daemon=True).start()

    def start_trainer(self, a: P.Assign) -> Bus:
        t = self._session()
        t.announce(P.alive_trainer(self.wid, a.job_id))
        self.trainers[a.job_id] = t
        self.jobs.append(P.JobInfo(job_id=a.job_id, run_id=a.run_id, pid=os.getpid(), epoch=0, nets=len(a.nets),
                                   started=time.time()))
        return t

    def end_trainer(self, a: P.Assign, t: Bus) -> None:
        """The job's Trainer exits: it leaves the status and its session (and token) closes."""
        self.trainers.pop(a.job_id, None)
        self.jobs = [j for j in self.jobs if j.job_id != a.job_id]
        t.close()

    def report_failure(self, a: P.Assign, reason: str, exit_code: int | None) -> None:
        assert self.bus is not None
        msg = P.JobFailed(run_id=a.run_id, job_id=a.job_id, worker_id=self.wid, reason=reason, last_epoch=0,
                          exit_code=exit_code)
        self.bus.ask(P.coord_report(self.wid), b"", attachment=msg.model_dump_json().encode(), timeout=10)

    def close(self) -> None:
        self.stop.set()
        for t in self.trainers.values():
            t.close()
        if self.bus is not None:
            self.bus.close()


def finished_states(a: P.Assign, error: float, nets: list[P.NetJobSpec] | None = None) -> list[NetState]:
    """Well-formed final states for an assignment's nets, claiming ``error`` as their best."""
    out = []
    for n in nets if nets is not None else a.nets:
        s = init_state(job_from_spec(n))
        out.append(replace(s, epoch=20, status=NetStatus.FINISHED, best_epoch=10, best_test_error=error,
                           train_error=[1.0] * 20, test_error=[error] * 20))
    return out


def upload(bus: Bus, sender: str, a: P.Assign, job_id: str, states: list[NetState],
           reason: str = "result") -> P.UploadReply:
    blob = states_to_bytes(states)
    meta = P.Upload(run_id=a.run_id, job_id=job_id, worker_id=sender, reason=reason,  # type: ignore[arg-type]
                    epoch=20, sha256=P.sha256(blob), size=len(blob))
    return P.UploadReply.model_validate_json(bus.ask(P.coord_report(sender), blob,
                                                     attachment=meta.model_dump_json().encode(), timeout=10))


def finish_at_once(w: ScriptedWorker, a: P.Assign) -> bool:
    """An ``on_assign`` that accepts the job, starts its Trainer and hands in its result at once."""
    def later() -> None:
        t = w.start_trainer(a)
        assert w.bus is not None
        upload(w.bus, w.wid, a, a.job_id, finished_states(a, GENUINE))
        w.end_trainer(a, t)

    w.script(later)
    return True
