"""What a fused epoch costs and which of the two layer-1 engines runs it (see :mod:`mammoth_core.bundle`):
plain arithmetic, no torch, so that ``angel plan`` can say it before anything trains."""

from __future__ import annotations

__all__ = ["GRAM_MEMORY_LIMIT", "epoch_flops", "choose_engine", "shared_bytes", "net_bytes"]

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


# Memory a bundle holds on its device, measured (peak resident bytes while training, 1024 inputs,
# 8,000 exemplars, 1 to 60 nets of 8 to 64 hidden units) and rounded up: the estimate is an upper
# bound, within about 3x for narrow nets and 1.6x for wide ones (tests/mammoth_core/test_memory.py).
_SHARED_COPIES = 2  # the exemplars as rows and as columns
_UNIT_ROWS = {"primal": 4, "dual": 8}  # per unit of a net: activations, deltas and their work buffers over all exemplars
_PARAM_COPIES = 8  # weights, their step (or Adam's two moments), the best weights, the gradient, work
_MARGIN = 1.25


def shared_bytes(inputs: int, outputs: int, n_train: int, n_all: int, engine: str, itemsize: int = 4) -> int:
    """Bytes a bundle holds whatever its nets: the data on its device (and the dual engine's Gram
    matrix, training exemplars against all)."""
    b = _SHARED_COPIES * n_all * (inputs + outputs) * itemsize
    if engine == "dual":
        b += n_train * n_all * itemsize
    return int(_MARGIN * b)


def net_bytes(units: int, params: int, n_all: int, engine: str, itemsize: int = 4) -> int:
    """Bytes one net adds to its bundle: ``units`` its hidden and output units, ``params`` its
    weights and biases, ``n_all`` the exemplars of every split."""
    return int(_MARGIN * itemsize * (_UNIT_ROWS.get(engine, 8) * n_all * units + _PARAM_COPIES * params))
