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

On a GPU (``device="cuda"``) the same comparison runs on that device, with ``tf32`` (fp32
tensors, TensorFloat-32 matrix products) as a further precision, and :func:`dense_gemm_gflops`
gives the device's dense GEMM rate for a reference; ``bench/gpu.py`` drives it.

Nothing here asserts a speed; it measures and reports (``--json`` for machines).
"""

from __future__ import annotations

import contextlib
import copy
import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import torch
from torch import nn

import mammoth_core._numerics  # noqa: F401  (denormals flushed before torch starts its threads)
from mammoth_core.bundle import choose_engine, epoch_flops
from mammoth_core.data.dataset import Dataset
from mammoth_core.data.synthetic import steering_blobs
from mammoth_core.reference import plain_net
from mammoth_core.spec import Activation, MLPSpec
from mammoth_core.state import NetJob, TrainConfig, batch_order
from mammoth_core.train import train

__all__ = ["Variant", "SweepBenchmark", "sweep_jobs", "run_sweep_benchmark", "per_net_loop", "gemm_seconds",
           "dense_gemm_gflops", "sync", "matmul_precision"]


def sync(device: str | torch.device) -> None:
    """Wait for the device's queued work (a GPU runs asynchronously): timings end here."""
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)


@contextlib.contextmanager
def matmul_precision(precision: str) -> Iterator[str]:
    """``tf32``: fp32 tensors, TensorFloat-32 matrix products (GPUs that have them); yields the
    precision the engine is given (``fp32`` for ``tf32``). Restores the setting on exit."""
    before = torch.backends.cuda.matmul.allow_tf32
    torch.backends.cuda.matmul.allow_tf32 = precision == "tf32"
    try:
        yield "fp32" if precision == "tf32" else precision
    finally:
        torch.backends.cuda.matmul.allow_tf32 = before


def dense_gemm_gflops(device: str | torch.device = "cpu", precision: str = "fp32", n: int = 4096,
                      reps: int = 10) -> float:
    """The device's dense GEMM rate: ``n x n`` by ``n x n`` products, the best of three rounds."""
    dtype = torch.bfloat16 if precision == "bf16" else torch.float32
    g = torch.Generator().manual_seed(0)
    a = torch.randn(n, n, generator=g).to(device, dtype)
    b = torch.randn(n, n, generator=g).to(device, dtype)
    out = torch.empty(n, n, dtype=dtype, device=device)
    with matmul_precision(precision):
        torch.mm(a, b, out=out)
        sync(device)
        best = math.inf
        for _ in range(3):
            t0 = time.perf_counter()
            for _ in range(reps):
                torch.mm(a, b, out=out)
            sync(device)
            best = min(best, (time.perf_counter() - t0) / reps)
    return 2 * n**3 / best / 1e9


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


def sweep_jobs(inputs: int, hidden: Sequence[int], seeds: int, epochs: int, optimizer: str = "sgd",
               loss: str = "sse", batch: int | None = None) -> list[NetJob]:
    cfg = TrainConfig(max_epochs=epochs, eval_every=1, optimizer=optimizer, loss=loss, batch=batch)  # type: ignore[arg-type]
    out: Activation = "softmax" if loss == "cross_entropy" else "sigmoid"
    return [
        NetJob(f"{inputs}-{h}-11/s{s}", MLPSpec((inputs, h, 11), ("sigmoid", out)), seed=1000 * s + h, config=cfg)
        for s in range(seeds) for h in hidden
    ]


def as_classes(data: Dataset) -> Dataset:
    """The data with each exemplar's targets scaled to sum to 1 (soft class labels), for cross-entropy."""
    return replace(data, train_targets=data.train_targets / data.train_targets.sum(1, keepdim=True),
                   test_targets=data.test_targets / data.test_targets.sum(1, keepdim=True))


