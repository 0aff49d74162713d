"""The NetMaker makes the data: a MAMMOTH run farmed end to end (FeNNs, then a Task Net on their
harvested hidden activations), with a fitness routine besides sse that the NetMaker computes and
ranks the FeNNs by, and with the NetMaker SIGKILLed while the FeNNs train; the same run again
without the fault chooses the same nets and trains the same curves; and a third run reuses the
first run's FeNN (its final state fetched from the Monitor's store)."""

from __future__ import annotations

import os
import signal
import textwrap
from pathlib import Path

from angel import events as E
from angel.local import local_farm
from angel.store import FileRunStore
from tests.system.conftest import wait_for

FIRST = """\
name: mammoth
data:
  dirt: {generate: {scenario: fenn_dirt, exemplars: 60, seed: 1}}
  site: {generate: {scenario: conflicting_site2, exemplars: 60, seed: 0}}
stages:
  range_fenn:
    kind: fenn
    data: dirt
    inputs: [range]
    hidden: [2, 3]
    train: {max_epochs: 4000, learning_rate: 0.01, checkpoint_every: 500}
    fitness: [sse, steering_deviation]
    winners: {by: best, count: 1, fitness: steering_deviation}
  task:
    kind: tasknet
    data: site
    fenns: [range_fenn]
    hidden: [2]
    train: {max_epochs: 150, learning_rate: 0.01}
"""


def _chosen(store: FileRunStore, run_id: str) -> dict[str, list[str]]:
    return {n.net_id: list(n.parents) for ev in store.replay(run_id) if isinstance(ev, E.NetsChosen) for n in ev.nets}


def _curves(store: FileRunStore, run_id: str) -> dict[str, list[str]]:
    table = store.fitness(run_id)
    return {n.net_id: [repr(float(x)) for x in (*table.curve(n.net_id).train_error, *table.curve(n.net_id).test_error)]
            for n in store.nets(run_id)}


def test_a_mammoth_run_and_a_run_reusing_its_fenn_farm_through_the_netmaker(tmp_path: Path) -> None:
    first = tmp_path / "mammoth.yaml"
    first.write_text(FIRST)
    with local_farm(tmp_path / "farm", 1, threads=1) as farm:
        client = farm.client()
        try:
            farm.wait_for_workers(client)
            run = client.submit(first)
            assert run.ok and run.run_id is not None, run
            wait_for(lambda: any(n.state == "running" for n in client.status().nets), timeout=60, what="the FeNNs running")
            (row,) = [m for m in client.status().modules if m.name == "netmaker"]
            os.kill(row.pid, signal.SIGKILL)  # while the FeNNs train: their fitness is computed by its successor
            final = client.wait(run.run_id, timeout=300)
            assert [r.state for r in final.runs if r.run_id == run.run_id] == ["finished"]
            store = FileRunStore(farm.runs / "runs")
            chosen = _chosen(store, run.run_id)
            (task,) = [n for n in chosen if n.startswith("task/")]
            (winner,) = chosen[task]
            assert winner.startswith("range_fenn/")
            state = store.state(run.run_id)
            assert all(r.phase.value == "finished" for r in state.nets.values())
            # the Task Net's data set is the FeNN's hidden units (harvested by the NetMaker) plus nothing raw
            assert task.split("/")[1].startswith(f"{winner.split('/')[1].split('-')[1]}-")
            clean = client.submit(first)  # the same run without the fault
            assert clean.ok and clean.run_id is not None
            client.wait(clean.run_id, timeout=300)
            assert _chosen(store, clean.run_id) == chosen
            assert _curves(store, clean.run_id) == _curves(store, run.run_id)

            second = tmp_path / "reuse.yaml"
            second.write_text(textwrap.dedent(f"""\
                name: reuse
                data:
                  site: {{generate: {{scenario: conflicting_site2, exemplars: 60, seed: 0}}}}
                stages:
                  task:
                    kind: tasknet
                    data: site
                    fenns: [{{reuse: {{run: {run.run_id}, net: {winner}, inputs: [range]}}}}]
                    hidden: [2]
                    train: {{max_epochs: 100, learning_rate: 0.01}}
                """))
            again = client.submit(second)
            assert again.ok and again.run_id is not None, again
            done = client.wait(again.run_id, timeout=300)
            assert [r.state for r in done.runs if r.run_id == again.run_id] == ["finished"]
        finally:
            client.close()
    log = (farm.log_dir / "coordinator.log").read_text()
    assert f"the netmaker (pid {row.pid}) exited with signal 9" in log
    for r in (run, clean):  # the two FeNNs' steering deviation, by the NetMaker that serves
        assert f"run {r.run_id}: steering_deviation of 2 nets computed" in log
    assert "Traceback" not in log
