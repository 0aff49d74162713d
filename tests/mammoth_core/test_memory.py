"""A bundle's memory: the estimate that caps bundles on a device (``train(memory=...)``) is an upper
bound of what training really holds, and not a wild one; a group too big for the memory given
trains as several bundles, as it would in one; a bundle that pauses ends the call."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest
import torch

from mammoth_core.data.dataset import Dataset
from mammoth_core.engines import net_bytes, shared_bytes
from mammoth_core.spec import MLPSpec
from mammoth_core.state import Directive, NetJob, NetStatus, TrainConfig, init_state
from mammoth_core.train import bundle_size, train

_PEAK = textwrap.dedent("""\
    import json, os, sys, threading, time
    import mammoth_core._numerics
    import torch
    torch.set_num_threads(1)
    from mammoth_core.data.dataset import Dataset
    from mammoth_core.engines import net_bytes, shared_bytes
    from mammoth_core.spec import MLPSpec
    from mammoth_core.state import NetJob, TrainConfig
    from mammoth_core.train import train
    nets, hidden, engine, optimizer = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4]
    g = torch.Generator().manual_seed(0)
    n, inputs = 2000, 1024
    x = torch.rand(2 * n, inputs, generator=g, dtype=torch.float64)
    t = torch.rand(2 * n, 11, generator=g, dtype=torch.float64)
    data = Dataset(x[:n], t[:n], x[n:], t[n:], name="d")
    cfg = TrainConfig(max_epochs=3, optimizer=optimizer)
    jobs = [NetJob(f"h{i}", MLPSpec((inputs, hidden, 11)), seed=i, config=cfg) for i in range(nets)]
    train(jobs[:1], data, engine=engine)  # torch's own first-use allocations are not the bundle's
    def rss():
        return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    base = rss(); peak = [base]; stop = threading.Event()
    def watch():
        while not stop.is_set():
            peak[0] = max(peak[0], rss()); time.sleep(0.0002)
    w = threading.Thread(target=watch); w.start()
    train(jobs, data, engine=engine)
    stop.set(); w.join()
    est = shared_bytes(inputs, 11, n, 2 * n, engine) + nets * net_bytes(hidden + 11, jobs[0].spec.parameters, 2 * n, engine)
    print(json.dumps({"peak": peak[0] - base, "estimate": est}))
    """)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads resident memory from /proc")
@pytest.mark.parametrize("nets,hidden,engine,optimizer", [(30, 32, "primal", "sgd"), (30, 32, "dual", "sgd"),
                                                          (20, 48, "primal", "adam")])
def test_the_estimate_bounds_what_a_bundle_holds(nets: int, hidden: int, engine: str, optimizer: str) -> None:
    """Peak resident bytes while a bundle trains (1024 inputs, 4,000 exemplars), sampled in a fresh
    process: never above the estimate, and the estimate at most 4x of it."""
    out = subprocess.run([sys.executable, "-c", _PEAK, str(nets), str(hidden), engine, optimizer],
                         capture_output=True, text=True, timeout=120, check=True)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert 0 < got["peak"] <= got["estimate"] <= 4 * got["peak"], got


def _data(n: int = 60, inputs: int = 9, outputs: int = 2) -> Dataset:
    g = torch.Generator().manual_seed(1)
    x = torch.rand(2 * n, inputs, generator=g, dtype=torch.float64)
    t = torch.rand(2 * n, outputs, generator=g, dtype=torch.float64)
    return Dataset(x[:n], t[:n], x[n:], t[n:], name="d")


def _jobs(k: int, epochs: int = 40) -> list[NetJob]:
    return [NetJob(f"n{i}", MLPSpec((9, 2 + i % 3, 2)), seed=i, config=TrainConfig(max_epochs=epochs, learning_rate=0.05))
            for i in range(k)]


def test_bundle_size_follows_the_memory_given() -> None:
    data = _data()
    states = [init_state(j, torch.float64) for j in _jobs(7)]
    shared = shared_bytes(9, 2, 60, 120, "primal", 8)
    widest = net_bytes(4 + 2, MLPSpec((9, 4, 2)).parameters, 120, "primal", 8)
    assert bundle_size(states, data, "fp64", "primal") == 7  # no memory said: one bundle
    assert bundle_size(states, data, "fp64", "primal", shared + 3 * widest) == 3
    assert bundle_size(states, data, "fp64", "primal", shared + 3 * widest - 1) == 2
    assert bundle_size(states, data, "fp64", "primal", 1) == 1  # nothing fits: each net alone, still trained
    assert bundle_size(states, data, "fp64", "primal", 10**15) == 7


def test_a_group_split_by_memory_trains_as_it_would_in_one_bundle() -> None:
    data = _data()
    whole = train(_jobs(7), data, precision="fp64", engine="primal")
    per_net = net_bytes(6, MLPSpec((9, 4, 2)).parameters, 120, "primal", 8)
    split = train(_jobs(7), data, precision="fp64", engine="primal",
                  memory=shared_bytes(9, 2, 60, 120, "primal", 8) + 2 * per_net)
    for a, b in zip(whole, split):
        assert a.net_id == b.net_id and a.epoch == b.epoch == 40
        assert torch.allclose(torch.tensor(a.test_error), torch.tensor(b.test_error), rtol=1e-12, atol=0)


def test_a_bundle_that_pauses_ends_the_call_and_the_next_goes_on() -> None:
    """Four nets two to a bundle: the first bundle pauses at epoch 10, so the second is not started;
    a second call trains all four to the end, each as it would have trained without the pause."""
    data = _data()
    seen: list[tuple[str, ...]] = []

    def pause_once(report):  # type: ignore[no-untyped-def]
        seen.append(report.net_ids)
        return Directive(pause=len(seen) == 10)

    first = train(_jobs(4), data, precision="fp64", engine="primal", max_bundle=2, on_epoch=pause_once)
    assert [s.epoch for s in first] == [10, 10, 0, 0] and all(s.status is NetStatus.RUNNING for s in first)
    assert all(ids == ("n0", "n1") for ids in seen)
    rest = train(first, data, precision="fp64", engine="primal", max_bundle=2)
    ref = train(_jobs(4), data, precision="fp64", engine="primal", max_bundle=2)
    for a, b in zip(rest, ref):
        assert a.epoch == b.epoch == 40 and a.test_error == b.test_error
