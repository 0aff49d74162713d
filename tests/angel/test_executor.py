"""ExecutorState: placement fastest-first, refusals, randomised rechecks, moves to faster machines."""

from __future__ import annotations

from angel.executor import ExecutorState, ProbeWorker, ReleaseJob, StartJob


def _ex(**kw) -> ExecutorState:  # type: ignore[no-untyped-def]
    ex = ExecutorState(**kw)
    ex.worker_status("slow", speed=1e6, slots=1, available=True, now=0)
    ex.worker_status("fast", speed=4e6, slots=1, available=True, now=0)
    ex.worker_status("mid", speed=2e6, slots=2, available=True, now=0)
    return ex


def test_jobs_start_on_the_fastest_free_machines_in_queue_order() -> None:
    ex = _ex()
    for j in ("a", "b", "c", "d", "e"):
        ex.enqueue(j, work_left=1e7, now=0)
    cmds = ex.tick(1)
    assert cmds == [StartJob("a", "fast"), StartJob("b", "mid"), StartJob("c", "mid"), StartJob("d", "slow")]
    assert ex.queue == ["e"]
    ex.finished("b")
    assert ex.tick(2) == [StartJob("e", "mid")]


def test_unavailable_machines_get_nothing_and_are_probed_at_random_intervals() -> None:
    ex = ExecutorState(seed=3)
    ex.worker_status("w", speed=1e6, slots=1, available=False, now=0)
    ex.enqueue("a", 1e6, now=0)
    assert ex.tick(1) == []
    probes = [t for t in range(1, 200) if ProbeWorker("w") in ex.tick(t)]
    gaps = [b - a for a, b in zip(probes, probes[1:])]
    assert probes and all(5 <= g <= 16 for g in gaps) and len(set(gaps)) > 1
    ex.worker_status("w", speed=1e6, slots=1, available=True, now=300)
    assert ex.tick(301) == [StartJob("a", "w")]


def test_a_refusal_sends_the_job_elsewhere_first() -> None:
    ex = _ex()
    ex.enqueue("a", 1e7, now=0)
    assert ex.tick(1) == [StartJob("a", "fast")]
    ex.refused("a", "fast", now=2)  # the owner came back just before the start
    assert ex.tick(3) == [StartJob("a", "mid")]


def test_start_never_confirmed_is_retried_elsewhere() -> None:
    ex = _ex(start_timeout=30)
    ex.enqueue("a", 1e7, now=0)
    ex.tick(1)
    assert ex.tick(40)[0] == StartJob("a", "mid")


def test_worker_gone_returns_its_jobs() -> None:
    ex = _ex()
    ex.enqueue("a", 1e7, now=0)
    ex.enqueue("b", 1e7, now=0)
    ex.tick(1)
    ex.started("a", "fast", 2)
    assert ex.worker_gone("fast") == ["a"]
    assert "fast" not in ex.machines and ex.jobs["a"].worker_id is None


def test_a_faster_machine_freeing_up_takes_over_when_the_gain_beats_the_move() -> None:
    ex = ExecutorState(move_cost=10)
    ex.worker_status("slow", speed=1e6, slots=1, available=True, now=0)
    ex.enqueue("a", work_left=1e8, now=0)  # 100 s on the slow machine
    assert ex.tick(1) == [StartJob("a", "slow")]
    ex.started("a", "slow", 2)
    ex.worker_status("fast", speed=5e6, slots=1, available=True, now=3)
    cmds = ex.tick(4)
    assert len(cmds) == 1 and isinstance(cmds[0], ReleaseJob) and cmds[0].worker_id == "slow"
    assert "moving to fast" in cmds[0].reason
    assert ex.machines["fast"].reserved_for == "a"
    # the release arrives: the job is queued again and goes to the reserved fast machine
    ex.enqueue("a", work_left=9e7, now=5, front=True)
    ex.worker_status("other", speed=9e6, slots=1, available=True, now=5)  # even a faster newcomer
    assert ex.tick(6)[0] == StartJob("a", "fast")


def test_no_move_when_the_remaining_work_is_too_small_or_the_machine_barely_faster() -> None:
    ex = ExecutorState(move_cost=10)
    ex.worker_status("slow", speed=1e6, slots=1, available=True, now=0)
    ex.enqueue("a", work_left=5e6, now=0)  # 5 s left: moving costs 10
    ex.tick(1)
    ex.started("a", "slow", 1)
    ex.worker_status("fast", speed=5e6, slots=1, available=True, now=2)
    assert ex.tick(3) == []
    ex.progress("a", 1e9)
    ex.worker_status("fast", speed=1.1e6, slots=1, available=True, now=4)  # only 10% faster
    assert ex.tick(5) == []


def test_a_move_that_never_happens_is_called_off() -> None:
    ex = ExecutorState(move_cost=1, release_timeout=60)
    ex.worker_status("slow", speed=1e6, slots=1, available=True, now=0)
    ex.enqueue("a", work_left=1e8, now=0)
    ex.tick(1)
    ex.started("a", "slow", 1)
    ex.worker_status("fast", speed=5e6, slots=1, available=True, now=2)
    assert isinstance(ex.tick(3)[0], ReleaseJob)
    ex.tick(100)
    assert ex.jobs["a"].state == "running" and ex.machines["fast"].reserved_for is None
