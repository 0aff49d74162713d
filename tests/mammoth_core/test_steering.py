"""Steering code: Gaussian targets, ALVINN-style decoding, deviation, discrete choices."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mammoth_core import steering
from mammoth_core.exceptions import DataError, SpecError
from mammoth_core.steering import (
    bin_centres,
    decode,
    deviation_percent,
    encode,
    from_bin,
    to_bin,
)

# importing mammoth_core flushes denormals to zero, so hypothesis must not draw subnormal floats
def floats(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_subnormal=False)


directions = floats(-1.0, 1.0)
fast = settings(max_examples=100, deadline=None)


def test_bin_centres_are_evenly_spaced_from_hard_left_to_hard_right():
    expected = [-1, -0.8, -0.6, -0.4, -0.2, 0, 0.2, 0.4, 0.6, 0.8, 1]
    np.testing.assert_allclose(bin_centres(), expected)
    assert steering.BINS == 11


# --- encode --------------------------------------------------------------------------------------


@pytest.mark.parametrize("k", range(11))
def test_encode_peaks_at_one_on_the_unit_of_each_bin(k):
    hill = encode(bin_centres()[k])
    assert hill.shape == (11,) and hill.dtype == np.float32
    assert int(np.argmax(hill)) == k
    assert hill[k] == pytest.approx(1.0)
    # slopes off on either side, strictly
    assert np.all(np.diff(hill[: k + 1]) > 0) and np.all(np.diff(hill[k:]) < 0)


def test_encode_default_width_is_one_unit():
    hill = encode(0.0)
    # sigma = 1 unit: neighbours at exp(-1/2), next at exp(-2)
    np.testing.assert_allclose(hill[4:7], [np.exp(-0.5), 1.0, np.exp(-0.5)], rtol=1e-6)
    np.testing.assert_allclose(hill[3], np.exp(-2.0), rtol=1e-6)
    wide = encode(0.0, sigma=2.0)
    np.testing.assert_allclose(wide[4], np.exp(-1 / 8), rtol=1e-6)


def test_encode_between_bins_is_an_off_centre_gaussian():
    hill = encode(0.1)  # half-way between units 5 and 6
    assert hill[5] == pytest.approx(hill[6]) and hill[5] == pytest.approx(np.exp(-0.125))
    assert hill.max() < 1.0


@fast
@given(directions)
def test_encode_is_mirror_symmetric(d):
    np.testing.assert_allclose(encode(-d), encode(d)[::-1], atol=1e-6)


@fast
@given(directions, st.integers(2, 31), floats(0.3, 4.0))
def test_encode_values_lie_in_unit_interval(d, bins, sigma):
    hill = encode(d, bins=bins, sigma=sigma)
    assert hill.shape == (bins,)
    assert np.all(hill >= 0) and np.all(hill <= 1)
    assert hill.max() >= np.exp(-((0.5 / sigma) ** 2) / 2) - 1e-6  # a unit is within 1/2 unit


def test_encode_batches_keep_leading_shape():
    d = np.linspace(-1, 1, 12).reshape(3, 4)
    out = encode(d)
    assert out.shape == (3, 4, 11)
    np.testing.assert_array_equal(out[1, 2], encode(d[1, 2]))
    assert encode([0.0, 0.5]).shape == (2, 11)
    assert encode(np.zeros(0)).shape == (0, 11)


def test_encode_clips_rounding_error_but_rejects_out_of_range():
    np.testing.assert_array_equal(encode(1 + 1e-9), encode(1.0))
    with pytest.raises(DataError, match=r"in \[-1, 1\].*got 1.1"):
        encode(1.1)
    with pytest.raises(DataError, match="finite"):
        encode([0.0, float("nan")])
    with pytest.raises(DataError, match="finite"):
        encode(float("-inf"))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"bins": 1}, "units >= 2"),
        ({"bins": 2.5}, "whole number"),
        ({"sigma": 0.0}, "positive"),
        ({"sigma": float("inf")}, "finite"),
    ],
)
def test_encode_rejects_bad_configuration(kwargs, match):
    with pytest.raises(SpecError, match=match):
        encode(0.0, **kwargs)


# --- decode --------------------------------------------------------------------------------------


@fast
@given(directions)
def test_decode_inverts_encode(d):
    assert decode(encode(d)) == pytest.approx(d, abs=1e-5)


@fast
@given(directions, st.integers(2, 31), floats(0.5, 3.0), st.integers(1, 4))
def test_decode_inverts_encode_for_any_layout(d, bins, sigma, window):
    assert decode(encode(d, bins, sigma), sigma, window) == pytest.approx(d, abs=1e-4)


@pytest.mark.parametrize("d", [-1.0, -0.99, -0.9, 0.0, 0.9, 0.99, 1.0])
def test_decode_is_exact_at_the_ends_where_a_plain_centre_of_mass_is_not(d):
    hill = encode(d)
    peak = int(np.argmax(hill))
    k = np.arange(max(0, peak - 2), min(11, peak + 3))
    plain = (hill[k] * k).sum() / hill[k].sum() / 5 - 1
    assert decode(hill) == pytest.approx(d, abs=1e-6)
    if abs(d) == 1.0:
        assert abs(plain - d) > 0.05  # the window cuts off half the hill


def test_decode_batch_shapes():
    d = np.linspace(-1, 1, 24).reshape(2, 3, 4)
    out = decode(encode(d))
    assert isinstance(out, np.ndarray) and out.shape == (2, 3, 4)
    np.testing.assert_allclose(out, d, atol=1e-6)
    assert isinstance(decode(encode(0.3)), float)
    assert decode(np.zeros((0, 11))).shape == (0,)


@pytest.mark.parametrize(
    ("outputs", "expected"),
    [
        (np.zeros(11), 0.0),  # flat: straight ahead
        (-np.ones(11), 0.0),
        (np.eye(11)[0], -1.0),
        (np.eye(11)[10], 1.0),
        (np.eye(11)[0] * -5 + 1, 0.0),  # a dip outside the window changes nothing
        (np.eye(11)[7] * 1e300, 0.4),  # no overflow
    ],
)
def test_decode_degenerate_outputs(outputs, expected):
    assert decode(outputs) == pytest.approx(expected, abs=1e-9)


@fast
@given(arrays(np.float64, (3, 11), elements=floats(-1e6, 1e6)))
def test_decode_any_finite_outputs_give_a_direction(outputs):
    d = decode(outputs)
    assert d.shape == (3,) and np.all(np.isfinite(d)) and np.all(np.abs(d) <= 1)


@fast
@given(arrays(np.float64, 11, elements=floats(0, 1)))
def test_decode_is_mirror_symmetric_and_scale_free(outputs):
    if np.sum(outputs == outputs.max()) == 1:  # exact ties at mirror positions break leftwards
        assert decode(outputs[::-1]) == pytest.approx(-decode(outputs), abs=1e-6)
    assert decode(outputs * 7.0) == pytest.approx(decode(outputs), abs=1e-6)


def test_decode_noisy_hill_lands_near_its_direction():
    rng = np.random.default_rng(0)
    d = rng.uniform(-1, 1, 2000)
    noisy = np.clip(encode(d) + rng.normal(0, 0.05, (2000, 11)), 0, 1)
    assert np.median(np.abs(decode(noisy) - d)) < 0.02


def test_decode_rejects_bad_outputs():
    with pytest.raises(DataError, match="finite"):
        decode(np.array([0.0, np.nan, 1.0]))
    with pytest.raises(DataError, match="bins >= 2"):
        decode(np.array(0.5))
    with pytest.raises(DataError, match="bins >= 2"):
        decode(np.ones((4, 1)))
    with pytest.raises(SpecError, match="window"):
        decode(encode(0.0), window=0)


# --- deviation -----------------------------------------------------------------------------------


def test_deviation_percent_of_the_full_range():
    assert deviation_percent(-1.0, 1.0) == 100.0  # thesis: hard left vs hard right
    assert deviation_percent(1.0, -1.0) == 100.0
    assert deviation_percent(0.0, 1.0) == 50.0
    assert deviation_percent(0.0, -1.0) == 50.0
    assert deviation_percent(0.3, 0.3) == 0.0
    assert deviation_percent(from_bin(0), from_bin(1)) == pytest.approx(10.0)  # one of 11 choices


def test_deviation_percent_broadcasts():
    out = deviation_percent(np.array([[-1.0], [0.0]]), np.array([-1.0, 0.0, 1.0]))
    np.testing.assert_allclose(out, [[0, 50, 100], [50, 0, 50]])
    with pytest.raises(DataError, match="broadcast"):
        deviation_percent(np.zeros(2), np.zeros(3))
    with pytest.raises(DataError, match=r"\[-1, 1\]"):
        deviation_percent(0.0, 2.0)


# --- discrete steering choices -------------------------------------------------------------------


def test_to_bin_and_from_bin_round_trip():
    for k in range(11):
        assert to_bin(from_bin(k)) == k
    assert from_bin(0) == -1.0 and from_bin(5) == 0.0 and from_bin(10) == 1.0
    assert to_bin(0.09) == 5 and to_bin(0.11) == 6 and to_bin(-1.0) == 0 and to_bin(1.0) == 10
    np.testing.assert_array_equal(to_bin(np.array([[-1.0, 0.55]])), [[0, 8]])
    assert isinstance(to_bin(0.0), int) and isinstance(from_bin(3), float)
    assert from_bin(1, bins=3) == 0.0 and to_bin(0.6, bins=3) == 2


@fast
@given(directions)
def test_to_bin_is_nearest_and_symmetric(d):
    k = to_bin(d)
    assert abs(from_bin(k) - d) <= 0.1 + 1e-12  # half the 0.2 spacing
    assert to_bin(-d) == 10 - k


def test_exact_ties_round_towards_straight_ahead():
    assert to_bin(np.array([-0.1, 0.1, -0.5, 0.5, 0.9])).tolist() == [5, 5, 3, 7, 9]


def test_from_bin_rejects_impossible_choices():
    for bad in (-1, 11, 2.5):
        with pytest.raises(DataError, match="whole number from 0 to 10"):
            from_bin(bad)


# --- torch and numpy agree -----------------------------------------------------------------------


def test_torch_inputs_give_torch_outputs_equal_to_numpy():
    d = np.linspace(-1, 1, 37)
    t = torch.tensor(d, dtype=torch.float32)

    hill = encode(t)
    assert isinstance(hill, torch.Tensor) and hill.dtype == torch.float32 and hill.shape == (37, 11)
    np.testing.assert_allclose(hill.numpy(), encode(d.astype(np.float32)), atol=1e-7)

    back = decode(hill)
    assert isinstance(back, torch.Tensor) and back.dtype == torch.float32 and back.shape == (37,)
    np.testing.assert_allclose(back.numpy(), decode(hill.numpy()), atol=1e-7)
    assert decode(hill[4]).shape == ()

    dev = deviation_percent(t, 0.0)
    assert isinstance(dev, torch.Tensor)
    np.testing.assert_allclose(dev.numpy(), deviation_percent(d, 0.0), atol=1e-4)
    assert isinstance(deviation_percent(0.0, t), torch.Tensor)

    k = to_bin(t)
    assert k.dtype == torch.int64
    np.testing.assert_array_equal(k.numpy(), to_bin(d.astype(np.float32)))
    np.testing.assert_allclose(from_bin(k).numpy(), from_bin(k.numpy()), atol=1e-7)


def test_torch_outputs_with_grad_are_read_not_differentiated():
    outputs = torch.tensor(encode(0.25), requires_grad=True)
    d = decode(outputs)
    assert not d.requires_grad and d.item() == pytest.approx(0.25, abs=1e-6)


def test_public_surface():
    assert set(steering.__all__) == {
        "BINS", "SIGMA", "WINDOW", "TOLERANCE",
        "bin_centres", "encode", "decode", "deviation_percent", "to_bin", "from_bin",
    }  # fmt: skip
