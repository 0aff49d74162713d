"""A hand-checked run for the report tests, written through the real run store.

The descriptor reproduces the thesis's second conflicting-obstacle experiment's *name*
(``conflicting_random``), so the thesis's figures and flags come along; its data sets are tiny
generated ones (10 test exemplars, 11 outputs: relative error = SSE / 110).

Nets and their test-error curves (SSE, one value per epoch from 0):

====================================  =========================  ==========  ===================
net                                   test error                 best        weight adj. to peak
====================================  =========================  ==========  ===================
monolith/1924-2-11/r0                 110  55  33  44  66          33 @ 3 ... 3870 x 2 = 7,740
monolith/1924-2-11/r1                 110  77  44  22  55          22 @ 3      3870 x 3 = 11,610
monolith/1924-3-11/r0                 110  66  22  11   5           5 @ 4      5805 x 4 = 23,220
monolith/1924-3-11/r1                 110  99  88  77  (stopped)  77 @ 3      5805 x 3 = 17,415
range_fenn/1024-2-11/r0               0..6 epochs                   @ 5      2070 x 5 = 10,350
colour_fenn/900-1-11/r0               0..9 epochs                   @ 8       911 x 8 = 7,288
task/3-4-11/r0 (on both FeNNs)        0..12 epochs                  @ 10       56 x 10 = 560
====================================  =========================  ==========  ===================

(r0 of 1924-2-11 peaks at epoch 2: 33.) So: the lowest single cell is 3 hidden units at epoch 4
(5/110); the lowest mean over repeats *of the cells every repeat reached* is 2 hidden units at
epoch 3 ((44 + 22) / 2 = 33 -> 0.3, sample std 15.556 -> 0.14142); the 3-hidden cell at epoch 4
(only r0 reached it: 5) must not win. Consistent size: 2 hidden (best per repeat 33, 22: mean
27.5) over 3 hidden (5, 77: 41), its best repeat r1 at epoch 3.

Timing (worker w1: monolith bundle 0-1800 s, Task Net 3600-4500 s; w2: FeNNs 0-900 s): 3600 s of
busy worker time for 92,886 weight adjustments performed, so 92,886 per worker-hour.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest

from angel.events import (
    ChosenNet,
    Fitness,
    NetFinished,
    NetResult,
    NetsChosen,
    NetSpec,
    NetStarted,
    RunFinished,
)
from angel.store import FileRunStore

ROOT = Path(__file__).resolve().parents[3]
RUN = "hand-1"
T0 = 1_800_000_000 * 10**9  # ns
S = 10**9

DESCRIPTOR = """\
# A hand-checked run for the report tests.
name: conflicting_random
data:
  task: {generate: {scenario: conflicting_random, exemplars: 10, seed: 0}}
  dirt: {generate: {scenario: fenn_dirt, exemplars: 10, seed: 1}}
  veg: {generate: {scenario: fenn_vegetation, exemplars: 10, seed: 2}}
stages:
  monolith: {kind: monolith, data: task, hidden: [2, 3], repeats: 2}
  range_fenn: {kind: fenn, data: dirt, inputs: [range], hidden: [2]}
  colour_fenn: {kind: fenn, data: veg, inputs: [colour], hidden: [1]}
  task: {kind: tasknet, data: task, fenns: [range_fenn, colour_fenn], hidden: [4]}
