"""The coordinator (a real ``angel up`` process) against a scripted worker: a real Zenoh client that
speaks the worker protocol but misbehaves exactly as a test needs — its Trainers crash after their
liveliness token is gone, it hangs and comes back with a stale Trainer, it accepts a job and never
starts it. Each case is one the real daemon can produce but only by luck of timing.
"""

from __future__ import annotations

import textwrap
import threading
import time
from pathlib import Path

import pytest

from angel import protocol as P
from angel.local import LocalFarm
from tests.system.conftest import wait_for
from tests.system.scripted import ScriptedWorker, finish_at_once

pytestmark = [pytest.mark.system, pytest.mark.timeout(180)]


def _descriptor(tmp: Path, name: str, hidden: str = "[2]") -> Path:
    p = tmp / f"{name}.yaml"
    p.write_text(textwrap.dedent(f"""\
        name: {name}
        data:
          edges:
            generate: {{scenario: edges, exemplars: 100, seed: 3}}
        stages:
          edges:
            kind: plain
            data: edges
            hidden: {hidden}
            train: {{max_epochs: 20, learning_rate: 0.1}}
        """))
    return p


def test_crashes_are_counted_when_the_report_comes_after_the_trainer_vanished(tmp_path: Path,
                                                                              coordinator: LocalFarm) -> None:
    """The daemon's JobFailed arrives after the Trainer's token is gone (and the job already requeued
    as the next attempt): the crash still counts, so a net that crashes every Trainer fails after
    --max-crashes attempts instead of being retried for ever."""

    def crash(w: ScriptedWorker, a: P.Assign) -> bool:
        def later() -> None:
            t = w.start_trainer(a)
            time.sleep(0.3)
            w.end_trainer(a, t)  # the token vanishes first ...
            time.sleep(0.8)
            w.report_failure(a, "Trainer exited with code 1 after epoch 0", exit_code=1)  # ... the report follows

        w.script(later)
        return True

    client = coordinator.client()
    w = ScriptedWorker(coordinator.endpoint, "crashy", crash)
    try:
        run = client.submit(_descriptor(tmp_path, "crashy"))
        assert run.ok and run.run_id
        client.wait(run.run_id, timeout=90)
        # the third report ends it; attempts started while reports were on their way add a few,
        # but far fewer than --max-restarts (20) allows a Trainer that merely vanishes
        assert 3 <= len(w.assigns) <= 10, [a.job_id for a in w.assigns]
        assert len({a.job_id for a in w.assigns}) == len(w.assigns)  # every attempt its own id ...
        assert all(a.job_id.startswith(f"{run.run_id}.") for a in w.assigns)  # ... unique across runs
        (net,) = client.status(run.run_id).nets
        assert net.state == "failed"
    finally:
        w.close()
        client.close()


def test_a_stale_trainer_of_a_hung_machine_is_killed_when_it_comes_back(tmp_path: Path,
                                                                        coordinator: LocalFarm) -> None:
    """A machine hangs (its sessions drop), its job is requeued; when it comes back its old Trainer
    still holds the slot. The coordinator tells it to kill the superseded attempt."""
    hung = threading.Event()

    def hang_once(w: ScriptedWorker, a: P.Assign) -> bool:
        if hung.is_set():
            return True  # later attempts: accept and sit on them (the test ends first)
        hung.set()

        def later() -> None:
            w.start_trainer(a)
            time.sleep(0.5)
            w.vanish()
            time.sleep(4)  # well past the 1 s lease: the coordinator requeues the job
            w.connect()
            w.start_trainer(a)  # the old Trainer's session is back too

        w.script(later)
        return True

    client = coordinator.client()
    w = ScriptedWorker(coordinator.endpoint, "hangs", hang_once)
    try:
        run = client.submit(_descriptor(tmp_path, "hangs"))
        assert run.ok and run.run_id
        wait_for(lambda: bool(w.assigns) and any(c.action == "kill" and c.job_id == w.assigns[0].job_id
                                                 for c in w.controls),
                 timeout=60, what="a kill for the superseded attempt")
        wait_for(lambda: len(w.assigns) >= 2, timeout=60, what="the job offered again")
        assert w.assigns[1].job_id != w.assigns[0].job_id
    finally:
        w.close()
        client.close()


