"""Fixtures for the run store tests: the backends the contract runs over, and a scripted search."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from angel.events import (
    ChosenNet,
    Fitness,
    NetDiverged,
    NetFailed,
    NetFinished,
    NetMoved,
    NetQueued,
    NetRestarted,
    NetResult,
    NetsChosen,
    NetSpec,
    NetStarted,
    NetStopped,
)
from angel.store import FileRunStore, RunHandle, RunStore

ROOT = Path(__file__).resolve().parents[3]
BACKENDS = ["filesystem"]


@pytest.fixture(params=BACKENDS)
def store(request: pytest.FixtureRequest, tmp_path: Path) -> RunStore:
    if request.param == "filesystem":
        return FileRunStore(tmp_path / "runs")
    raise AssertionError(request.param)


@pytest.fixture
def fs_store(tmp_path: Path) -> FileRunStore:
    return FileRunStore(tmp_path / "runs")


def tiny_states(ids: list[str], epoch: int):  # type: ignore[no-untyped-def]
    """Real NetStates (mammoth_core) of tiny nets, as a Trainer would checkpoint them."""
    from mammoth_core.spec import MLPSpec
    from mammoth_core.state import NetJob, init_state

    states = []
    for i, n in enumerate(ids):
        s = init_state(NetJob(n, MLPSpec((3, 1 + i % 3, 2)), seed=i))
        states.append(dataclasses.replace(s, epoch=epoch))
    return states


@dataclasses.dataclass
class Script:
    """What :func:`drive` did, so tests can check the recovered state."""

    finished: set[str]
    running: set[str]
    pending: set[str]
    failed: set[str]
    checkpoints: list[str]


def drive(run: RunHandle, *, nets: int = 16, bundle: int = 4, epochs: int = 6, prefix: str = "n") -> Script:
    """A small search touching every event kind: 4 bundles ending finished, stopped/diverged,
    failed-restarted-moved (left running), and one never started."""
    rid = run.run_id
    chosen = [
        ChosenNet(net_id=f"{prefix}{i}", spec=NetSpec(layers=[3, 1 + i % 4, 2]), seed=i, stage=i % 2,
                  hyperparameters={"learning_rate": 0.002, "momentum": 0.5, "kind": "fenn", "shuffle": False, "patience": None})
        for i in range(nets)
    ]
    run.log(NetsChosen(run_id=rid, chooser="grid", nets=chosen))
    ids = [c.net_id for c in chosen]
    bundles = [ids[i : i + bundle] for i in range(0, nets, bundle)]
    run.log(NetQueued(run_id=rid, net_ids=ids))
    script = Script(set(), set(), set(bundles[-1]), set(), [])
    for b, members in enumerate(bundles[:-1]):
        bid = f"{prefix}b{b}"
        conn = [c.spec.connections for c in chosen if c.net_id in members]
        run.log(NetStarted(run_id=rid, net_ids=members, bundle_id=bid, worker_id=f"w{b}", from_epoch=[0] * len(members)))
        for ep in range(1, epochs + 1):
            test = [1.0 / (ep + j) + (0.2 if ep > epochs - 2 else 0) if ep % 2 == 0 else None for j in range(len(members))]
            run.log(Fitness(run_id=rid, net_ids=members, bundle_id=bid, epochs=[ep] * len(members),
                            train_error=[2.0 / (ep + j) for j in range(len(members))], test_error=test,
                            weight_adjustments=[c * ep for c in conn]))
            if ep == epochs // 2:
                ref = run.save_checkpoint(tiny_states(members, ep), bundle_id=bid)
                script.checkpoints.append(ref.file)
        if b % 3 == 0:  # all finish at max epochs, best weights saved
            best = run.save_checkpoint(tiny_states(members, epochs), bundle_id=bid, purpose="best")
            script.checkpoints.append(best.file)
            run.log(NetStopped(run_id=rid, net_ids=members, reason="max_epochs", by="trainer", epochs=[epochs] * len(members)))
            run.log(NetFinished(run_id=rid, results=[
                NetResult(net_id=n, outcome="finished", epochs=epochs, best_epoch=epochs - 2, best_test_error=0.1,
                          weight_adjustments=c * epochs, best_checkpoint=best.file)
                for n, c in zip(members, conn)
            ]))
            script.finished |= set(members)
        elif b % 3 == 1:  # patience stops one, one diverges, the rest finish
            run.log(NetStopped(run_id=rid, net_ids=members[:1], reason="patience", by="monitor", epochs=[epochs]))
            run.log(NetDiverged(run_id=rid, net_ids=members[1:2], bundle_id=bid, epochs=[epochs], values=["nan"]))
            run.log(NetFinished(run_id=rid, results=[NetResult(net_id=n, outcome="finished", epochs=epochs) for n in members[2:]]))
            script.finished |= set(members)
        else:  # the Trainer dies; restarted from the snapshot elsewhere, then moved: still running
            run.log(NetFailed(run_id=rid, net_ids=members, reason=f"Trainer exited with signal 9 after epoch {epochs}",
                              epoch=epochs, worker_id=f"w{b}", bundle_id=bid, details={"signal": 9}))
            run.log(NetRestarted(run_id=rid, net_ids=members, reason="worker lost", checkpoint=script.checkpoints[-1]))
            run.log(NetStarted(run_id=rid, net_ids=members, bundle_id=bid, worker_id="w-slow", from_epoch=[epochs // 2] * len(members),
                               checkpoint=script.checkpoints[-1]))
            run.log(NetMoved(run_id=rid, net_ids=members, bundle_id=bid, from_worker="w-slow", to_worker="w-fast", reason="faster machine free"))
            script.running |= set(members)
    return script


Popen = Callable[..., subprocess.Popen[str]]


@pytest.fixture
def popen() -> Iterator[Popen]:
    """Start ``python -c code`` (or a helper) in this repository; kill leftovers by PID at the end."""
    procs: list[subprocess.Popen[str]] = []

    def start(*args: str) -> subprocess.Popen[str]:
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        p = subprocess.Popen([sys.executable, *args], cwd=ROOT, env=env, text=True,
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        procs.append(p)
        return p

    yield start
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait(timeout=10)
        for pipe in (p.stdin, p.stdout, p.stderr):
            if pipe is not None:
                pipe.close()
