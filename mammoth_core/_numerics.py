"""Process-wide numerics settings for training on CPUs.

Saturated sigmoid units produce *denormal* floats (|x| < 1.2e-38 in float32). On x86 CPUs
arithmetic on denormals goes through a slow microcode path: a batch-training epoch whose hidden
units have saturated can run several times slower, and a GEMM fed entirely with denormals runs
~200x slower (measured on this project's 2-core Xeon). Flushing denormals to zero (FTZ/DAZ) costs
nothing in accuracy that matters for these nets.

The catch: FTZ/DAZ live in each thread's MXCSR register. ``torch.set_flush_denormal`` sets it on
the calling thread only, and the OpenMP worker threads that run torch's GEMMs inherit it only if
they are created afterwards. So it must happen before the first parallel torch operation of the
process: importing this module does it, and every module of :mod:`mammoth_core` that uses torch
imports it (so does any other module that runs torch work before it imports one of them:
``import mammoth_core._numerics``). The package itself does not, so that what needs no torch
(specs, accounting, the command line's ``--help``) starts without it. :func:`denormals_flushed`
checks that the worker threads really flush (the training engine consults it before it trusts
timings).
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["flush_denormals", "denormals_flushed"]

_checked: bool | None = None


def flush_denormals() -> bool:
    """Turn on flush-to-zero for this thread (and threads created after it). True if supported."""
    return bool(torch.set_flush_denormal(True))


def denormals_flushed() -> bool:
    """True when every torch intra-op thread treats denormals as zero.

    Runs one parallel elementwise op over a tensor whose bits are all denormal: with DAZ on every
    thread the result is exactly zero everywhere; a thread without it leaves its chunk non-zero.
    """
    global _checked
    if _checked is None:
        n = 1 << 20  # large enough that torch splits it across all intra-op threads
        bits = np.full(n, 1, dtype=np.int32)  # bit pattern 0x00000001: the smallest denormal
        x = torch.from_numpy(bits.view(np.float32))
        y = x * 2.0
        # compare bit patterns as integers: a float comparison would itself treat denormals as 0
        _checked = bool(torch.count_nonzero(y.view(torch.int32)).item() == 0)
    return _checked


flush_denormals()  # at import: before any torch work in this process starts its threads
