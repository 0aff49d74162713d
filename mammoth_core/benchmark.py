"""The Figure 4 sweep benchmark: the fused bundle engine against a plain per-net PyTorch loop.

Workload (thesis Figure 4): a range FeNN ``1024-H-11`` for H = 1..12 (``inputs=1924`` for the
monolith's width), each seed of each size trained ``epochs`` epochs on 1000 training exemplars with
the test error (1000 exemplars) measured every epoch.

Measured in the same run, on the same data, from the same initial weights:

* the **fused engine** in each requested (engine, precision) combination;
* the **per-net loop**: one ``nn.Module`` and one ``torch.optim.SGD`` per net, trained one after
  another, test error every epoch and a copy of the best weights — the way a user would write it;
* the machine's **GEMM rate for the same shapes**: the first layer's two GEMMs (forward over
  train+test, weight gradient over train) timed alone, which gives the FP32 *floor* — the
  workload's FLOPs at that rate — and the same for the dual engine's single GEMM. Two rates: the
  *sustained* one runs the GEMMs alone for as many epochs as the workload, right before the
  engine run, so a shared machine's slow and quiet spells weigh on both alike (the headline); the
  *burst* one is the best of three short timings (what a quiet machine can reach).

Nothing here asserts a speed; it measures and reports (``--json`` for machines).
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import torch
from torch import nn

import mammoth_core._numerics  # noqa: F401  (denormals flushed before torch starts its threads)
from mammoth_core.bundle import choose_engine, epoch_flops
from mammoth_core.data.dataset import Dataset
from mammoth_core.data.synthetic import steering_blobs
from mammoth_core.reference import build_module
from mammoth_core.spec import MLPSpec
from mammoth_core.state import NetJob, TrainConfig, init_state, layer_lr
from mammoth_core.train import train

__all__ = ["Variant", "SweepBenchmark", "sweep_jobs", "run_sweep_benchmark", "per_net_loop", "gemm_seconds"]


@dataclass
class Variant:
    """One fused-engine run of the workload."""

    engine: str
    precision: str
    seconds: float  # the best of the timed runs
    speedup: float | None  # per-net loop seconds / these seconds
    executed_gflops: float  # layer-1 GEMM FLOPs this engine executed, per second
    gemm_gflops: float  # this machine's sustained rate for this engine's GEMM shapes, timed alone
    gemm_gflops_burst: float  # the same, best of three short timings
    fraction_of_gemm: float  # executed_gflops / gemm_gflops
    fraction_of_gemm_burst: float  # executed_gflops / gemm_gflops_burst
    vs_fp32_floor: float  # seconds / (primal FLOPs at the sustained primal FP32 GEMM rate)
    weight_adjustments_per_second: float
    best_test_errors: list[float]
    max_best_error_rel_diff_vs_fp32: float | None = None  # against fp32 with the same engine
    runs_seconds: list[float] = field(default_factory=list)  # every timed run, in order


@dataclass
class SweepBenchmark:
    inputs: int
    hidden: list[int]
    seeds: int
    nets: int
    epochs: int
    n_train: int
    n_test: int
    threads: int
    repeat: int  # timed runs of each fused variant (interleaved); the best is reported
    flops: float  # FP32 FLOPs of the workload in the textbook (primal) formulation
    weight_adjustments: int
    gemm_gflops: float  # sustained FP32 GEMM rate for the primal shapes
    gemm_gflops_burst: float  # the same, best of three short timings
    floor_seconds: float  # flops / sustained gemm rate
    floor_seconds_burst: float  # flops / burst gemm rate
    per_net_seconds: float | None
    per_net_best_test_errors: list[float] | None
    fused_seconds: float  # the headline: the default engine (auto) in fp32
    fused_engine: str
    speedup: float | None
    weight_adjustments_per_second: float
    gflops: float  # executed GFLOP/s of the headline run
    variants: list[Variant] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def sweep_jobs(inputs: int, hidden: Sequence[int], seeds: int, epochs: int) -> list[NetJob]:
    cfg = TrainConfig(max_epochs=epochs, eval_every=1)
    return [
        NetJob(f"{inputs}-{h}-11/s{s}", MLPSpec((inputs, h, 11)), seed=1000 * s + h, config=cfg)
        for s in range(seeds) for h in hidden
    ]


def per_net_loop(jobs: Sequence[NetJob], data: Dataset) -> tuple[float, list[float]]:
    """Train each net the plain way; (seconds, best test errors)."""
    xtr, ttr, xte, tte = data.train_inputs, data.train_targets, data.test_inputs, data.test_targets
    best_errors = []
    start = time.perf_counter()
    for job in jobs:
        model = build_module(init_state(job))
        lin = [m for m in model if isinstance(m, nn.Linear)]
        opt = torch.optim.SGD(
            [{"params": m.parameters(), "lr": layer_lr(job.config, job.spec, l)} for l, m in enumerate(lin)],
            lr=job.config.learning_rate, momentum=job.config.momentum,
        )
        best, best_state = math.inf, None
        for epoch in range(job.config.max_epochs + 1):
            opt.zero_grad()
            loss = 0.5 * ((model(xtr) - ttr) ** 2).sum()
            with torch.no_grad():
                test = ((model(xte) - tte) ** 2).sum().item()
            if test < best:
                best, best_state = test, copy.deepcopy(model.state_dict())
            if epoch == job.config.max_epochs:
                break
            loss.backward()
            opt.step()
        assert best_state is not None
        best_errors.append(best)
    return time.perf_counter() - start, best_errors


def gemm_seconds(engine: str, h_total: int, inputs: int, n_train: int, n_test: int,
                 dtype: torch.dtype = torch.float32, reps: int = 30, rounds: int = 3) -> float:
    """Seconds per epoch of layer 1's GEMMs alone, for these shapes: ``reps`` epochs' worth timed
    ``rounds`` times, the best round (``reps=epochs, rounds=1`` is the sustained rate)."""
    n_all = n_train + n_test
    g = torch.Generator().manual_seed(0)
    if engine == "dual":
        a = torch.randn(h_total, n_train, generator=g).to(dtype)
        gram = torch.randn(n_train, n_all, generator=g).to(dtype)
        z0 = torch.randn(h_total, n_all, generator=g).to(dtype)
        out = torch.empty(h_total, n_all, dtype=dtype)

        def once() -> None:
            if dtype == torch.float32:
                torch.addmm(z0, a, gram, out=out)
            else:
                torch.mm(a, gram)
    else:
        w = torch.randn(h_total, inputs, generator=g).to(dtype)
        xt = torch.rand(inputs, n_all, generator=g).to(dtype)
        b = torch.zeros(h_total, 1, dtype=dtype)
        out = torch.empty(h_total, n_all, dtype=dtype)
        d = torch.randn(h_total, n_train, generator=g).to(dtype)
        x = torch.rand(n_train, inputs, generator=g).to(dtype)
        v = torch.zeros(h_total, inputs, dtype=dtype)

        def once() -> None:
            if dtype == torch.float32:
                torch.addmm(b, w, xt, out=out)
                v.addmm_(d, x, beta=0.5)
            else:
                torch.mm(w, xt)
                torch.mm(d, x)
    for _ in range(3):
        once()
    best = math.inf
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(reps):
            once()
        best = min(best, (time.perf_counter() - t0) / reps)
    return best


def run_sweep_benchmark(
    inputs: int = 1024,
    seeds: int = 1,
    epochs: int = 800,
    hidden: Sequence[int] = tuple(range(1, 13)),
    n_train: int = 1000,
    n_test: int = 1000,
    variants: Sequence[tuple[str, str]] = (("auto", "fp32"), ("primal", "fp32"), ("auto", "bf16")),
    baseline: bool = True,
    data: Dataset | None = None,
    repeat: int = 1,
) -> SweepBenchmark:
    """Run the workload with each fused variant and (optionally) the per-net loop; measure GEMMs.

    With ``repeat`` > 1 the fused variants run round after round (so a noisy moment of a shared
    machine hits every variant alike) and each reports its best run; the GEMM rate, timed before
    every round, reports its best too.
    """
    data = data or steering_blobs(n_train, n_test, inputs=inputs, seed=0)
    jobs = sweep_jobs(data.n_inputs, hidden, seeds, epochs)
    h_total = sum(j.spec.layers[1] for j in jobs)
    nets = len(jobs)
    flops = float(epoch_flops(h_total, data.n_inputs, n_train, n_test, "primal") * epochs)
    wa = sum(j.spec.connections * epochs for j in jobs)

    train(jobs[:2], data, engine="auto")  # warm up the GEMM library and allocator

    resolved = [choose_engine(data.n_inputs, n_train, n_test) if e == "auto" else e for e, _ in variants]
    gemm_dtypes = [torch.bfloat16 if p == "bf16" else torch.float32 for _, p in variants]
    keys = [(engine, dtype) for engine, dtype in zip(resolved, gemm_dtypes)]
    floor_key = ("primal", torch.float32)
    sustained: dict[tuple[str, torch.dtype], float] = {}
    burst: dict[tuple[str, torch.dtype], float] = {}

    def measure(key: tuple[str, torch.dtype]) -> None:
        """The GEMM rates of ``key``'s shapes now, keeping the best of the rounds."""
        engine, dtype = key
        shape = (engine, h_total, data.n_inputs, n_train, n_test, dtype)
        burst[key] = min(burst.get(key, math.inf), gemm_seconds(*shape))
        sustained[key] = min(sustained.get(key, math.inf), gemm_seconds(*shape, reps=epochs, rounds=1))

    times: list[list[float]] = [[] for _ in variants]
    best_errors: list[list[float]] = [[] for _ in variants]
    for _ in range(repeat):
        if floor_key not in keys:
            measure(floor_key)
        for i, ((_, precision), engine) in enumerate(zip(variants, resolved)):
            if keys[i] not in keys[:i]:
                measure(keys[i])  # right before the run it is compared with
            t0 = time.perf_counter()
            states = train(jobs, data, engine=engine, precision=precision)  # type: ignore[arg-type]
            times[i].append(time.perf_counter() - t0)
            best_errors[i] = [s.best_test_error for s in states]
    primal_epoch = epoch_flops(h_total, data.n_inputs, n_train, n_test, "primal")
    gemm_gflops = primal_epoch / sustained[floor_key] / 1e9
    floor = flops / (gemm_gflops * 1e9)

    runs: list[Variant] = []
    fp32_best: dict[str, list[float]] = {}
    for i, ((_, precision), engine) in enumerate(zip(variants, resolved)):
        seconds, best = min(times[i]), best_errors[i]
        per_epoch = epoch_flops(h_total, data.n_inputs, n_train, n_test, engine)
        executed = per_epoch * epochs / seconds / 1e9
        rate, rate_burst = per_epoch / sustained[keys[i]] / 1e9, per_epoch / burst[keys[i]] / 1e9
        v = Variant(
            engine=engine, precision=precision, seconds=seconds, speedup=None,
            executed_gflops=executed, gemm_gflops=rate, gemm_gflops_burst=rate_burst,
            fraction_of_gemm=executed / rate, fraction_of_gemm_burst=executed / rate_burst,
            vs_fp32_floor=seconds / floor,
            weight_adjustments_per_second=wa / seconds, best_test_errors=best, runs_seconds=times[i],
        )
        if precision == "fp32":
            fp32_best.setdefault(engine, best)
        runs.append(v)
    for v in runs:
        ref = fp32_best.get(v.engine)
        if ref is not None and v.precision != "fp32":
            v.max_best_error_rel_diff_vs_fp32 = max(abs(a - b) / b for a, b in zip(v.best_test_errors, ref))

    per_net_seconds = per_net_best = None
    if baseline:
        per_net_seconds, per_net_best = per_net_loop(jobs, data)
        for v in runs:
            v.speedup = per_net_seconds / v.seconds
    head = runs[0]
    return SweepBenchmark(
        inputs=data.n_inputs, hidden=list(hidden), seeds=seeds, nets=nets, epochs=epochs,
        n_train=n_train, n_test=n_test, threads=torch.get_num_threads(), repeat=repeat, flops=flops,
        weight_adjustments=wa, gemm_gflops=gemm_gflops, gemm_gflops_burst=primal_epoch / burst[floor_key] / 1e9,
        floor_seconds=floor, floor_seconds_burst=flops * burst[floor_key] / primal_epoch,
        per_net_seconds=per_net_seconds, per_net_best_test_errors=per_net_best,
        fused_seconds=head.seconds, fused_engine=f"{head.engine}/{head.precision}", speedup=head.speedup,
        weight_adjustments_per_second=head.weight_adjustments_per_second, gflops=head.executed_gflops,
        variants=runs,
    )