def test_a_start_never_confirmed_is_retried_as_a_new_attempt(tmp_path: Path, coordinator: LocalFarm) -> None:
    """A worker accepts a job and then neither trains nor refuses it: after --start-timeout the job
    goes to the next machine under a new attempt id, and the silent one is told to drop the old."""
    client = coordinator.client()
    mute = ScriptedWorker(coordinator.endpoint, "mute", lambda w, a: True)
    wait_for(lambda: any(r.worker_id == "mute" for r in client.status().workers), timeout=30, what="mute seen")
    run = client.submit(_descriptor(tmp_path, "mute"))
    assert run.ok and run.run_id
    wait_for(lambda: bool(mute.assigns), timeout=30, what="the first start")
    other = ScriptedWorker(coordinator.endpoint, "other", lambda w, a: True)
    try:
        wait_for(lambda: bool(other.assigns) or len(mute.assigns) > 1, timeout=30, what="a second start")
        first = mute.assigns[0].job_id
        second = (other.assigns or mute.assigns[1:])[0].job_id
        assert second != first and second.rpartition("~")[0] == first.rpartition("~")[0]
        wait_for(lambda: any(c.action == "kill" and c.job_id == first for c in mute.controls), timeout=30,
                 what="the unconfirmed attempt dropped")
    finally:
        mute.close()
        other.close()
        client.close()