"""

M2R0 = "monolith/1924-2-11/lr0.002/r0"
M2R1 = "monolith/1924-2-11/lr0.002/r1"
M3R0 = "monolith/1924-3-11/lr0.002/r0"
M3R1 = "monolith/1924-3-11/lr0.002/r1"
RANGE = "range_fenn/1024-2-11/lr0.002/r0"
COLOUR = "colour_fenn/900-1-11/lr0.002/r0"
TASK = "task/3-4-11/lr0.002/r0"


@dataclass(frozen=True)
class HandNet:
    net_id: str
    stage: str
    layers: tuple[int, ...]
    repeat: int
    test: tuple[float | None, ...]
    train: tuple[float, ...]
    parents: tuple[str, ...] = ()
    lr: float = 0.002
    momentum: float = 0.5


def _fall(n: int, best: int, start: float = 110.0) -> tuple[float, ...]:
    """A test curve of ``n`` epochs (0..n-1) falling to its lowest at ``best``, then rising."""
    return tuple(start - 10.0 * e if e <= best else start - 10.0 * best + 5.0 * (e - best) for e in range(n))


HAND_NETS: tuple[HandNet, ...] = (
    HandNet(M2R0, "monolith", (1924, 2, 11), 0, (110, 55, 33, 44, 66), (110, 50, 30, 20, 10)),
    HandNet(M2R1, "monolith", (1924, 2, 11), 1, (110, 77, 44, 22, 55), (110, 70, 40, 25, 15)),
    HandNet(M3R0, "monolith", (1924, 3, 11), 0, (110, 66, 22, 11, 5), (110, 60, 20, 10, 4)),
    HandNet(M3R1, "monolith", (1924, 3, 11), 1, (110, 99, 88, 77), (110, 90, 80, 70)),
    HandNet(RANGE, "range_fenn", (1024, 2, 11), 0, _fall(7, 5), tuple(100.0 - e for e in range(7))),
    HandNet(COLOUR, "colour_fenn", (900, 1, 11), 0, _fall(10, 8), tuple(100.0 - e for e in range(10))),
    HandNet(TASK, "task", (3, 4, 11), 0, _fall(13, 10), tuple(100.0 - e for e in range(13)), (RANGE, COLOUR)),
)

# (bundle, worker, start s, end s, nets)
BUNDLES = (
    ("mono", "w1", 0, 1800, (M2R0, M2R1, M3R0, M3R1)),
    ("fenns", "w2", 0, 900, (RANGE, COLOUR)),
    ("task", "w1", 3600, 4500, (TASK,)),
)
PERFORMED = 3870 * 4 * 2 + 5805 * 4 + 5805 * 3 + 2070 * 6 + 911 * 9 + 56 * 12  # 92,886


def chosen(n: HandNet) -> ChosenNet:
    choice = {"stage": n.stage, "layers": list(n.layers), "lr": n.lr, "m": n.momentum,
              "winners": [], "repeat": n.repeat, "max_epochs": 100}
    return ChosenNet(net_id=n.net_id, spec=NetSpec(layers=list(n.layers)), seed=100 + n.repeat, stage=0,
                     hyperparameters={"choice": json.dumps(choice), "stage_name": n.stage,
                                      "learning_rate": n.lr, "momentum": n.momentum},
                     parents=list(n.parents))


def conns(layers: Sequence[int]) -> int:
    return sum(a * b for a, b in zip(layers, layers[1:]))


def write_run(store: FileRunStore, run_id: str = RUN, descriptor: str = DESCRIPTOR,
              nets: Sequence[HandNet] = HAND_NETS,
              bundles: Sequence[tuple[str, str, int, int, tuple[str, ...]]] = BUNDLES,
              timed: bool = True, outcomes: dict[str, str] | None = None, finished: bool = True) -> None:
    """Log the nets' whole lives: chosen, started per bundle, a fitness event per bundle epoch
    (spread evenly over the bundle's time), finished; then ``run_finished`` (unless not ``finished``)."""
    by_id = {n.net_id: n for n in nets}
    with store.create(run_id, descriptor) as run:
        run.log(NetsChosen(run_id=run_id, nets=[chosen(n) for n in nets], time_ns=T0))
        for bundle, worker, start, end, ids in bundles:
            members = [by_id[i] for i in ids if i in by_id]
            if not members:
                continue
            if timed:
                run.log(NetStarted(run_id=run_id, net_ids=[m.net_id for m in members], bundle_id=bundle,
                                   worker_id=worker, from_epoch=[0] * len(members), time_ns=T0 + start * S))
            last = max(len(m.test) for m in members) - 1
            for e in range(last + 1):
                live = [m for m in members if e < len(m.test)]
                t = T0 + (start + (end - start) * e // max(last, 1)) * S
                run.log(Fitness(run_id=run_id, net_ids=[m.net_id for m in live], bundle_id=bundle,
                                epochs=[e] * len(live), train_error=[m.train[e] for m in live],
                                test_error=[m.test[e] for m in live],
                                weight_adjustments=[conns(m.layers) * e for m in live], time_ns=t))
            results = []
            for m in members:
                vals = [(v, e) for e, v in enumerate(m.test) if v is not None]
                best_v, best_e = min(vals, key=lambda x: (x[0], x[1]))
                epochs = len(m.test) - 1
                outcome = (outcomes or {}).get(m.net_id, "stopped" if epochs < last else "finished")
                results.append(NetResult(net_id=m.net_id, outcome=outcome,  # type: ignore[arg-type]
                                         epochs=epochs, best_epoch=best_e, best_test_error=best_v,
                                         weight_adjustments=conns(m.layers) * epochs))
            run.log(NetFinished(run_id=run_id, results=results, time_ns=T0 + end * S))
        if finished:
            run.log(RunFinished(run_id=run_id, reason="every chosen net has a result",
                                time_ns=T0 + max((b[3] for b in bundles), default=0) * S))


@pytest.fixture
def hand_store(tmp_path: Path) -> FileRunStore:
    store = FileRunStore(tmp_path / "runs" / "runs")
    write_run(store)
    return store


@pytest.fixture
def runs_dir(hand_store: FileRunStore) -> Path:
    """What `angel up --runs DIR` would have been given."""
    return hand_store.root.parent
