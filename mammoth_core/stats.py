"""The two-sample z-test the thesis uses to compare two nets' mean steering deviations (7.6.2.9.2).

For independent samples with means ``m1, m2``, sample variances ``s1**2, s2**2`` and sizes
``n1, n2``::

    z = (m1 - m2) / sqrt(s1**2 / n1 + s2**2 / n2)

Sign convention: ``z`` is sample 1 minus sample 2, positive when sample 1's mean is larger. The
thesis's worked example (monolithic net 10.9% mean deviation, variance 166.15; MAMMOTH 10.3%,
variance 121.91; a million cycles each) gives ``z = 35.35`` with the monolithic net as sample 1.

Under the null hypothesis of equal population means, ``z`` is approximately standard normal once
both samples are large (central limit theorem; the sample variances then stand in for the true
ones), so the two-sided p-value is ``P(|Z| >= |z|) = erfc(|z| / sqrt(2))``: ``|z| = 2.576`` is the
thesis's 1% critical value. For small samples this is only approximate (Welch's t-test is the exact
small-sample relative); the thesis's samples are a million cycles each.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

import mammoth_core._numerics  # noqa: F401  (denormals flushed before torch starts its threads)
from mammoth_core.exceptions import DataError, SpecError

__all__ = ["ZTest", "z_value", "two_sided_p", "z_test"]

Sample = Sequence[float] | npt.NDArray[np.generic] | torch.Tensor


@dataclass(frozen=True)
class ZTest:
    """Result of comparing sample 1 with sample 2. Variances are sample variances (ddof=1).

    ``z`` is (1) - (2); ``p_value`` is two-sided, from the standard normal distribution.
    """

    mean1: float
    mean2: float
    var1: float
    var2: float
    n1: int
    n2: int
    z: float
    p_value: float

    def significant(self, level: float = 0.01) -> bool:
        """True when the means differ at significance ``level`` (two-sided): ``p_value < level``."""
        if not 0.0 < level < 1.0:
            raise SpecError(f"a significance level lies strictly between 0 and 1, got {level!r}")
        return self.p_value < level


def z_value(
    mean1: float, var1: float, n1: int, mean2: float, var2: float, n2: int
) -> float:
    """``(mean1 - mean2) / sqrt(var1 / n1 + var2 / n2)`` from summary statistics.

    ``var1``/``var2`` are sample variances. Raises :class:`SpecError` for non-finite means or
    variances, negative variances, sample sizes below 2, or a zero standard error (both variances
    0), where z is undefined.
    """
    for name, value in (("mean1", mean1), ("var1", var1), ("mean2", mean2), ("var2", var2)):
        if not math.isfinite(value):
            raise SpecError(f"{name} must be finite, got {value!r}")
    for name, var in (("var1", var1), ("var2", var2)):
        if var < 0:
            raise SpecError(f"{name} is a variance and cannot be negative, got {var!r}")
    for name, n in (("n1", n1), ("n2", n2)):
        whole = isinstance(n, (int, np.integer, float)) and float(n).is_integer()
        if isinstance(n, bool) or not whole or n < 2:
            raise SpecError(
                f"{name} must be a whole number >= 2 (a sample variance needs two values), "
                f"got {n!r}"
            )
    se2 = var1 / n1 + var2 / n2
    if se2 == 0:
        raise SpecError(
            "both samples have zero variance, so the standard error of the difference is 0 and "
            f"z is undefined (means {mean1!r} and {mean2!r}); the test needs spread in a sample"
        )
    return (mean1 - mean2) / math.sqrt(se2)


def two_sided_p(z: float) -> float:
    """``P(|Z| >= |z|)`` for a standard normal ``Z``: ``erfc(|z| / sqrt(2))``.

    ``erfc`` rather than ``1 - erf`` keeps precision far in the tail (the thesis's z = 35 gives
    p ~ 1e-270, which ``1 - erf`` would round to 0).
    """
    if math.isnan(z):
        raise SpecError("z is NaN; no p-value")
    return math.erfc(abs(z) / math.sqrt(2.0))


def z_test(sample1: Sample, sample2: Sample) -> ZTest:
    """Two-sample z-test of sample 1's mean against sample 2's (see the module docstring).

    Samples are 1-D: lists, numpy arrays or torch tensors (e.g. per-cycle steering deviations).
    Raises :class:`DataError` for non-1-D or non-finite samples and :class:`SpecError` where z
    is undefined: fewer than 2 values in a sample, or both samples constant.
    """
    a = _sample(sample1, "sample1")
    b = _sample(sample2, "sample2")
    for name, x in (("sample1", a), ("sample2", b)):
        if x.size < 2:
            raise SpecError(
                f"{name} has {x.size} value(s); a z-test needs at least 2 per sample "
                "to estimate its variance"
            )
    m1, m2 = float(a.mean()), float(b.mean())
    v1, v2 = float(a.var(ddof=1)), float(b.var(ddof=1))
    z = z_value(m1, v1, a.size, m2, v2, b.size)
    return ZTest(m1, m2, v1, v2, a.size, b.size, z, two_sided_p(z))


def _sample(x: Sample, name: str) -> npt.NDArray[np.float64]:
    """``x`` as a finite 1-D float64 array; raises :class:`DataError` naming ``name``."""
    try:
        if isinstance(x, torch.Tensor):
            a = x.detach().to(device="cpu", dtype=torch.float64).numpy()
        else:
            a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise DataError(f"expected numbers, got {type(x).__name__}: {e}", array=name) from None
    if a.ndim != 1:
        raise DataError(f"a sample is 1-D, got shape {a.shape}", array=name)
    if not np.all(np.isfinite(a)):
        raise DataError(f"values must be finite, got {a[~np.isfinite(a)][0]}", array=name)
    return a
