"""The fused engine on a GPU: the Figure 4 sweep against the per-net PyTorch loop on the same device.

    python bench/gpu.py                    # cuda when there is one, else cpu
    python bench/gpu.py --device cuda:1 --inputs 1924 --seeds 5
    python bench/gpu.py --smoke --json     # a tiny workload: what CI runs, on CPU

Measured in one run, on one device, from the same initial weights:

* the **per-net loop** (``nn.Module`` + ``torch.optim.SGD`` per net, one after another);
* the **fused engine** in fp32, TF32 (fp32 tensors, TensorFloat-32 products: GPUs only) and bf16,
  primal and dual, with its speed-up over the loop and the share of the device's GEMM rate it
  runs at: for the same shapes alone (what the engine could reach) and for dense ``n x n``
  products (what the device can do at all);
* **resume across device kinds**: nets trained half way on the device, checkpointed, finished
  on the CPU, against the same nets finished on the device: how far their curves move apart.

Nothing here asserts a speed: it prints the figures (``--json`` for machines).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import mammoth_core._numerics  # noqa: E402,F401  (flush denormals before torch starts its threads)
import torch  # noqa: E402

from mammoth_core.benchmark import dense_gemm_gflops, run_sweep_benchmark, sweep_jobs  # noqa: E402
from mammoth_core.bundle import Bundle  # noqa: E402
from mammoth_core.checkpoint import states_from_bytes, states_to_bytes  # noqa: E402
from mammoth_core.data.synthetic import steering_blobs  # noqa: E402
from mammoth_core.state import Directive, EpochReport, init_state  # noqa: E402
from mammoth_core.train import train  # noqa: E402


def _device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"CPU, {torch.get_num_threads()} threads"


def cross_device_resume(device: torch.device, inputs: int, epochs: int, n: int, precision: str = "fp32"
                        ) -> dict[str, float | int]:
    """Nets trained ``epochs // 2`` epochs on ``device``, then finished on the CPU from the
    checkpoint, against the same nets finished on ``device``: the largest relative difference of
    any training error, and of any best test error (0.0 where both ran on the CPU)."""
    data = steering_blobs(n, n, inputs=inputs, seed=1)
    jobs = sweep_jobs(inputs, (2, 4, 8), 1, epochs)
    half = epochs // 2

    def pause(report: EpochReport) -> Directive | None:
        return Directive(pause=True) if report.epoch == half - 1 else None

    paused = Bundle([init_state(j) for j in jobs], data, device=device, precision=precision).run(on_epoch=pause)  # type: ignore[arg-type]
    blob = states_to_bytes(paused)
    here = {s.net_id: s for s in train(states_from_bytes(blob), data, device=device, precision=precision)}  # type: ignore[arg-type]
    cpu = {s.net_id: s for s in train(states_from_bytes(blob), data, device="cpu", precision=precision)}  # type: ignore[arg-type]
    train_diff = max(abs(a - b) / max(abs(b), 1e-30) for k in here
                     for a, b in zip(cpu[k].train_error, here[k].train_error))
    best_diff = max(abs(cpu[k].best_test_error - here[k].best_test_error) / here[k].best_test_error for k in here)
    return {"nets": len(jobs), "epochs": epochs, "moved_at_epoch": half, "max_train_error_rel_diff": train_diff,
            "max_best_test_error_rel_diff": best_diff, "checkpoint_bytes": len(blob)}


def memory_check(device: torch.device, inputs: int, seeds: int, n: int, hidden: tuple[int, ...]
                 ) -> dict[str, object]:
    """On a GPU: the peak bytes torch allocated while the sweep's bundle trained a few epochs (each
    engine), against the estimate that caps bundles on a device (``mammoth_core.train.bundle_size``):
    the estimate must not be below it. Elsewhere nothing is measured here (the CPU's check is
    tests/mammoth_core/test_memory.py)."""
    if device.type != "cuda":
        return {"measured": False}
    from mammoth_core.engines import net_bytes, shared_bytes

    data = steering_blobs(n, n, inputs=inputs, seed=2)
    jobs = sweep_jobs(inputs, hidden, seeds, 3)
    out: dict[str, object] = {"measured": True, "nets": len(jobs)}
    for engine in ("primal", "dual"):
        torch.cuda.synchronize(device)
        torch.cuda.empty_cache()
        before = torch.cuda.memory_allocated(device)
        torch.cuda.reset_peak_memory_stats(device)
        train(jobs, data, device=device, engine=engine)
        torch.cuda.synchronize(device)
        peak = torch.cuda.max_memory_allocated(device) - before
        est = shared_bytes(inputs, data.n_outputs, n, 2 * n, engine) + sum(
            net_bytes(sum(j.spec.layers[1:]), j.spec.parameters, 2 * n, engine) for j in jobs)
        out[engine] = {"peak_bytes": peak, "estimate_bytes": est, "estimate_over_peak": est / max(peak, 1)}
    return out


def run(device: torch.device, inputs: int, seeds: int, epochs: int, n: int, hidden: tuple[int, ...],
        dense_n: int, baseline: bool) -> dict[str, object]:
    variants = [("primal", "fp32"), ("dual", "fp32")]
    if device.type == "cuda":
        variants += [("primal", "tf32"), ("dual", "tf32")]
    variants += [("primal", "bf16"), ("dual", "bf16")]
    t0 = time.perf_counter()
    dense = {p: dense_gemm_gflops(device, p, n=dense_n) for p in dict.fromkeys(p for _, p in variants)}
    data = steering_blobs(n, n, inputs=inputs, seed=0)
    result = run_sweep_benchmark(inputs=inputs, seeds=seeds, epochs=epochs, hidden=hidden, n_train=n, n_test=n,
                                 variants=variants, baseline=baseline, data=data, device=device)
    rows = []
    for (_, precision), v in zip(variants, result.variants):
        rows.append({
            "engine": v.engine, "precision": precision, "seconds": v.seconds, "speedup": v.speedup,
            "executed_gflops": v.executed_gflops, "same_shape_gemm_gflops": v.gemm_gflops,
            "of_same_shape_gemm": v.fraction_of_gemm, "dense_gemm_gflops": dense[precision],
            "of_dense_gemm": v.executed_gflops / dense[precision],
            "max_best_error_rel_diff_vs_fp32": v.max_best_error_rel_diff_vs_fp32,
        })
    resume = cross_device_resume(device, inputs, max(4, min(epochs, 200)), n)
    memory = memory_check(device, inputs, seeds, n, hidden)
    return {
        "device": str(device), "device_name": _device_name(device), "torch": torch.__version__,
        "workload": {"nets": result.nets, "inputs": inputs, "hidden": list(hidden), "seeds": seeds, "epochs": epochs,
                     "n_train": n, "n_test": n},
        "per_net_loop_seconds": result.per_net_seconds, "dense_gemm_n": dense_n, "variants": rows,
        "resume_on_cpu": resume, "memory": memory, "wall_seconds": time.perf_counter() - t0,
    }


def _pct(x: float) -> str:
    return f"{100 * x:.0f}%" if math.isfinite(x) else "—"


def show(r: dict[str, object]) -> None:
    w = r["workload"]
    assert isinstance(w, dict)
    loop = r["per_net_loop_seconds"]
    print(f"{r['device_name']} ({r['device']}, torch {r['torch']}): {w['nets']} nets {w['inputs']}-H-11, "
          f"{w['epochs']} epochs, {w['n_train']}+{w['n_test']} exemplars")
    print(f"per-net PyTorch loop: {loop:.2f} s" if isinstance(loop, float) else "per-net loop: not run")
    print(f"{'engine':>12} {'seconds':>8} {'vs loop':>8} {'GFLOP/s':>8} {'% same-shape GEMM':>18} "
          f"{'% dense GEMM':>13} {'dense GFLOP/s':>14} {'best err Δ vs fp32':>19}")
    rows = r["variants"]
    assert isinstance(rows, list)
    for v in rows:
        speed = f"{v['speedup']:.1f}x" if v["speedup"] else "—"
        diff = v["max_best_error_rel_diff_vs_fp32"]
        print(f"{v['engine'] + '/' + v['precision']:>12} {v['seconds']:8.3f} {speed:>8} {v['executed_gflops']:8.0f} "
              f"{_pct(v['of_same_shape_gemm']):>18} {_pct(v['of_dense_gemm']):>13} {v['dense_gemm_gflops']:14.0f} "
              f"{'—' if diff is None else f'{100 * diff:.3f}%':>19}")
    res = r["resume_on_cpu"]
    assert isinstance(res, dict)
    print(f"resumed on the CPU at epoch {res['moved_at_epoch']} of {res['epochs']} ({res['nets']} nets): training "
          f"errors within {res['max_train_error_rel_diff']:.2e} (relative) of the run that stayed on {r['device']}, "
          f"best test errors within {res['max_best_test_error_rel_diff']:.2e}")
    mem = r["memory"]
    assert isinstance(mem, dict)
    for engine in ("primal", "dual"):
        m = mem.get(engine)
        if isinstance(m, dict):
            print(f"memory, {engine}: peak {m['peak_bytes'] / 1e6:.1f} MB allocated, estimate {m['estimate_bytes'] / 1e6:.1f} MB "
                  f"({m['estimate_over_peak']:.2f}x; below 1 would let a bundle outgrow its device)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--inputs", type=int, default=1024, choices=(900, 1024, 1924))
    ap.add_argument("--seeds", type=int, default=5, help="nets per hidden size (12 sizes)")
    ap.add_argument("--epochs", type=int, default=800)
    ap.add_argument("--exemplars", type=int, default=1000, help="training exemplars, and as many test exemplars")
    ap.add_argument("--no-baseline", action="store_true", help="skip the per-net loop")
    ap.add_argument("--smoke", action="store_true", help="a tiny workload (seconds on a CPU): checks the script runs")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    device = torch.device(a.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        sys.exit(f"--device {a.device}: this torch sees no CUDA device")
    if a.smoke:
        r = run(device, inputs=900, seeds=1, epochs=10, n=100, hidden=(1, 2, 3), dense_n=256, baseline=not a.no_baseline)
    else:
        r = run(device, a.inputs, a.seeds, a.epochs, a.exemplars, tuple(range(1, 13)), 4096, not a.no_baseline)
    if a.json:
        print(json.dumps(r, indent=1))
    else:
        show(r)


if __name__ == "__main__":
    main()