def per_net_loop(jobs: Sequence[NetJob], data: Dataset, device: str | torch.device = "cpu"
                 ) -> tuple[float, list[float]]:
    """Train each net the plain way; (seconds, best test errors)."""
    xtr, ttr, xte, tte = (t.to(device) for t in (data.train_inputs, data.train_targets, data.test_inputs,
                                                  data.test_targets))
    best_errors = []
    sync(device)
    start = time.perf_counter()
    for job in jobs:
        _, model, opt = plain_net(job, device=device)
        cfg = job.config

        def loss_of(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            if cfg.loss == "cross_entropy":
                logits: torch.Tensor = model[:-1](x)
                return -(t * torch.log_softmax(logits, dim=-1)).sum()
            y: torch.Tensor = model(x)
            return 0.5 * ((y - t) ** 2).sum()

        best, best_state = math.inf, None
        for epoch in range(cfg.max_epochs + 1):
            if cfg.batch is None:  # the training error and the step from one forward pass
                opt.zero_grad()
                loss = loss_of(xtr, ttr)
            else:  # the training error of this epoch's weights, as the engine reports it
                with torch.no_grad():
                    loss_of(xtr, ttr).item()
            with torch.no_grad():
                test = loss_of(xte, tte).item()
            if test < best:
                best, best_state = test, copy.deepcopy(model.state_dict())
            if epoch == cfg.max_epochs:
                break
            if cfg.batch is None:
                loss.backward()  # type: ignore[no-untyped-call]
                opt.step()
                continue
            for idx in torch.split(batch_order(cfg.shuffle_seed, epoch, len(xtr)).to(device), cfg.batch):
                opt.zero_grad()
                loss_of(xtr[idx], ttr[idx]).backward()  # type: ignore[no-untyped-call]
                opt.step()
        assert best_state is not None
        best_errors.append(best)
    sync(device)
    return time.perf_counter() - start, best_errors


def gemm_seconds(engine: str, h_total: int, inputs: int, n_train: int, n_test: int,
                 dtype: torch.dtype = torch.float32, reps: int = 30, rounds: int = 3,
                 device: str | torch.device = "cpu") -> float:
    """Seconds per epoch of layer 1's GEMMs alone, for these shapes: ``reps`` epochs' worth timed
    ``rounds`` times, the best round (``reps=epochs, rounds=1`` is the sustained rate)."""
    n_all = n_train + n_test
    g = torch.Generator().manual_seed(0)

    def rand(*shape: int, normal: bool = True) -> torch.Tensor:
        return (torch.randn if normal else torch.rand)(*shape, generator=g).to(device, dtype)

    if engine == "dual":
        a = rand(h_total, n_train)
        gram = rand(n_train, n_all)
        z0 = rand(h_total, n_all)
        out = torch.empty(h_total, n_all, dtype=dtype, device=device)

        def once() -> None:
            if dtype == torch.float32:
                torch.addmm(z0, a, gram, out=out)
            else:
                torch.mm(a, gram)
    else:
        w = rand(h_total, inputs)
        xt = rand(inputs, n_all, normal=False)
        b = torch.zeros(h_total, 1, dtype=dtype, device=device)
        out = torch.empty(h_total, n_all, dtype=dtype, device=device)
        d = rand(h_total, n_train)
        x = rand(n_train, inputs, normal=False)
        v = torch.zeros(h_total, inputs, dtype=dtype, device=device)

        def once() -> None:
            if dtype == torch.float32:
                torch.addmm(b, w, xt, out=out)
                v.addmm_(d, x, beta=0.5)
            else:
                torch.mm(w, xt)
                torch.mm(d, x)
    for _ in range(3):
        once()
    sync(device)
    best = math.inf
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(reps):
            once()
        sync(device)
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
    device: str | torch.device = "cpu",
    optimizer: str = "sgd",
    loss: str = "sse",
    batch: int | None = None,
) -> SweepBenchmark:
    """Run the workload with each fused variant and (optionally) the per-net loop; measure GEMMs.

    With ``repeat`` > 1 the fused variants run round after round (so a noisy moment of a shared
    machine hits every variant alike) and each reports its best run; the GEMM rate, timed before
    every round, reports its best too.
    """
    data = data or steering_blobs(n_train, n_test, inputs=inputs, seed=0)
    if loss == "cross_entropy":
        data = as_classes(data)
    jobs = sweep_jobs(data.n_inputs, hidden, seeds, epochs, optimizer, loss, batch)
    h_total = sum(j.spec.layers[1] for j in jobs)
    nets = len(jobs)
    flops = float(epoch_flops(h_total, data.n_inputs, n_train, n_test, "primal") * epochs)
    updates = 1 if batch is None else -(-n_train // batch)
    if batch is not None:  # each epoch also runs the mini-batches' forward pass over the training set
        flops *= (n_train + n_test + 2 * n_train) / (n_train + n_test + n_train)
    wa = sum(j.spec.connections * epochs * updates for j in jobs)

    train(jobs[:2], data, engine="auto", device=device)  # warm up the GEMM library and allocator

    # (adam trains on the primal engine only: auto comes to primal)
    resolved = [("primal" if optimizer == "adam" or batch is not None else choose_engine(data.n_inputs, n_train, n_test))
                if e == "auto"
                else e for e, _ in variants]
    # a GEMM shape and its matmul precision: fp32, tf32 (fp32 tensors) or bf16
    keys = [(engine, p if p in ("bf16", "tf32") else "fp32") for engine, (_, p) in zip(resolved, variants)]
    floor_key = ("primal", "fp32")
    sustained: dict[tuple[str, str], float] = {}
    burst: dict[tuple[str, str], float] = {}

    def measure(key: tuple[str, str]) -> None:
        """The GEMM rates of ``key``'s shapes now, keeping the best of the rounds."""
        engine, p = key
        shape = (engine, h_total, data.n_inputs, n_train, n_test, torch.bfloat16 if p == "bf16" else torch.float32)
        with matmul_precision(p):
            burst[key] = min(burst.get(key, math.inf), gemm_seconds(*shape, device=device))
            sustained[key] = min(sustained.get(key, math.inf),
                                 gemm_seconds(*shape, reps=epochs, rounds=1, device=device))

    times: list[list[float]] = [[] for _ in variants]
    best_errors: list[list[float]] = [[] for _ in variants]
    for _ in range(repeat):
        if floor_key not in keys:
            measure(floor_key)
        for i, ((_, precision), engine) in enumerate(zip(variants, resolved)):
            if keys[i] not in keys[:i]:
                measure(keys[i])  # right before the run it is compared with
            with matmul_precision(precision) as engine_precision:
                sync(device)
                t0 = time.perf_counter()
                states = train(jobs, data, engine=engine, precision=engine_precision,  # type: ignore[arg-type]
                               device=device)
                sync(device)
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
        per_net_seconds, per_net_best = per_net_loop(jobs, data, device)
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