def test_a_checkpoint_damaged_in_transit_is_refused_and_the_last_good_one_used(tmp_path: Path,
                                                                               coordinator: LocalFarm) -> None:
    """Uploads are checked: a blob whose SHA-256 does not match its header, or one that does not load
    as a checkpoint, is refused (``stored: false``); after the Trainer dies the job resumes from the
    last checkpoint that was stored."""
    from mammoth_core.checkpoint import states_to_bytes
    from mammoth_core.state import init_state
    from workers.trainer import job_from_spec

    replies: list[P.UploadReply] = []
    good: list[str] = []

    def upload(w: ScriptedWorker, a: P.Assign, blob: bytes, sha: str) -> P.UploadReply:
        assert w.bus is not None
        meta = P.Upload(run_id=a.run_id, job_id=a.job_id, worker_id=w.wid, reason="snapshot", epoch=0,
                        sha256=sha, size=len(blob))
        r = P.UploadReply.model_validate_json(w.bus.ask(P.coord_report(w.wid), blob,
                                                        attachment=meta.model_dump_json().encode(), timeout=10))
        replies.append(r)
        return r

    def first(w: ScriptedWorker, a: P.Assign) -> bool:
        if good:  # the restart: the test reads its resume hash
            return True

        def later() -> None:
            t = w.start_trainer(a)
            blob = states_to_bytes([init_state(job_from_spec(n)) for n in a.nets])
            upload(w, a, blob[: len(blob) // 2], P.sha256(blob))  # truncated on the way
            upload(w, a, blob[: len(blob) // 2], P.sha256(blob[: len(blob) // 2]))  # consistent, but no checkpoint
            if upload(w, a, blob, P.sha256(blob)).stored:
                good.append(P.sha256(blob))
            damaged = bytearray(blob)
            damaged[-1] ^= 0xFF
            upload(w, a, bytes(damaged), P.sha256(blob))  # a later snapshot, damaged: refused
            w.end_trainer(a, t)  # the Trainer dies

        w.script(later)
        return True

    client = coordinator.client()
    w = ScriptedWorker(coordinator.endpoint, "uploader", first)
    try:
        run = client.submit(_descriptor(tmp_path, "uploads"))
        assert run.ok and run.run_id
        wait_for(lambda: len(w.assigns) >= 2, timeout=60, what="the job started again")
        assert [r.stored for r in replies] == [False, False, True, False], replies
        assert "damaged in transit" in replies[0].reason and "damaged in transit" in replies[3].reason
        assert [r.resend for r in replies] == [True, False, False, True]
        assert w.assigns[0].resume is None and w.assigns[1].resume == good[0]
    finally:
        w.close()
        client.close()


def test_a_trainer_killed_by_a_signal_is_not_counted_as_a_crash(tmp_path: Path, coordinator: LocalFarm) -> None:
    """Trainers that die by a signal (an OOM kill, an operator) are the machine's bad luck, not the
    job's: reports with a negative ``exit_code`` do not count towards --max-crashes (3)."""

    def killed(w: ScriptedWorker, a: P.Assign) -> bool:
        def later() -> None:
            t = w.start_trainer(a)
            time.sleep(0.3)
            w.end_trainer(a, t)
            time.sleep(0.3)
            w.report_failure(a, "Trainer exited with signal 9 after epoch 0", exit_code=-9)

        w.script(later)
        return True

    client = coordinator.client()
    w = ScriptedWorker(coordinator.endpoint, "oom", killed)
    try:
        run = client.submit(_descriptor(tmp_path, "oom"))
        assert run.ok and run.run_id
        wait_for(lambda: len(w.assigns) >= 7, timeout=90, what="attempts beyond --max-crashes")
        (net,) = client.status(run.run_id).nets
        assert net.state != "failed"
    finally:
        w.close()
        client.close()


@pytest.mark.parametrize("busy", [True, False])
def test_a_busy_refusal_is_offered_again_at_once(tmp_path: Path, coordinator: LocalFarm, busy: bool) -> None:
    """A worker that refuses with ``busy`` (its slot frees a moment later) is held back a second and
    offered the job again; any other refusal (its owner is back) keeps that job off it for longer.
    The reason's words are the same in both cases: only the field decides. (The worker reports its
    status only every 20 s here, so nothing but the refusal decides when it is offered work again.)"""

    def refuse_first(w: ScriptedWorker, a: P.Assign) -> bool | P.AssignReply:
        if len(w.assigns) == 1:
            return P.AssignReply(accepted=False, reason="all 1 slots busy", busy=busy)
        return True

    client = coordinator.client()
    w = ScriptedWorker(coordinator.endpoint, "full", refuse_first, beat=20)
    try:
        run = client.submit(_descriptor(tmp_path, "full"))
        assert run.ok and run.run_id
        wait_for(lambda: bool(w.assigns), timeout=30, what="the first offer")
        time.sleep(3.5)
        if busy:
            assert len(w.assigns) >= 2 and w.assign_times[1] - w.assign_times[0] < 3.5
        else:
            assert len(w.assigns) == 1  # unavailable until its next status or probe (5-15 s)
    finally:
        w.close()
        client.close()


def test_a_worker_that_vanishes_before_taking_a_job_costs_it_no_restart(tmp_path: Path,
                                                                         coordinator: LocalFarm) -> None:
    """A machine offered a job drops off the bus before it answers: nothing ran there, so the job is
    offered again without a restart counted and without a net_failed in its record (a valid worker
    could otherwise exhaust a job's restarts, or fill its record with failures, by coming and going)."""
    import os
    import socket

    from angel import events as E
    from angel.bus import Bus, BusConfig, Request
    from angel.store import FileRunStore

    offered = threading.Event()
    presence = Bus(BusConfig(connect=(coordinator.endpoint,), lease_ms=1000))
    rpc = Bus(BusConfig(connect=(coordinator.endpoint,), lease_ms=1000))

    def answer(req: Request) -> bytes:
        if isinstance(P.parse(P.WorkerRequest, req.payload), P.Assign) and not offered.is_set():
            offered.set()
            presence.close()  # its token vanishes while the coordinator waits for the answer
            time.sleep(1.5)
        return P.AssignReply(accepted=True).model_dump_json().encode()

    rpc.serve(P.worker_rpc("flaky"), answer)
    presence.announce(P.alive_worker("flaky"))
    status = P.WorkerStatus(worker_id="flaky", host=socket.gethostname(), pid=os.getpid(), slots=1, speed=1e9,
                            available=True).model_dump_json().encode()
    client = coordinator.client()

    def seen() -> bool:  # a put right after a session opens may precede its routes: say it again until heard
        presence.put(P.worker_status("flaky"), status)
        return any(r.worker_id == "flaky" for r in client.status().workers)

    wait_for(seen, timeout=30, every=0.3, what="flaky seen")

    def beat() -> None:  # as a worker does, until it is offered the job (the Executor must hear it too)
        while not offered.wait(0.3):
            try:
                presence.put(P.worker_status("flaky"), status)
            except Exception:  # closed under us once the job was offered
                return

    threading.Thread(target=beat, daemon=True).start()

    try:
        run = client.submit(_descriptor(tmp_path, "flaky"))
        assert run.ok and run.run_id
        wait_for(offered.is_set, timeout=30, what="the job offered to the flaky worker")
        w1 = ScriptedWorker(coordinator.endpoint, "w1", finish_at_once)
        try:
            client.wait(run.run_id, timeout=60)
        finally:
            w1.close()
        events = list(FileRunStore(coordinator.runs / "runs").replay(run.run_id))
        assert not any(isinstance(e, E.NetFailed) for e in events), [e for e in events if isinstance(e, E.NetFailed)]
        assert any(isinstance(e, E.NetQueued) and "vanished before it took the job" in e.reason for e in events)
    finally:
        rpc.close()
        client.close()
