"""bench/gpu.py runs where there is no GPU (CI): a tiny workload on the CPU, every figure present
and sane. On a GPU machine the same script gives the figures the README quotes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_the_gpu_bench_runs_on_cpu_as_a_smoke_test() -> None:
    out = subprocess.run([sys.executable, str(REPO / "bench" / "gpu.py"), "--smoke", "--json", "--device", "cpu"],
                         capture_output=True, text=True, timeout=300, cwd=REPO)
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout)
    assert r["device"] == "cpu" and r["workload"]["nets"] == 3
    assert r["per_net_loop_seconds"] > 0
    got = {(v["engine"], v["precision"]) for v in r["variants"]}
    assert got == {("primal", "fp32"), ("dual", "fp32"), ("primal", "bf16"), ("dual", "bf16")}  # no TF32 on a CPU
    for v in r["variants"]:
        assert v["seconds"] > 0 and v["speedup"] > 0 and v["dense_gemm_gflops"] > 0 and v["of_dense_gemm"] > 0
    for v in r["variants"]:
        if v["precision"] == "bf16":
            assert 0 <= v["max_best_error_rel_diff_vs_fp32"] < 0.05
    resume = r["resume_on_cpu"]
    assert resume["max_train_error_rel_diff"] == 0.0 and resume["max_best_test_error_rel_diff"] == 0.0  # cpu -> cpu


def test_a_missing_cuda_device_is_a_clear_error() -> None:
    import pytest
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    out = subprocess.run([sys.executable, str(REPO / "bench" / "gpu.py"), "--smoke", "--device", "cuda"],
                         capture_output=True, text=True, timeout=120, cwd=REPO)
    assert out.returncode != 0 and "sees no CUDA device" in out.stderr
