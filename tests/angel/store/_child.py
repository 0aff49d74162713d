"""Helper processes for the store tests (not collected).

    python -m tests.angel.store._child write ROOT RUN   # log events forever; print counts as flushed
    python -m tests.angel.store._child hold ROOT RUN    # hold the run until stdin closes
"""

from __future__ import annotations

import sys
import time

from angel.events import ChosenNet, Fitness, NetsChosen, NetSpec, NetStarted
from angel.store import FileRunStore

NETS = [f"n{i}" for i in range(8)]


def events(run_id: str, i: int) -> list[Fitness | NetStarted]:
    """The i-th step of an endless search: deterministic ids, so the parent can check the prefix."""
    out: list[Fitness | NetStarted] = [
        Fitness(event_id=f"e{i}", run_id=run_id, bundle_id="b0", net_ids=NETS, epochs=[i + 1] * 8,
                train_error=[1.0 / (i + 1 + j) for j in range(8)], test_error=[2.0 / (i + 1 + j) for j in range(8)],
                weight_adjustments=[10 * (i + 1)] * 8)
    ]
    if i % 10 == 9:  # a durable event now and then: fsync in the mix
        out.append(NetStarted(event_id=f"s{i}", run_id=run_id, net_ids=NETS, bundle_id="b0", worker_id="w",
                              from_epoch=[i + 1] * 8))
    return out


def write(root: str, run_id: str) -> None:
    run = FileRunStore(root).create(run_id, "descriptor: test\n")
    run.log(NetsChosen(event_id="chosen", run_id=run_id,
                       nets=[ChosenNet(net_id=n, spec=NetSpec(layers=[2, 3, 1]), seed=k) for k, n in enumerate(NETS)]))
    i = 0
    while True:
        for e in events(run_id, i):
            run.log(e)
        i += 1
        if i % 100 == 0:
            run.flush()
            print(i, flush=True)


def hold(root: str, run_id: str) -> None:
    run = FileRunStore(root).open(run_id)
    print("held", flush=True)
    sys.stdin.read()
    run.close()
    print("released", flush=True)
    time.sleep(0.1)


if __name__ == "__main__":
    {"write": write, "hold": hold}[sys.argv[1]](sys.argv[2], sys.argv[3])
