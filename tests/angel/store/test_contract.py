"""The RunStore contract, run over every backend (``BACKENDS`` in conftest).

A new backend passes when ``TestRunStore`` passes with it added to the fixture's params.
"""

from __future__ import annotations

import hashlib
import threading

import numpy as np
import pytest

from angel.events import (
    ChosenNet,
    Fitness,
    NetCheckpointed,
    NetFinished,
    NetQueued,
    NetRestarted,
    NetsChosen,
    NetSpec,
    NetStarted,
    RunCreated,
    RunFinished,
    RunResumed,
)
from angel.exceptions import StoreError
from angel.store import NetPhase, RunState, RunStatus, RunStore

from .conftest import drive, tiny_states

DESCRIPTOR = "# sweep\r\nhidden: [1, 2, 3]   # thesis Fig. 4\n\tseeds: 3\nname: \"ångström ✓\"\n"  # no final newline below
DESCRIPTOR += "end: true"


def _present(store: RunStore, file: str) -> bool:
    """Whether checkpoint ``file`` of run r1 is still on disk."""
    try:
        store.checkpoint_bytes("r1", file)
        return True
    except StoreError:
        return False


class RunStoreContract:
    def test_create_keeps_the_descriptor_exactly(self, store: RunStore) -> None:
        with store.create("r1", DESCRIPTOR) as run:
            assert run.run_id == "r1" and run.segment == 1
        assert store.descriptor("r1") == DESCRIPTOR
        first = next(store.replay("r1"))
        assert isinstance(first, RunCreated)
        assert first.descriptor_sha256 == hashlib.sha256(DESCRIPTOR.encode()).hexdigest()
        assert store.runs() == ["r1"]

    def test_create_twice_and_open_missing_are_errors(self, store: RunStore) -> None:
        store.create("r1", "x").close()
        with pytest.raises(StoreError, match="exists"):
            store.create("r1", "y")
        with pytest.raises(StoreError, match="no such run"):
            store.open("nope")
        with pytest.raises(StoreError, match="run id"):
            store.create("../escape", "x")

    def test_replay_equals_live_state(self, store: RunStore) -> None:
        with store.create("r1", DESCRIPTOR) as run:
            script = drive(run)
            live = run.state()
        replayed = store.state("r1")
        assert replayed == live
        assert replayed == RunState.fold(store.replay("r1"))
        assert set(replayed.finished()) == script.finished
        assert set(replayed.running()) == script.running
        assert set(replayed.pending()) == script.pending
        assert replayed.anomalies == []
        assert replayed.status is RunStatus.ACTIVE

    def test_state_details(self, store: RunStore) -> None:
        with store.create("r1", DESCRIPTOR) as run:
            drive(run)
            run.log(RunFinished(run_id="r1", reason="done"))
        s = store.state("r1")
        assert s.status is RunStatus.FINISHED
        n0 = s.nets["n0"]  # bundle 0: finished, best checkpoint recorded
        assert n0.phase is NetPhase.FINISHED and n0.outcome == "finished" and n0.machine == "w0"
        assert n0.best_epoch == 4 and n0.best_test_error == 0.1
        assert [c.purpose for c in n0.checkpoints] == ["snapshot", "best"]
        assert s.nets["n4"].phase is NetPhase.STOPPED and s.nets["n4"].stop_reason == "patience"
        assert s.nets["n5"].phase is NetPhase.DIVERGED and s.nets["n5"].diverged_epoch == 6
        n8 = s.nets["n8"]  # bundle 2: failed, restarted, moved
        assert n8.phase is NetPhase.RUNNING and n8.machine == "w-fast" and n8.restarts == 1
        assert n8.failure is None and n8.resume_point() is not None
        assert s.nets["n12"].phase is NetPhase.QUEUED and s.nets["n12"].spec == NetSpec(layers=[3, 1, 2])

    def test_anomalies_never_rerun_a_finished_net(self, store: RunStore) -> None:
        with store.create("r1", "x") as run:
            run.log(NetsChosen(run_id="r1", nets=[ChosenNet(net_id="a", spec=NetSpec(layers=[2, 1]), seed=0)]))
            run.log(NetFinished(run_id="r1", results=[{"net_id": "a", "outcome": "finished", "epochs": 3}]))  # type: ignore[list-item]
            run.log(NetStarted(run_id="r1", net_ids=["a"], bundle_id="b", worker_id="w", from_epoch=[0]))
            run.log(NetQueued(run_id="r1", net_ids=["ghost"]))
            live = run.state()
        assert live.nets["a"].phase is NetPhase.FINISHED
        assert len(live.anomalies) == 2 and "net_started while finished" in live.anomalies[0]
        assert store.state("r1") == live

    def test_state_is_a_copy(self, store: RunStore) -> None:
        with store.create("r1", "x") as run:
            drive(run, nets=8, bundle=4)
            s = run.state()
            s.nets["n0"].phase = NetPhase.FAILED
            s.nets["n0"].checkpoints.clear()
            assert run.state().nets["n0"].phase is NetPhase.FINISHED and run.state().nets["n0"].checkpoints

    def test_many_threads_log_in_one_order(self, store: RunStore) -> None:
        with store.create("r1", "x") as run:
            def worker(t: int) -> None:
                ids = [f"t{t}n{i}" for i in range(5)]
                run.log(NetsChosen(run_id="r1", nets=[ChosenNet(net_id=n, spec=NetSpec(layers=[2, 1]), seed=i) for i, n in enumerate(ids)]))
                run.log(NetStarted(run_id="r1", net_ids=ids, bundle_id=f"b{t}", worker_id=f"w{t}", from_epoch=[0] * 5))
                for ep in range(1, 101):
                    run.log(Fitness(run_id="r1", net_ids=ids, bundle_id=f"b{t}", epochs=[ep] * 5, train_error=[1.0 / ep] * 5,
                                    test_error=[t + 1.0 / ep] * 5, weight_adjustments=[2 * ep] * 5))
            threads = [threading.Thread(target=worker, args=(t,)) for t in range(4)]
            for th in threads:
                th.start()
            for th in threads:
                th.join()
            live = run.state()
        events = list(store.replay("r1"))
        assert len(events) == 1 + 4 * 102
        assert store.state("r1") == live
        for t in range(4):  # each thread's events in its own order
            eps = [e.epochs[0] for e in events if isinstance(e, Fitness) and e.bundle_id == f"b{t}"]
            assert eps == list(range(1, 101))
        table = store.fitness("r1")
        assert len(table) == 20 and table.rows == 20 * 100
        c = table.curve("t3n2")
        assert list(c.epochs) == list(range(1, 101)) and c.test_error[0] == 4.0 and c.weight_adjustments[-1] == 200

    def test_fitness_table_equals_the_fitness_events(self, store: RunStore) -> None:
        with store.create("r1", "x") as run:
            drive(run, nets=24, bundle=6, epochs=10)
        rows: dict[tuple[str, int], tuple[float, float, int]] = {}
        for e in store.replay("r1"):
            if isinstance(e, Fitness):
                for n, ep, tr, te, wa in zip(e.net_ids, e.epochs, e.train_error, e.test_error, e.weight_adjustments):
                    rows[(n, ep)] = (np.nan if tr is None else tr, np.nan if te is None else te, wa)
        table = store.fitness("r1")
        assert table.rows == len(rows)
        for n in table.net_ids:
            c = table.curve(n)
            for ep, tr, te, wa in zip(c.epochs, c.train_error, c.test_error, c.weight_adjustments):
                want = rows[(n, int(ep))]
                np.testing.assert_equal((tr, te, wa), want)
        assert table.matrix("train_error").shape == (len(table), 11)

    def test_nets_file_lists_every_chosen_net(self, store: RunStore) -> None:
        with store.create("r1", "x") as run:
            drive(run, nets=10, bundle=5)
        chosen = [c for e in store.replay("r1") if isinstance(e, NetsChosen) for c in e.nets]
        assert store.nets("r1") == chosen and len(chosen) == 10
        assert store.nets("r1")[3].hyperparameters["learning_rate"] == 0.002

    def test_checkpoint_references_resolve(self, store: RunStore) -> None:
        with store.create("r1", "x") as run:
            script = drive(run)
        refs = [e for e in store.replay("r1") if isinstance(e, NetCheckpointed)]
        assert [r.file for r in refs] == script.checkpoints and refs
        for r in refs:
            blob = store.checkpoint_bytes("r1", r.file)
            assert hashlib.sha256(blob).hexdigest() == r.sha256 and len(blob) == r.size
            states = store.load_checkpoint("r1", r.file)
            assert [s.net_id for s in states] == r.net_ids and [s.epoch for s in states] == r.epochs
        for n in store.state("r1").nets.values():
            for c in n.checkpoints:
                store.checkpoint_bytes("r1", c.file)
        with pytest.raises(StoreError):
            store.checkpoint_bytes("r1", "../descriptor.yaml")

    def test_superseded_snapshots_are_pruned_and_resume_points_kept(self, store: RunStore) -> None:
        """A bundle's snapshots beyond the newest three go once newer ones are durable; best and
        pause checkpoints stay, and so does any file that is still some net's resume point."""
        with store.create("r1", "x") as run:
            run.log(NetsChosen(run_id="r1", chooser="grid", nets=[
                ChosenNet(net_id=n, spec=NetSpec(layers=[3, 1, 2]), seed=0, stage=0) for n in ("a", "b")]))
            files = [run.save_checkpoint(tiny_states(["a", "b"], ep), bundle_id="b0").file for ep in (1, 2)]
            files.append(run.save_checkpoint(tiny_states(["a", "b"], 3), bundle_id="b0", purpose="pause").file)
            only_b = run.save_checkpoint(tiny_states(["b"], 4), bundle_id="b0").file  # "a" left the bundle
            files += [run.save_checkpoint(tiny_states(["b"], ep), bundle_id="b0").file for ep in (5, 6, 7)]
            best = run.save_checkpoint(tiny_states(["b"], 7), bundle_id="b0", purpose="best").file
            run.flush()

        exists = {f: _present(store, f) for f in [*files, only_b, best]}
        assert not exists[files[0]] and not exists[files[1]], "superseded snapshots of a and b kept"
        assert exists[files[2]] and exists[best], "pause and best checkpoints are never pruned"
        assert not exists[only_b]  # b has later snapshots and a never was in it
        assert all(exists[f] for f in files[3:]), "the newest three snapshots are kept"
        for n in store.state("r1").nets.values():  # every net can still resume
            point = n.resume_point()
            assert point is not None and _present(store, point.file)

    def test_snapshots_from_before_a_reopen_are_pruned_after_it(self, store: RunStore) -> None:
        """A coordinator restart reopens the run: the snapshots its last segment wrote still count
        towards the newest three, so a run restarted many times does not keep them all."""
        with store.create("r1", "x") as run:
            run.log(NetsChosen(run_id="r1", chooser="grid", nets=[
                ChosenNet(net_id="a", spec=NetSpec(layers=[3, 1, 2]), seed=0, stage=0)]))
            before = [run.save_checkpoint(tiny_states(["a"], ep), bundle_id="b0").file for ep in (1, 2, 3)]
        with store.open("r1") as run:
            after = [run.save_checkpoint(tiny_states(["a"], ep), bundle_id="b0").file for ep in (4, 5)]
            run.flush()

        assert [_present(store, f) for f in before + after] == [False, False, True, True, True]
        point = store.state("r1").nets["a"].resume_point()
        assert point is not None and point.file == after[-1]

    def test_bad_checkpoints_are_refused(self, store: RunStore) -> None:
        with store.create("r1", "x") as run:
            with pytest.raises(StoreError, match="does not load"):
                run.put_checkpoint(b"not safetensors", bundle_id="b0")
            with pytest.raises(StoreError, match="bundle id"):
                run.save_checkpoint(tiny_states(["a"], 1), bundle_id="no/slash")
            with pytest.raises(StoreError, match="purpose"):
                run.save_checkpoint(tiny_states(["a"], 1), bundle_id="b0", purpose="whenever")
        assert not [e for e in store.replay("r1") if isinstance(e, NetCheckpointed)]

    def test_reopen_appends_a_segment_and_state_continues(self, store: RunStore) -> None:
        with store.create("r1", DESCRIPTOR) as run:
            script = drive(run)
            before = run.state()
        with store.open("r1") as run:
            assert run.segment == 2
            recovered = run.state()
            assert set(recovered.finished()) == script.finished
            assert set(recovered.running()) == script.running  # re-queue these from their checkpoint
            for n in recovered.running():
                point = recovered.nets[n].resume_point()
                assert point is not None
                store.checkpoint_bytes("r1", point.file)
            assert {n: r for n, r in recovered.nets.items()} == before.nets
            again = sorted(recovered.running())
            run.log(NetRestarted(run_id="r1", net_ids=again, reason="coordinator restarted",
                                 checkpoint=recovered.nets[again[0]].resume_point().file))  # type: ignore[union-attr]
            drive(run, nets=4, bundle=2, prefix="m")
            live = run.state()
        assert store.state("r1") == live
        kinds = [e.kind for e in store.replay("r1")]
        assert kinds.count("run_created") == 1 and kinds.count("run_resumed") == 1
        assert live.segments == 2 and not live.anomalies
        assert all(live.nets[n].phase is NetPhase.QUEUED for n in again)
        with store.open("r1") as run:
            assert run.segment == 3
        assert store.descriptor("r1") == DESCRIPTOR

    def test_one_writer_at_a_time(self, store: RunStore) -> None:
        run = store.create("r1", "x")
        with pytest.raises(StoreError, match="held by another writer") as info:
            store.open("r1")
        assert info.value.holder_pid is not None
        run.close()
        store.open("r1").close()

    def test_closed_handles_and_foreign_events_are_refused(self, store: RunStore) -> None:
        run = store.create("r1", "x")
        with pytest.raises(StoreError, match="not 'r1'"):
            run.log(NetQueued(run_id="r2", net_ids=["a"]))
        run.close()
        run.close()  # idempotent
        with pytest.raises(StoreError, match="closed"):
            run.log(NetQueued(run_id="r1", net_ids=["a"]))
        with pytest.raises(StoreError, match="closed"):
            run.flush()

    def test_when_durable_calls_back_without_waiting_once_the_events_are_on_disk(self, store: RunStore) -> None:
        run = store.create("r1", "x")
        said: list[str | None] = []
        done = threading.Event()
        for i in range(50):
            run.log(NetQueued(run_id="r1", net_ids=[f"n{i}"]))

        def durable(why: str | None) -> None:
            said.append(why)
            done.set()

        run.when_durable(durable)
        assert done.wait(10) and said == [None]
        run.close()
        said.clear()
        run.when_durable(said.append)  # a closed handle says so at once
        assert len(said) == 1 and said[0] is not None and "closed" in said[0]
        queued = [n for ev in store.replay("r1") if isinstance(ev, NetQueued) for n in ev.net_ids]
        assert queued == [f"n{i}" for i in range(50)]

    def test_resumed_events_name_the_segment(self, store: RunStore) -> None:
        store.create("r1", "x").close()
        store.open("r1").close()
        resumed = [e for e in store.replay("r1") if isinstance(e, RunResumed)]
        assert [e.segment for e in resumed] == [2]


class TestRunStore(RunStoreContract):
    """Collected by pytest: the contract over the ``store`` fixture's backends."""
