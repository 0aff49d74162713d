"""The distributed runtime with real processes on 127.0.0.1: a coordinator (router + coordinator
process) and worker daemons that start real Trainer children, all talking over Zenoh with
multicast scouting off and explicit endpoints. Faults are real signals sent by PID.
"""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest

from angel import events as E
from angel.local import LocalFarm
from angel.exceptions import StoreError
from angel.store import FileRunStore
from mammoth_core.bundle import BF16_REFRESH
from mammoth_core.checkpoint import states_from_bytes
from tests.system.conftest import REPO, wait_for

pytestmark = [pytest.mark.system, pytest.mark.timeout(300)]


def _descriptor(tmp: Path, name: str, *, hidden: str, repeats: int, epochs: int, exemplars: int = 300,
                checkpoint_every: int = 50, eval_every: int = 1, max_bundle: int = 4, precision: str = "fp32") -> Path:
    p = tmp / f"{name}.yaml"
    p.write_text(textwrap.dedent(f"""\
        name: {name}
        concurrency: 100
        max_bundle: {max_bundle}
        data:
          edges:
            generate: {{scenario: edges, exemplars: {exemplars}, seed: 3}}
        stages:
          edges:
            kind: plain
            data: edges
            hidden: {hidden}
            repeats: {repeats}
            train: {{max_epochs: {epochs}, learning_rate: 0.1, checkpoint_every: {checkpoint_every}, eval_every: {eval_every},
                     precision: {precision}}}
        """))
    return p


class Farm:
    def __init__(self, root: Path, workers: int, **kw: object) -> None:
        kw.setdefault("threads", 1)  # the same in every farm, so curves can be compared bit for bit
        self.f = LocalFarm(root, workers, **kw)  # type: ignore[arg-type]
        self.f.start()
        self.client = self.f.client(timeout=60)
        self.f.wait_for_workers(self.client, timeout=90)

    @property
    def store(self) -> FileRunStore:
        return FileRunStore(self.f.runs / "runs")

    def submit(self, path: Path) -> str:
        reply = self.client.submit(path)
        assert reply.ok, reply.errors
        assert reply.run_id is not None
        return reply.run_id

    def wait(self, run_id: str, timeout: float = 240) -> None:
        self.client.wait(run_id, timeout=timeout)

    def nets(self, run_id: str) -> dict[str, object]:
        return {n.net_id: n for n in self.client.status(run_id).nets}

    def logs(self) -> str:
        out = []
        for p in sorted(self.f.log_dir.glob("*.log")):
            out.append(f"===== {p.name} =====\n{p.read_text(errors='replace')[-6000:]}")
        return "\n".join(out)

    def close(self) -> None:
        try:
            self.client.close()
        finally:
            self.f.stop()


