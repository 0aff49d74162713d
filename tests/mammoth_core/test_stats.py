"""Two-sample z-test, checked against the thesis's worked example (7.6.2.9.2)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from mammoth_core import stats
from mammoth_core.exceptions import DataError, SpecError
from mammoth_core.stats import ZTest, two_sided_p, z_test, z_value

# thesis: monolithic net 10.9% mean deviation, MAMMOTH 10.3%, a million cycles each
MONOLITH = (10.9, 166.15, 1_000_000)
MAMMOTH = (10.3, 121.91, 1_000_000)


def test_thesis_worked_example():
    z = z_value(*MONOLITH, *MAMMOTH)
    assert round(z, 2) == 35.35
    # z is (1) - (2): the other order flips the sign only
    assert z_value(*MAMMOTH, *MONOLITH) == -z


def _with_stats(mean, var, n, rng):
    """A sample whose mean and sample variance are exactly ``mean`` and ``var``."""
    x = rng.standard_normal(n)
    return (x - x.mean()) / x.std(ddof=1) * math.sqrt(var) + mean


def test_thesis_example_from_samples():
    rng = np.random.default_rng(1)
    result = z_test(_with_stats(*MONOLITH, rng), _with_stats(*MAMMOTH, rng))
    assert result.n1 == result.n2 == 1_000_000
    assert result.mean1 == pytest.approx(10.9) and result.var1 == pytest.approx(166.15)
    assert result.mean2 == pytest.approx(10.3) and result.var2 == pytest.approx(121.91)
    assert round(result.z, 2) == 35.35
    assert 0 < result.p_value < 1e-200  # erfc keeps the far tail; 1 - erf would give 0
    assert result.significant() and result.significant(level=1e-100)


def test_critical_value_2576_is_the_one_percent_level():
    assert two_sided_p(2.576) == pytest.approx(0.01, abs=1e-5)
    assert two_sided_p(-2.576) == two_sided_p(2.576)
    assert two_sided_p(1.959964) == pytest.approx(0.05, abs=1e-6)
    assert two_sided_p(0.0) == 1.0


def test_significant_is_p_below_level():
    just_in = ZTest(0, 0, 1, 1, 2, 2, z=2.58, p_value=two_sided_p(2.58))
    just_out = dataclasses.replace(just_in, z=2.57, p_value=two_sided_p(2.57))
    assert just_in.significant() and not just_out.significant()
    assert just_out.significant(level=0.05)
    with pytest.raises(SpecError, match="between 0 and 1"):
        just_in.significant(level=1.5)
    with pytest.raises(dataclasses.FrozenInstanceError):
        just_in.z = 0.0  # type: ignore[misc]


def test_z_test_matches_numpy_and_z_value():
    rng = np.random.default_rng(2)
    a, b = rng.normal(5, 2, 300), rng.normal(5.5, 3, 200)
    r = z_test(a, b)
    assert r.mean1 == pytest.approx(a.mean()) and r.var1 == pytest.approx(a.var(ddof=1))
    assert r.mean2 == pytest.approx(b.mean()) and r.var2 == pytest.approx(b.var(ddof=1))
    assert (r.n1, r.n2) == (300, 200)
    assert r.z == pytest.approx(z_value(a.mean(), a.var(ddof=1), 300, b.mean(), b.var(ddof=1), 200))
    assert r.p_value == pytest.approx(math.erfc(abs(r.z) / math.sqrt(2)))


def test_z_test_accepts_lists_and_tensors():
    a, b = [1.0, 2.0, 3.0, 4.0], [2.0, 4.0, 6.0]
    r = z_test(a, b)
    assert r.z == pytest.approx((2.5 - 4.0) / math.sqrt((5 / 3) / 4 + 4.0 / 3))
    t = z_test(torch.tensor(a), torch.tensor(b, dtype=torch.float64))
    assert t == r


def test_one_constant_sample_is_fine_two_are_not():
    assert z_test([1.0, 1.0, 1.0], [0.0, 1.0, 2.0]).z == pytest.approx(0.0)
    with pytest.raises(SpecError, match="zero variance.*undefined"):
        z_test([3.0, 3.0], [3.0, 3.0, 3.0])


@pytest.mark.parametrize(
    ("s1", "s2", "error", "match"),
    [
        ([1.0], [1.0, 2.0], SpecError, "sample1 has 1 value.*at least 2"),
        ([1.0, 2.0], [], SpecError, "sample2 has 0 value"),
        ([1.0, float("nan")], [1.0, 2.0], DataError, "sample1.*finite"),
        (np.ones((2, 2)), [1.0, 2.0], DataError, "1-D"),
        (["a", "b"], [1.0, 2.0], DataError, "expected numbers"),
    ],
)
def test_z_test_rejects_bad_samples(s1, s2, error, match):
    with pytest.raises(error, match=match):
        z_test(s1, s2)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((1.0, 1.0, 1, 0.0, 1.0, 10), "n1 must be a whole number >= 2"),
        ((1.0, 1.0, 10, 0.0, 1.0, 2.5), "n2 must be a whole number"),
        ((1.0, -1.0, 10, 0.0, 1.0, 10), "var1 is a variance"),
        ((float("nan"), 1.0, 10, 0.0, 1.0, 10), "mean1 must be finite"),
        ((1.0, 0.0, 10, 0.0, 0.0, 10), "zero variance"),
    ],
)
def test_z_value_rejects_bad_statistics(args, match):
    with pytest.raises(SpecError, match=match):
        z_value(*args)


def test_public_surface():
    assert set(stats.__all__) == {"ZTest", "z_value", "two_sided_p", "z_test"}
