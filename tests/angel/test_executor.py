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


def test_a_refusal_heard_after_its_worker_vanished_still_queues_the_job() -> None:
    """The worker dies while its Assign is in flight: the Executor hears it vanish first (and
    forgets the job's placement, leaving the requeue to the Monitor), then the Monitor's order
    that the Assign was refused (the Monitor had settled the job as refused, so its list of the
    dead worker's jobs left it out). The job must be queued again, not lost: with nothing
    placing it, a run waited forever."""
    ex = _ex()
    ex.enqueue("a", 1e7, now=0)
    assert ex.tick(1) == [StartJob("a", "fast")]
    assert ex.worker_gone("fast") == ["a"]
    ex.refused("a", "fast", now=2)
    assert ex.queue == ["a"]
    assert ex.tick(3) == [StartJob("a", "mid")]
    ex.refused("a", "fast", now=4)  # a stale refusal from the dead worker: the job stays where it is
    assert ex.queue == [] and ex.tick(5) == []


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


def test_a_worker_s_devices_are_machines_of_their_own_placed_by_speed() -> None:
    """A worker with a CPU (1 M/s, 2 slots) and a GPU (20 M/s): the biggest of the jobs placed at
    once goes to the GPU, whatever the queue order; the GPU is its own machine, named worker@device."""
    ex = ExecutorState()
    ex.worker_status("w", speed=1e6, slots=2, available=True, now=0,
                     devices=[("cpu", 1e6, 2), ("cuda:0", 2e7, 1)])
    assert sorted(ex.machines) == ["w", "w@cuda:0"] and ex.machines["w@cuda:0"].device == "cuda:0"
    for j, work in (("small", 1e6), ("big", 1e9), ("mid", 1e7)):
        ex.enqueue(j, work_left=work, now=0)
    cmds = ex.tick(1)
    assert cmds == [StartJob("big", "w", "cuda:0"), StartJob("mid", "w", "cpu"), StartJob("small", "w", "cpu")]
    ex.started("big", "w", 2)
    assert ex.jobs["big"].state == "running" and ex.jobs["big"].worker_id == "w@cuda:0"
    ex.started("mid", "someone-else", 2)  # only the worker it runs on confirms it
    assert ex.jobs["mid"].state == "starting"


def test_a_gpu_frees_up_and_a_long_cpu_job_moves_to_it() -> None:
    ex = ExecutorState(move_cost=10)
    ex.worker_status("w", speed=1e6, slots=1, available=True, now=0, devices=[("cpu", 1e6, 1), ("cuda:0", 2e7, 1)])
    ex.enqueue("gpu-job", 1e9, now=0)
    ex.enqueue("cpu-job", 1e8, now=0)
    assert ex.tick(1) == [StartJob("gpu-job", "w", "cuda:0"), StartJob("cpu-job", "w", "cpu")]
    for j in ("gpu-job", "cpu-job"):
        ex.started(j, "w", 2)
    ex.finished("gpu-job")
    (release,) = ex.tick(3)  # 100 s left on the CPU, 5 s on the GPU: worth the move
    assert release == ReleaseJob("cpu-job", "w", release.reason) and "w@cuda:0" in release.reason
    assert ex.jobs["cpu-job"].prefer == "w@cuda:0"
    ex.enqueue("cpu-job", 1e8, now=4, front=True)  # released: queued again, the GPU kept for it
    assert ex.tick(5) == [StartJob("cpu-job", "w", "cuda:0")]


def test_a_refusal_or_a_vanishing_worker_takes_every_device_of_it() -> None:
    ex = ExecutorState(seed=1)
    ex.worker_status("w", speed=1e6, slots=1, available=True, now=0, devices=[("cpu", 1e6, 1), ("cuda:0", 2e7, 1)])
    ex.worker_status("other", speed=5e5, slots=1, available=True, now=0)
    ex.enqueue("a", 1e9, now=0)
    assert ex.tick(1) == [StartJob("a", "w", "cuda:0")]
    ex.refused("a", "w", now=2)  # its owner is back: the CPU is not free either
    assert not ex.machines["w"].available and not ex.machines["w@cuda:0"].available
    assert ex.tick(3) == [StartJob("a", "other")]
    ticks = [[c for c in ex.tick(t) if isinstance(c, ProbeWorker)] for t in range(4, 40)]
    assert any(ticks) and all(probes in ([], [ProbeWorker("w")]) for probes in ticks)  # one a worker, not a device
    ex.worker_status("w", speed=1e6, slots=1, available=True, now=50, devices=[("cpu", 1e6, 1), ("cuda:0", 2e7, 1)])
    ex.enqueue("b", 1e6, now=50)
    assert ex.tick(51) == [StartJob("b", "w", "cuda:0")]
    assert ex.worker_gone("w") == ["b"] and not [k for k in ex.machines if k.startswith("w")]
    ex.worker_status("w", speed=1e6, slots=1, available=True, now=60, devices=[("cpu", 1e6, 1), ("cuda:0", 2e7, 1)])
    ex.worker_status("w", speed=1e6, slots=1, available=True, now=61)  # the GPU is no longer offered
    assert sorted(k for k in ex.machines if k.startswith("w")) == ["w"]


def test_a_start_names_the_data_sets_the_jobs_next_in_the_queue_want() -> None:
    """Each start carries the data sets (other than its own) of the jobs at the front of the queue
    after the tick's placements, first wanted first, at most PREFETCH of them: the next machine to
    free up takes those jobs, and the worker fetches what it lacks meanwhile."""
    a, b, c, d = ("a" * 64, "b" * 64, "c" * 64, "d" * 64)
    ex = ExecutorState()
    ex.worker_status("w", speed=1e6, slots=1, available=True, now=0)
    for job, data in (("j1", a), ("j2", a), ("j3", b), ("j4", c), ("j5", d)):
        ex.enqueue(job, 1e6, now=0, data=data)
    assert ex.tick(1) == [StartJob("j1", "w", prefetch=(b, c))]  # j2 trains on the data j1 has
    ex.finished("j1")
    ex.enqueue("j6", 1e6, now=2)  # nothing said of its data (an older Monitor): no hint for it
    assert ex.tick(3) == [StartJob("j2", "w", prefetch=(b, c))]
    ex.finished("j2")
    assert ex.tick(4) == [StartJob("j3", "w", prefetch=(c, d))]
    ex.finished("j3")
    ex.enqueue("j5", 1e6, now=5, front=True)  # requeued: its data stays known
    assert ex.tick(6) == [StartJob("j5", "w", prefetch=(c,))]


def test_no_start_names_data_when_the_queue_is_empty() -> None:
    ex = _ex()
    ex.enqueue("a", 1e7, now=0, data="a" * 64)
    ex.enqueue("b", 1e7, now=0, data="b" * 64)
    assert [c.prefetch for c in ex.tick(1) if isinstance(c, StartJob)] == [(), ()]