@pytest.fixture
def farms(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[list[Farm]]:
    made: list[Farm] = []
    yield made
    failed = getattr(request.node, "rep_call", None) is not None and request.node.rep_call.failed
    for farm in made:
        if failed:
            sys.stderr.write(farm.logs())
        farm.close()


def _curves(store: FileRunStore, run_id: str) -> dict[str, tuple[list[float], list[float]]]:
    table = store.fitness(run_id)
    out = {}
    for net in store.nets(run_id):
        c = table.curve(net.net_id)
        out[net.net_id] = ([float(x) for x in c.train_error], [float(x) for x in c.test_error])
    return out


def _same(a: tuple[list[float], list[float]], b: tuple[list[float], list[float]]) -> bool:
    """Equal curves, NaN (not evaluated) matching NaN."""
    return [repr(x) for x in a[0] + a[1]] == [repr(x) for x in b[0] + b[1]]


def _finished_once(store: FileRunStore, run_id: str) -> Counter[str]:
    finished: Counter[str] = Counter()
    for ev in store.replay(run_id):
        if isinstance(ev, E.NetFinished):
            finished.update(r.net_id for r in ev.results)
    return finished


def _readable_finished(store: FileRunStore, run_id: str) -> Counter[str]:
    """The results a run's log holds so far, read while its writer is at work (empty while unreadable)."""
    try:
        return _finished_once(store, run_id)
    except StoreError:
        return Counter()


def _assert_complete(store: FileRunStore, run_id: str, n: int) -> None:
    state = store.state(run_id)
    assert len(state.nets) == n
    assert not state.running() and not state.pending(), "nets left running or queued"
    finished = _finished_once(store, run_id)
    assert set(finished) == set(state.nets) and max(finished.values()) == 1, finished


def _reference(tmp: Path, farms: list[Farm], desc: Path) -> dict[str, tuple[list[float], list[float]]]:
    ref = Farm(tmp / "ref", 1)
    farms.append(ref)
    run = ref.submit(desc)
    ref.wait(run)
    return _curves(ref.store, run)


def test_24_nets_on_3_workers_equal_one_worker(tmp_path: Path, farms: list[Farm]) -> None:
    desc = _descriptor(tmp_path, "grid24", hidden="[1, 2, 3, 4, 6, 8]", repeats=4, epochs=200)
    farm = Farm(tmp_path / "three", 3)
    farms.append(farm)
    run = farm.submit(desc)
    farm.wait(run)
    _assert_complete(farm.store, run, 24)
    used = {n.worker for n in farm.nets(run).values()}  # type: ignore[attr-defined]
    assert len(used) >= 2, f"the work did not spread: {used}"
    three = _curves(farm.store, run)
    one = _reference(tmp_path, farms, desc)
    assert three.keys() == one.keys() and len(three) == 24
    for net_id in three:
        assert _same(three[net_id], one[net_id]), f"{net_id}: curves differ between 3 workers and 1"


def _running_net(farm: Farm, run_id: str, min_epoch: int, max_epoch: int = 10**9) -> tuple[str, str]:
    """(worker, net id) of a net of ``run_id`` running between ``min_epoch`` and ``max_epoch``."""
    def find() -> tuple[str, str] | None:
        for n in farm.client.status(run_id).nets:
            if n.state == "running" and min_epoch <= n.epoch <= max_epoch and n.worker:
                return n.worker, n.net_id
        return None

    return wait_for(find, timeout=120, what=f"a net past epoch {min_epoch}")  # type: ignore[no-any-return]


def _signal(pid: int, sig: int) -> None:
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        pass


def _running_job(farm: Farm, run_id: str, min_epoch: int) -> str:
    """The worker running a net of ``run_id`` past ``min_epoch``."""
    return _running_net(farm, run_id, min_epoch)[0]


def _worker_proc(farm: Farm, wid: str) -> subprocess.Popen[bytes]:
    return farm.f.procs["worker-" + wid.rsplit("-", 1)[-1]]


def _trainer_pids(farm: Farm, wid: str) -> list[int]:
    """PIDs of a worker's Trainer children, from the worker's own status reply."""
    from angel import protocol as P

    for r in farm.client.bus.query(P.worker_rpc(wid), P.WorkerStatusRequest().model_dump_json().encode(), timeout=5):
        if r.ok:
            return [j.pid for j in P.WorkerStatus.model_validate_json(r.payload).jobs if j.pid]
    return []


@pytest.mark.parametrize("whole_machine", [False, True], ids=["daemon-only", "daemon-and-trainer"])
def test_a_worker_killed_mid_run_loses_nothing(tmp_path: Path, farms: list[Farm], whole_machine: bool) -> None:
    desc = _descriptor(tmp_path, "kill", hidden="[2, 3, 4, 6]", repeats=2, epochs=6000, exemplars=600,
                       checkpoint_every=500, eval_every=20, max_bundle=4)
    farm = Farm(tmp_path / "farm", 3)
    farms.append(farm)
    run = farm.submit(desc)
    # a net well past its first checkpoint (epoch 500) and far from its end, so it is still on
    # the victim when the kill lands
    victim, net_id = _running_net(farm, run, 600, 3000)
    trainers = _trainer_pids(farm, victim) if whole_machine else []
    proc = _worker_proc(farm, victim)
    # the machine dies at one instant: freeze its processes first, so that neither the daemon sees
    # its Trainers die nor an orphaned Trainer hands its work back before it is gone
    for pid in trainers:
        _signal(pid, signal.SIGSTOP)
    os.kill(proc.pid, signal.SIGKILL)  # the daemon, by PID
    for pid in trainers:
        _signal(pid, signal.SIGKILL)
    proc.wait(10)
    farm.wait(run)
    _assert_complete(farm.store, run, 8)
    events = list(farm.store.replay(run))
    restarted = [e for e in events if isinstance(e, E.NetRestarted)]
    moved = [e for e in events if isinstance(e, E.NetMoved)]
    assert restarted or moved, "the killed worker's nets were never restarted or moved"
    if whole_machine:
        mine = [e for e in restarted if net_id in e.net_ids]
        assert mine, f"{net_id} was on the killed machine but never restarted"
        assert all(e.checkpoint for e in mine), f"{net_id} restarted from scratch although it had a checkpoint"
    got = _curves(farm.store, run)
    ref = _reference(tmp_path, farms, desc)
    for net_id in ref:
        assert _same(got[net_id], ref[net_id]), f"{net_id}: curve differs from an uninterrupted run"


def test_nets_that_set_no_checkpoint_interval_are_snapshotted_by_training_time(tmp_path: Path,
                                                                               farms: list[Farm]) -> None:
    """checkpoint_every 0: the Trainer snapshots every --snapshot-seconds of training (by time,
    not every N epochs, whose cost varies a thousandfold), and pausing for it changes no curve.
    The nets train in bf16 (their stage's train.precision), which the snapshots show: they carry
    the running pre-activation sums that only bf16 training keeps, and resume exactly from them."""
    desc = _descriptor(tmp_path, "timed", hidden="[2, 3]", repeats=1, epochs=8000, exemplars=600,
                       checkpoint_every=0, eval_every=50, max_bundle=2, precision="bf16")
    farm = Farm(tmp_path / "farm", 1, coordinator_args=("--snapshot-seconds", "0.5"))
    farms.append(farm)
    run = farm.submit(desc)
    farm.wait(run)
    _assert_complete(farm.store, run, 2)
    events = list(farm.store.replay(run))
    snaps = [e for e in events if isinstance(e, E.NetCheckpointed) and e.purpose == "snapshot"]
    started = next(e.time_ns for e in events if isinstance(e, E.NetStarted))
    ended = max(e.time_ns for e in events if isinstance(e, E.NetFinished))
    assert len(snaps) >= 2, f"{len(snaps)} snapshots in {(ended - started) / 1e9:.1f} s of training"
    assert len(snaps) <= (ended - started) / 1e9 / 0.5 + 1, "more snapshots than one per 0.5 s"
    epochs = [max(e.epochs) for e in snaps]
    assert epochs == sorted(epochs) and len(set(epochs)) == len(epochs), epochs
    print(f"\n{len(snaps)} timed snapshots in {(ended - started) / 1e9:.1f} s, at epochs {epochs}")
    kept = {}  # the store keeps only the latest snapshots
    for e in snaps:
        try:
            kept[max(e.epochs)] = states_from_bytes(farm.store.checkpoint_bytes(run, e.file))
        except StoreError:
            pass
    between = [states for epoch, states in kept.items() if epoch % BF16_REFRESH]
    assert between, f"no snapshot kept between two bf16 recomputations: {sorted(kept)}"
    for states in between:
        assert all(st.bf16_sum is not None for st in states if not st.status.is_finished()), "trained in fp32"
    got = _curves(farm.store, run)
    ref = _reference(tmp_path, farms, desc)  # the default 30 s: this run is over first
    ref_events = list(farms[-1].store.replay(next(iter(farms[-1].store.runs()))))
    assert not [e for e in ref_events if isinstance(e, E.NetCheckpointed) and e.purpose == "snapshot"]
    for net_id in ref:
        assert _same(got[net_id], ref[net_id]), f"{net_id}: curve differs from a run that never paused"


def test_back_to_back_jobs_reuse_the_waiting_trainer(tmp_path: Path, farms: list[Farm]) -> None:
    """A Trainer that has handed in its result waits as the worker's next one: the next run's job
    starts in the same process (no Python, torch and session start), as its PID shows; its curves
    are those the fresh Trainer computed for the same nets."""
    farm = Farm(tmp_path / "farm", 1)
    farms.append(farm)
    worker = "local-1"
    pids: list[set[int]] = []
    runs = []
    for name in ("first", "second"):
        desc = _descriptor(tmp_path, name, hidden="[2, 3]", repeats=1, epochs=20000, exemplars=300,
                           checkpoint_every=20000, eval_every=50)
        run = farm.submit(desc)
        seen: set[int] = set()
        wait_for(lambda seen=seen: seen.update(_trainer_pids(farm, worker)) or seen, timeout=60,
                 what=f"a Trainer of run {name}")
        farm.wait(run)
        _assert_complete(farm.store, run, 2)
        pids.append(seen)
        runs.append(run)
    assert pids[0] == pids[1] and len(pids[0]) == 1, f"the second run's Trainer was a new process: {pids}"
    log = (farm.f.log_dir / "worker-1.log").read_text()
    assert "its Trainer waits for the next job" in log
    first, second = _curves(farm.store, runs[0]), _curves(farm.store, runs[1])
    for net_id in first:  # same nets, same seeds: a reused Trainer computes what a fresh one did
        assert _same(first[net_id], second[net_id]), net_id


def test_the_data_of_the_jobs_next_in_line_is_fetched_while_a_job_trains(tmp_path: Path, farms: list[Farm]) -> None:
    """A start names the data sets of the jobs behind it in the queue (Assign.prefetch): a worker
    with one slot fetches the second stage's data set into its cache while the first stage's jobs
    train, so the second stage's job starts with its data at hand. The first job's data set was
    not in the (fresh) cache: the log's word for it is the check's own control."""
    p = tmp_path / "two_data.yaml"
    p.write_text(textwrap.dedent("""\
        name: two_data
        concurrency: 100
        max_bundle: 1
        data:
          a: {generate: {scenario: edges, exemplars: 300, seed: 3}}
          b: {generate: {scenario: edges, exemplars: 300, seed: 4}}
        stages:
          first:
            kind: plain
            data: a
            hidden: [2, 3, 4]
            train: {max_epochs: 4000, learning_rate: 0.1, eval_every: 50}
          second:
            kind: plain
            data: b
            hidden: [2]
            train: {max_epochs: 200, learning_rate: 0.1}
        """))
    farm = Farm(tmp_path / "farm", 1)
    farms.append(farm)
    run = farm.submit(p)
    farm.wait(run)
    _assert_complete(farm.store, run, 4)
    log = (farm.f.log_dir / "worker-1.log").read_text()
    starts = {m.group(1): (m.group(2), m.group(3), m.start())
              for m in re.finditer(r"job (\S+) of run \S+ started: .*data set ([0-9a-f]{12}) (cached|to fetch)", log)}
    first = [v for k, v in starts.items() if ".a-" in k]
    (second,) = [v for k, v in starts.items() if ".b-" in k]
    assert len(first) == 3 and "to fetch" in [w for _, w, _ in first], starts  # a fresh cache: fetched at the start
    ahead = re.search(rf"data set {second[0]} fetched ahead", log)
    assert ahead is not None, log[-3000:]
    assert second[1] == "cached" and ahead.start() < second[2], starts


def test_a_worker_s_devices_are_slots_of_their_own_placed_by_speed(tmp_path: Path, farms: list[Farm]) -> None:
    """A worker offering its CPU and a second device (a fake one: it trains on the CPU under a
    declared speed far above the CPU's) runs a job on each at once; the faster device takes the
    first job placed, and the status says which job trains where."""
    farm = Farm(tmp_path / "farm", 1, worker_args=("--fake-device", "fast:1e12"))
    farms.append(farm)
    (row,) = farm.client.status().workers
    assert {d.device: d.slots for d in row.devices} == {"cpu": 1, "fast": 1} and row.devices[1].speed == 1e12
    run = farm.submit(_descriptor(tmp_path, "devices", hidden="[2, 8]", repeats=1, epochs=20000, eval_every=50,
                                  checkpoint_every=20000, max_bundle=1))

    def both() -> dict[str, str] | None:
        (w,) = farm.client.status(run).workers
        return dict(w.job_devices) if len(w.jobs) == 2 else None

    placed = wait_for(both, timeout=60, what="a job on each device")
    assert list(placed.values()) == ["fast"], placed  # the other job on the CPU (not listed: the default)
    farm.wait(run)
    _assert_complete(farm.store, run, 2)
    ref = _reference(tmp_path, farms, tmp_path / "devices.yaml")
    got = _curves(farm.store, run)
    for net_id in ref:  # a device is where a job trains, not what it computes
        assert _same(got[net_id], ref[net_id]), net_id


def test_a_trainer_sent_sigterm_hands_its_work_back(tmp_path: Path, farms: list[Farm]) -> None:
    """SIGTERM (a machine shutting down, a scheduler's polite kill) makes a Trainer checkpoint and
    release at the next epoch: the job continues from that exact state, nothing is counted as lost."""
    desc = _descriptor(tmp_path, "term", hidden="[2, 3]", repeats=1, epochs=24000, exemplars=600,
                       checkpoint_every=24000, eval_every=50, max_bundle=2)  # no snapshot: only the release
    farm = Farm(tmp_path / "farm", 1)
    farms.append(farm)
    run = farm.submit(desc)
    worker, net_id = _running_net(farm, run, 1500, 12000)
    (trainer,) = _trainer_pids(farm, worker)
    os.kill(trainer, signal.SIGTERM)
    farm.wait(run)
    _assert_complete(farm.store, run, 2)
    events = list(farm.store.replay(run))
    pauses = [e for e in events if isinstance(e, E.NetCheckpointed) and e.purpose == "pause" and net_id in e.net_ids]
    assert pauses, "the Trainer did not hand back a checkpoint"
    assert not [e for e in events if isinstance(e, E.NetFailed)], "a polite stop was counted as a failure"
    resumed = [e for e in events if isinstance(e, E.NetStarted) and net_id in e.net_ids and e.checkpoint]
    assert resumed and resumed[-1].checkpoint == pauses[0].file


def test_owner_returns_and_the_work_moves(tmp_path: Path, farms: list[Farm]) -> None:
    desc = _descriptor(tmp_path, "owner", hidden="[2, 3]", repeats=2, epochs=40000, exemplars=600,
                       checkpoint_every=2000, eval_every=50, max_bundle=4)
    farm = Farm(tmp_path / "farm", 2)
    farms.append(farm)
    run = farm.submit(desc)
    owner_machine = _running_job(farm, run, 300)
    cache = farm.f.runs / "worker-cache" / owner_machine
    out = subprocess.run([sys.executable, "-m", "angel.cli", "worker", "pause", "--id", owner_machine,
                          "--cache-dir", str(cache)], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    farm.wait(run)
    _assert_complete(farm.store, run, 4)
    moved = [e for e in farm.store.replay(run) if isinstance(e, E.NetMoved)]
    assert moved and all(e.from_worker == owner_machine for e in moved)
    assert all(e.to_worker != owner_machine for e in moved)
    nets = farm.nets(run)
    assert any(n.moves > 0 for n in nets.values())  # type: ignore[attr-defined]
    st = farm.client.status()
    paused = [w for w in st.workers if w.worker_id == owner_machine]
    assert paused and not paused[0].available


def test_a_faster_worker_joining_takes_over(tmp_path: Path, farms: list[Farm]) -> None:
    # long enough (~20 s on an idle 2-core machine) that the fast worker is up before it ends
    desc = _descriptor(tmp_path, "faster", hidden="[3]", repeats=4, epochs=60000, exemplars=600,
                       checkpoint_every=2000, eval_every=100, max_bundle=4)
    farm = Farm(tmp_path / "farm", 1, speeds=[2e4])  # a slow machine (declared speed, w.a./s)
    farms.append(farm)
    run = farm.submit(desc)
    _running_job(farm, run, 200)
    fast = farm.f._spawn("worker-fast", "worker", "--connect", farm.f.endpoint, "--id", "fast", "--speed", "5e6", "--threads", "1",
                         "--cache-dir", str(farm.f.runs / "worker-cache" / "fast"))
    assert fast.poll() is None
    farm.wait(run)
    _assert_complete(farm.store, run, 4)
    moved = [e for e in farm.store.replay(run) if isinstance(e, E.NetMoved)]
    assert moved and moved[0].to_worker == "fast", moved
    assert "faster" in moved[0].reason


def test_the_coordinator_killed_and_restarted_finishes_the_run(tmp_path: Path, farms: list[Farm]) -> None:
    desc = _descriptor(tmp_path, "restart", hidden="[2, 3, 4, 6]", repeats=3, epochs=3000, exemplars=600,
                       checkpoint_every=250, eval_every=20, max_bundle=2)
    farm = Farm(tmp_path / "farm", 2)
    farms.append(farm)
    run = farm.submit(desc)
    # two results on disk (not merely in the Monitor's table, which shows a result before the
    # store has written it: a coordinator killed in between loses it from the log, and its Trainer,
    # never told it was stored, uploads it again to the next one)
    wait_for(lambda: len(_readable_finished(farm.store, run)) >= 2, timeout=120, what="two results on disk")
    coord = farm.f.procs["coordinator"]
    os.kill(coord.pid, signal.SIGKILL)
    coord.wait(10)
    before = set(_finished_once(farm.store, run))
    assert before
    farm.f._spawn("coordinator", "up", "--listen", farm.f.endpoint, "--runs", str(farm.f.runs))
    farm.client.wait_for_coordinator(60)
    farm.wait(run)
    _assert_complete(farm.store, run, 12)
    started_after: list[str] = []
    finished: set[str] = set()
    for ev in farm.store.replay(run):
        if isinstance(ev, E.NetFinished):
            finished.update(r.net_id for r in ev.results)
        if isinstance(ev, E.NetStarted):
            started_after += [n for n in ev.net_ids if n in finished]
    assert not started_after, f"finished nets were run again: {started_after}"


def test_a_trainer_whose_uploads_go_unanswered_opens_a_fresh_session_and_delivers(tmp_path: Path,
                                                                                  farms: list[Farm]) -> None:
    """While no coordinator answers, a Trainer's uploads get no reply; after a few in a row it
    opens a fresh bus session (its token handed over, never gone) and delivers once one answers."""
    # long enough that a running net is seen before its first snapshot (epoch 2000) however fast the
    # machine: that snapshot is the upload that goes unanswered
    desc = _descriptor(tmp_path, "reopen", hidden="[2, 3]", repeats=1, epochs=10000, exemplars=600,
                       checkpoint_every=2000, eval_every=20, max_bundle=2)
    farm = Farm(tmp_path / "farm", 1)
    farms.append(farm)
    run = farm.submit(desc)
    _running_net(farm, run, 20, 1500)
    coord = farm.f.procs["coordinator"]
    os.kill(coord.pid, signal.SIGKILL)
    coord.wait(10)
    log = farm.f.log_dir / "worker-1.log"
    wait_for(lambda: "opened a fresh bus session" in log.read_text(errors="replace"), timeout=60,
             what="the Trainer's fresh session")
    farm.f._spawn("coordinator", "up", "--listen", farm.f.endpoint, "--runs", str(farm.f.runs))
    farm.client.wait_for_coordinator(60)
    farm.wait(run)
    _assert_complete(farm.store, run, 2)
    text = log.read_text(errors="replace")
    assert "unanswered" in text and "not stored yet" in text, text[-2000:]
    assert not [e for e in farm.store.replay(run) if isinstance(e, (E.NetRestarted, E.NetMoved))], \
        "the Trainer's work was restarted or moved: its token must have vanished"


def test_two_runs_of_one_descriptor_both_finish(tmp_path: Path, farms: list[Farm]) -> None:
    """The same descriptor submitted twice makes the same bundle ids: jobs are keyed by run, so the
    two runs neither collide nor wait for each other, and their curves are the same."""
    desc = _descriptor(tmp_path, "twice", hidden="[2, 3]", repeats=2, epochs=300, max_bundle=2)
    farm = Farm(tmp_path / "farm", 2)
    farms.append(farm)
    r1, r2 = farm.submit(desc), farm.submit(desc)
    farm.wait(r1)
    farm.wait(r2)
    _assert_complete(farm.store, r1, 4)
    _assert_complete(farm.store, r2, 4)
    c1, c2 = _curves(farm.store, r1), _curves(farm.store, r2)
    assert c1.keys() == c2.keys() and all(_same(c1[n], c2[n]) for n in c1)


def _cli(farm: Farm, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "angel.cli", *args, "--connect", farm.f.endpoint], cwd=REPO,
                          capture_output=True, text=True, timeout=60)


def test_angel_kill_and_restart_a_net(tmp_path: Path, farms: list[Farm]) -> None:
    """``angel kill`` stops a running net and one still queued; ``angel restart`` continues the
    running one from its checkpoint and starts the queued one; the run then finishes with both."""
    desc = _descriptor(tmp_path, "steer", hidden="[2, 3]", repeats=1, epochs=24000, exemplars=600,
                       checkpoint_every=1000, eval_every=50, max_bundle=1)
    farm = Farm(tmp_path / "farm", 1)  # one slot: one net runs, the other waits
    farms.append(farm)
    run = farm.submit(desc)
    _, running = _running_net(farm, run, 1500, 12000)
    (queued,) = [n.net_id for n in farm.client.status(run).nets if n.net_id != running]
    reply = farm.client.kill(queued, run)  # at once, while it surely still waits
    assert reply.ok and "killed before it started" in reply.message, reply
    out = _cli(farm, "kill", running, "--run", run)
    assert out.returncode == 0 and "stopping" in out.stdout, out.stdout + out.stderr
    wait_for(lambda: farm.nets(run)[running].state == "killed", timeout=60,  # type: ignore[attr-defined]
             what=f"{running} killed")
    killed_at = farm.nets(run)[running].epoch  # type: ignore[attr-defined]
    assert killed_at < 24000
    for net in (running, queued):
        out = _cli(farm, "restart", net, "--run", run)
        assert out.returncode == 0 and "queued again" in out.stdout, out.stdout + out.stderr
    farm.wait(run)
    nets = farm.nets(run)
    assert all(n.state == "finished" and n.epoch == 24000 for n in nets.values()), nets  # type: ignore[attr-defined]
    restarts = [e for e in farm.store.replay(run) if isinstance(e, E.NetRestarted) and e.by == "user"]
    by_net = {e.net_ids[0]: e for e in restarts}
    assert by_net[running].checkpoint, "the killed net restarted from scratch although it had a checkpoint"
    assert by_net[queued].checkpoint is None


def test_a_malformed_descriptor_is_refused_and_the_coordinator_keeps_serving(tmp_path: Path, farms: list[Farm]) -> None:
    farm = Farm(tmp_path / "farm", 1)
    farms.append(farm)
    bad = tmp_path / "bad.yaml"
    bad.write_text("data:\n  edges:\n    generate: {scenario: edges}\nstages:\n  s:\n    kind: plain\n    data: edges\n"
                   "    hidden: {from: 5, to: 3}\n")
    out = subprocess.run([sys.executable, "-m", "angel.cli", "submit", str(bad), "--connect", farm.f.endpoint],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "bad.yaml:8" in out.stderr and "hidden" in out.stderr and "Traceback" not in out.stderr
    # the coordinator itself refuses it too (bypassing the CLI's own check), and keeps serving
    reply = farm.client.submit(bad)
    assert not reply.ok and any("hidden" in e for e in reply.errors)
    good = _descriptor(tmp_path, "good", hidden="[2]", repeats=1, epochs=50)
    run = farm.submit(good)
    farm.wait(run)
    _assert_complete(farm.store, run, 1)


def _trainer_processes(farm: Farm, wid: str) -> list[int]:
    """PIDs of every Trainer process of ``farm``'s worker ``wid`` (running a job or waiting for one)."""
    return farm.f.trainer_pids(wid)


def test_a_busy_worker_starts_no_trainer_beside_its_job(tmp_path: Path, farms: list[Farm]) -> None:
    """A Trainer costs a core-second to start: while the only slot trains, no other starts, even
    with more work queued (``Assign.queued``), because the Trainer training now comes back as the
    waiting one and takes the next job itself."""
    farm = Farm(tmp_path / "farm", 1)
    farms.append(farm)
    wid = farm.client.status().workers[0].worker_id
    two = farm.submit(_descriptor(tmp_path, "two", hidden="[2, 3]", repeats=1, epochs=200000, eval_every=50,
                                  checkpoint_every=200000, max_bundle=1))

    def running() -> list[object]:
        return [n for n in farm.client.status(two).nets if n.state == "running" and n.epoch >= 200]

    first_net = wait_for(lambda: (running() or [None])[0], timeout=120, what="a job under way")
    (first,) = _trainer_processes(farm, wid)
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline:  # the other bundle waits in the queue: still no spare
        assert _trainer_processes(farm, wid) == [first]
        time.sleep(0.2)
    assert farm.client.kill(first_net.net_id, run_id=two).ok  # type: ignore[attr-defined]
    second_net = wait_for(lambda: next((n for n in running() if n.net_id != first_net.net_id), None),  # type: ignore[attr-defined]
                          timeout=60, what="the second job under way")
    assert _trainer_processes(farm, wid) == [first], "the second job did not go to the Trainer that came back"
    assert farm.client.kill(second_net.net_id, run_id=two).ok
    farm.wait(two)


def test_pruned_nets_leave_a_running_bundle_which_trains_on(tmp_path: Path, farms: list[Farm]) -> None:
    """An asha pruner on one bundle of 12 nets: at epoch 100 the worst 8 are pruned, at 300 three of
    the other 4; each leaves the bundle at once with its curve and best weights, the last one trains
    on to max_epochs in the same bundle, and its curve is the one it has without a pruner."""
    text = textwrap.dedent("""\
        name: pruned
        concurrency: 100
        data:
          edges:
            generate: {scenario: edges, exemplars: 600, seed: 3}
        stages:
          edges:
            kind: plain
            data: edges
            hidden: [1, 2, 3, 4, 6, 8]
            repeats: 2
            winners: {by: best}
            pruner: {kind: asha, min_epochs: 100, eta: 3}
            train: {max_epochs: 3000, learning_rate: 0.1, eval_every: 10}
        """)
    desc = tmp_path / "pruned.yaml"
    desc.write_text(text)
    farm = Farm(tmp_path / "farm", 1)
    farms.append(farm)
    run = farm.submit(desc)
    farm.wait(run)
    _assert_complete(farm.store, run, 12)
    state = farm.store.state(run)
    outcomes = Counter(r.outcome for r in state.nets.values())
    assert outcomes == {"pruned": 11, "finished": 1}, outcomes
    events = list(farm.store.replay(run))
    bundles = {b for e in events if isinstance(e, E.NetStarted) for b in [e.bundle_id]}
    assert len(bundles) == 1, f"the nets did not train as one bundle: {bundles}"
    stops = [e for e in events if isinstance(e, E.NetStopped) and e.reason == "pruned"]
    at = {n: (ep, e.detail) for e in stops for n, ep in zip(e.net_ids, e.epochs)}
    assert len(at) == 11 and all("asha at epoch" in d for _, d in at.values())
    first = [n for n, (_, d) in at.items() if "epoch 100:" in d]
    assert len(first) == 8, at
    judged = [e for e in events if isinstance(e, E.NetJudged)]
    assert [sorted(set(e.epochs)) for e in judged][:2] == [[100], [300]]
    curves = _curves(farm.store, run)
    for n, (ep, _) in at.items():  # each keeps its curve (to its last evaluation) and best weights
        assert len(curves[n][0]) == ep + 1 and 100 <= ep < 3000
        assert any(c.purpose == "best" for c in state.nets[n].checkpoints)
    (winner,) = [n for n, r in state.nets.items() if r.outcome == "finished"]
    assert state.nets[winner].epoch == 3000
    spent = sum(r.weight_adjustments for r in state.nets.values())
    grid = sum(r.spec.connections * 3000 for r in state.nets.values() if r.spec is not None)
    assert spent < 0.5 * grid, (spent, grid)
    from angel.report.data import build_report
    from angel.report.data._run import read_run

    report = build_report(read_run(farm.store, run))
    (row,) = report.stages
    assert row.pruner == "asha" and {p.net_id for p in row.pruned} == set(at)
    # every point (6 sizes, each of 2 repeats) is in the architecture table: the 5 whose repeats were
    # all pruned (infinitely bad) unranked, the survivor's beside them
    points = report.best[0].points
    assert len(points) == 6 and sum(p.failed == p.nets == 2 and p.min_best_test_error is None for p in points) == 5
    assert row.weight_adjustments_spent == report.weight_adjustments_spent == spent
    assert row.weight_adjustments_full == grid
    assert all("asha at epoch" in p.detail for p in row.pruned)
    assert [(r.epoch, r.judged, r.pruned) for r in row.rungs][:2] == [(100, 12, 8), (300, 4, 3)]
    assert sorted(p.judged_at for p in row.pruned if p.judged_at is not None) == [100] * 8 + [300] * 3
    # the reference run judges with the same pruner in shadow: it prunes nothing (so its curves are
    # an unpruned run's), and its report names the nets the pruner ended here, at the same epochs
    desc.write_text(text.replace("pruner: {kind: asha, min_epochs: 100, eta: 3}",
                                 "pruner: {kind: asha, min_epochs: 100, eta: 3, shadow: true}"))
    ref_farm = Farm(tmp_path / "ref", 1)
    farms.append(ref_farm)
    ref_run = ref_farm.submit(desc)
    ref_farm.wait(ref_run)
    ref = _curves(ref_farm.store, ref_run)
    assert Counter(r.outcome for r in ref_farm.store.state(ref_run).nets.values()) == {"finished": 12}
    shadow = build_report(read_run(ref_farm.store, ref_run))
    (srow,) = shadow.stages
    assert srow.shadow and not srow.pruned
    assert {p.net_id: p.judged_at for p in srow.would_prune} == {n: (100 if "epoch 100:" in d else 300)
                                                                 for n, (_, d) in at.items()}
    assert srow.would_save == sum(state.nets[n].spec.connections * (3000 - p.judged_at)  # type: ignore[union-attr, operator]
                                  for p in srow.would_prune for n in [p.net_id])
    (chosen,) = [b.chosen.net_id for b in shadow.best if b.chosen is not None]
    assert srow.pruned_winner == (chosen if chosen in at else None)
    for n, (ep, _) in at.items():  # the pruned ones are the unpruned run's, bit for bit, to where they stopped
        assert _same((curves[n][0], curves[n][1]), (ref[n][0][:ep + 1], ref[n][1][:ep + 1])), n
    # the survivor trains on in a bundle of one: other GEMM shapes, other rounding (measured: at
    # most 2.2e-6 relative over 3,000 epochs), the same curve within float32 tolerance
    got, want = curves[winner], ref[winner]
    pairs = [(x, y) for x, y in zip(got[0] + got[1], want[0] + want[1]) if not (math.isnan(x) and math.isnan(y))]
    assert len(got[0]) == len(want[0]) == 3001 and pairs
    worst = max(abs(x - y) / abs(y) for x, y in pairs)
    assert worst < 1e-4, f"the survivor's curve moved {worst:.2g} (relative) when its bundle shrank"


def test_the_wider_genes_train_on_a_real_worker(tmp_path: Path, farms: list[Farm]) -> None:
    """Resolution and receptive fields reach the Trainer: each net trains on its own data at its
    resolution, a net with receptive fields keeps every weight outside them at 0, and each costs
    the weights it has (connections x epochs, as its record and the report count them)."""
    from angel.report.data import build_report
    from angel.report.data._run import read_run
    from mammoth_core.state import field_mask

    desc = tmp_path / "genes.yaml"
    desc.write_text(textwrap.dedent("""\
        name: genes
        data:
          edges: {generate: {scenario: edges, exemplars: 300, seed: 1}}
        stages:
          edges:
            kind: plain
            data: edges
            hidden: [2, 3]
            resolution: [1, 2]
            connectivity: [full, rows]
            train: {max_epochs: 60, learning_rate: 0.1, checkpoint_every: 60}
        """))
    farm = Farm(tmp_path / "farm", 1)
    farms.append(farm)
    run = farm.submit(desc)
    farm.wait(run)
    _assert_complete(farm.store, run, 8)
    state = farm.store.state(run)
    assert sorted(state.nets) == sorted(f"edges/res{r}/{c}/{i}-{h}-1/lr0.1/r0" for r, i in ((1, 49), (2, 16))
                                        for c in ("full", "rows") for h in (2, 3))
    for net_id, rec in state.nets.items():
        assert rec.spec is not None and rec.weight_adjustments == rec.spec.connections * 60, net_id
        (best,) = [c.file for c in rec.checkpoints if c.purpose == "best"][-1:]
        (s,) = [x for x in farm.store.load_checkpoint(run, best) if x.net_id == net_id]
        mask = field_mask(s.spec)
        assert (mask is not None) == ("/rows/" in net_id), net_id
        if mask is not None:
            assert s.spec.connections < s.spec.layers[0] * s.spec.layers[1] + s.spec.layers[1]
            assert bool((s.weights[0][mask == 0] == 0).all()) and bool((s.best_weights[0][mask == 0] == 0).all())
    report = build_report(read_run(farm.store, run))
    (row,) = report.stages
    assert row.weight_adjustments_spent == sum(r.weight_adjustments for r in state.nets.values())
    assert {(p.resolution, p.connectivity) for p in report.best[0].points} == {(1, "full"), (1, "rows"), (2, "full"),
                                                                               (2, "rows")}
