"""What a fused epoch costs and which of the two layer-1 engines runs it (see :mod:`mammoth_core.bundle`):
plain arithmetic, no torch, so that ``angel plan`` can say it before anything trains."""

from __future__ import annotations

__all__ = ["GRAM_MEMORY_LIMIT", "epoch_flops", "choose_engine"]

GRAM_MEMORY_LIMIT = 1 << 30  # bytes: above this the dual engine's Gram matrix is not worth it


def epoch_flops(hidden_total: int, inputs: int, n_train: int, n_test: int, engine: str) -> int:
    """FLOPs of layer 1's GEMMs in one evaluated epoch (what dominates the cost)."""
    n_all = n_train + n_test
    if engine == "dual":
        return 2 * hidden_total * n_train * n_all
    return 2 * hidden_total * inputs * (n_all + n_train)


def choose_engine(inputs: int, n_train: int, n_test: int, itemsize: int = 4) -> str:
    """``dual`` when it needs clearly fewer FLOPs per epoch and its Gram matrix fits, else ``primal``."""
    gram_bytes = n_train * (n_train + n_test) * itemsize
    cheaper = epoch_flops(1, inputs, n_train, n_test, "dual") < 0.8 * epoch_flops(
        1, inputs, n_train, n_test, "primal"
    )
    return "dual" if cheaper and gram_bytes <= GRAM_MEMORY_LIMIT else "primal"
