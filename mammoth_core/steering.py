"""Steering directions and the 11-unit Gaussian output code of the thesis's steering nets.

Convention (used everywhere in this module)::

    direction   -1.0 ........ -0.2   0.0   0.2 ........ 1.0
                hard left            straight           hard right
    unit           0   1   2   3   4   5   6   7   8   9  10      (bins=11)

A *direction* is a float in [-1, 1]. Output unit ``k`` of a ``bins``-unit steering layer is centred
on ``-1 + 2 k / (bins - 1)``, so the centres are evenly spaced and the end units *are* hard left and
hard right (for 11 units: -1, -0.8, ..., 0.8, 1). Positions "in bins" below are the fractional unit
index ``p = (direction + 1) / 2 * (bins - 1)``.

Target pattern (thesis 7.3.1, after Pomerleau's ALVINN): a Gaussian hill over the units, highest on
the unit of the desired direction and sloping off on either side. :func:`encode` samples
``exp(-(k - p)**2 / (2 sigma**2))``: peak 1.0 at the exact direction, values in [0, 1]. The default
width is ``SIGMA = 1`` unit (10% of the steering range for 11 units); ALVINN's ``exp(-d**2 / 10)``
over 30 units is sigma 2.2 units, 7.7% of its range, so this is the same shape at a comparable
scale.

Reading an output layer: :func:`decode` finds the most active unit and takes the activation-weighted
centre of mass of the ``WINDOW = 2`` units either side of it (the "hill", cut at the ends of the
layer), as ALVINN did. A raw centre of mass is biased towards the middle of the window whenever the
window cuts off part of the hill: by ~0.5 unit at hard left and hard right, where half the hill lies
off the end of the layer. So decode reports the direction whose clean :func:`encode` pattern has the
same centre of mass in the same window; that centre of mass rises strictly with the direction, so
there is exactly one, and ``decode(encode(d)) == d`` up to float32 rounding (~1e-7) for every
``d``, the ends included.

Inputs may be Python numbers, anything numpy accepts, or torch tensors. Torch in gives torch out, on
the input's device (computed on the CPU in float64 and not differentiable); otherwise numpy arrays
come back, and results of shape ``()`` come back as Python numbers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import overload

import numpy as np
import numpy.typing as npt
import torch

import mammoth_core._numerics  # noqa: F401  (denormals flushed before torch starts its threads)
from mammoth_core.exceptions import DataError, SpecError
from mammoth_core.sim.names import STEERING_BINS

__all__ = [
    "BINS",
    "SIGMA",
    "WINDOW",
    "TOLERANCE",
    "bin_centres",
    "encode",
    "decode",
    "deviation_percent",
    "to_bin",
    "from_bin",
]

BINS = STEERING_BINS
"""Steering units in the thesis's nets and steering choices of the simulated vehicle."""
SIGMA = 1.0
"""Default width of the target hill, in units (bins)."""
WINDOW = 2
"""Default half-width, in units, of the hill :func:`decode` takes the centre of mass of."""
TOLERANCE = 1e-6
"""Directions up to this far outside [-1, 1] are rounding error and are clipped; further, raise."""

# Newton steps converge in ~5 iterations; bisection (the fallback) halves a 10-unit bracket to
# 1e-12 units in ~44. Both stop early once every row has converged.
_MAX_ITER = 64
_XTOL = 1e-12

Number = float | int | np.generic
Values = Number | Sequence[Number] | Sequence[Sequence[Number]] | npt.NDArray[np.generic]
FloatArray = npt.NDArray[np.float64]


def bin_centres(bins: int = BINS) -> npt.NDArray[np.float64]:
    """The direction each of ``bins`` units stands for: evenly spaced over [-1, 1]."""
    return np.linspace(-1.0, 1.0, _check_bins(bins))


@overload
def encode(direction: torch.Tensor, bins: int = ..., sigma: float = ...) -> torch.Tensor: ...
@overload
def encode(
    direction: Values, bins: int = ..., sigma: float = ...
) -> npt.NDArray[np.float32]: ...
def encode(
    direction: Values | torch.Tensor, bins: int = BINS, sigma: float = SIGMA
) -> npt.NDArray[np.float32] | torch.Tensor:
    """Target activations for ``direction``: float32 of shape ``direction.shape + (bins,)``.

    Unit ``k`` gets ``exp(-(k - p)**2 / (2 sigma**2))`` with ``p`` the direction's position in
    units, so the hill peaks at 1.0 exactly at the direction (between two unit centres, neither
    unit reaches 1.0) and every value lies in [0, 1]. ``sigma`` is in units. Raises
    :class:`DataError` for a non-finite direction or one outside [-1, 1] (beyond ``TOLERANCE``),
    :class:`SpecError` for ``bins < 2`` or a ``sigma`` that is not a positive finite number.
    """
    bins = _check_bins(bins)
    sigma = _check_sigma(sigma)
    d = _directions(direction, "direction")
    p = _position(d, bins)[..., None]  # (..., 1)
    k = np.arange(bins, dtype=np.float64)  # (bins,)
    hill = np.exp(-((k - p) ** 2) / (2.0 * sigma**2)).astype(np.float32)  # (..., bins)
    return _tensor(hill, direction) if isinstance(direction, torch.Tensor) else hill


@overload
def decode(outputs: torch.Tensor, sigma: float = ..., window: int = ...) -> torch.Tensor: ...
@overload
def decode(outputs: Values, sigma: float = ..., window: int = ...) -> FloatArray | float: ...
def decode(
    outputs: Values | torch.Tensor, sigma: float = SIGMA, window: int = WINDOW
) -> FloatArray | float | torch.Tensor:
    """The direction an output layer asks for: shape ``outputs.shape[:-1]``, values in [-1, 1].

    ``outputs`` is ``(..., bins)``: one activation vector, or a batch ``(n, bins)``. Per vector:

    1. the most active unit (ties go to the unit nearest straight ahead, then to the left);
    2. the centre of mass of the activations within ``window`` units of it, negative activations
       counted as 0 (a unit that is "less than off" is no evidence for its direction);
    3. the direction whose clean ``encode(., bins, sigma)`` pattern has that centre of mass in the
       same window (see the module docstring: this removes the window's bias at the ends).

    Pass the ``sigma`` the targets were encoded with. If no unit in the window is positive (say
    all outputs are 0) the answer is the most active unit's own direction, so a flat layer decodes
    to straight ahead. Raises :class:`DataError` for non-finite outputs or fewer than 2 units.
    """
    sigma = _check_sigma(sigma)
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
        raise SpecError(f"window must be a whole number of units >= 1, got {window!r}")
    x = _numpy(outputs, "outputs")
    if x.ndim < 1 or x.shape[-1] < 2:
        raise DataError(
            f"need activations of shape (..., bins) with bins >= 2, got shape {x.shape}",
            array="outputs",
        )
    bins = x.shape[-1]
    flat = x.reshape(-1, bins)  # (n, bins)
    positions = _decode_positions(flat, sigma, int(window))  # (n,)
    d = np.clip(positions / (bins - 1) * 2.0 - 1.0, -1.0, 1.0).reshape(x.shape[:-1])
    return _tensor(d, outputs) if isinstance(outputs, torch.Tensor) else _number(d)


@overload
def deviation_percent(a: torch.Tensor, b: Values | torch.Tensor) -> torch.Tensor: ...
@overload
def deviation_percent(a: Values, b: torch.Tensor) -> torch.Tensor: ...
@overload
def deviation_percent(a: Values, b: Values) -> FloatArray | float: ...
def deviation_percent(
    a: Values | torch.Tensor, b: Values | torch.Tensor
) -> FloatArray | float | torch.Tensor:
    """``|a - b|`` as a percent of the full steering range (2), elementwise with broadcasting.

    The thesis's metric (7.6.2.3): hard left against hard right is 100, straight against either
    hard turn is 50. Raises :class:`DataError` for directions outside [-1, 1] or non-finite ones.
    """
    x = _directions(a, "a")
    y = _directions(b, "b")
    try:
        dev = 100.0 * np.abs(x - y) / 2.0
    except ValueError as e:
        raise DataError(f"cannot broadcast shapes {x.shape} and {y.shape}: {e}") from None
    if isinstance(a, torch.Tensor):
        return _tensor(dev, a)
    return _tensor(dev, b) if isinstance(b, torch.Tensor) else _number(dev)


@overload
def to_bin(direction: torch.Tensor, bins: int = ...) -> torch.Tensor: ...
@overload
def to_bin(direction: Values, bins: int = ...) -> npt.NDArray[np.int64] | int: ...
def to_bin(
    direction: Values | torch.Tensor, bins: int = BINS
) -> npt.NDArray[np.int64] | int | torch.Tensor:
    """Index of the steering choice nearest ``direction`` (int64; 0 is hard left).

    A direction exactly half-way between two choices goes to the one nearer straight ahead, so
    ``to_bin(-d) == bins - 1 - to_bin(d)`` for an odd number of bins.
    """
    bins = _check_bins(bins)
    d = _directions(direction, "direction")
    middle = (bins - 1) / 2.0
    # offset from the middle unit, exactly antisymmetric in d (d + 1 would round asymmetrically);
    # round half towards the middle
    q = d / 2.0 * (bins - 1)
    a = np.abs(q)
    if bins % 2:  # units at middle + 0, +-1, +-2, ...
        step = np.ceil(a - 0.5)
        nearest = middle + np.sign(q) * step
    else:  # units at middle +-0.5, +-1.5, ...; dead ahead is a tie: take the left one
        nearest = np.where(q == 0, middle - 0.5, middle + np.sign(q) * (np.ceil(a) - 0.5))
    index = np.clip(nearest, 0, bins - 1).astype(np.int64)
    if isinstance(direction, torch.Tensor):
        return _tensor(index, direction)
    return int(index) if index.ndim == 0 else index


@overload
def from_bin(index: torch.Tensor, bins: int = ...) -> torch.Tensor: ...
@overload
def from_bin(index: Values, bins: int = ...) -> FloatArray | float: ...
def from_bin(index: Values | torch.Tensor, bins: int = BINS) -> FloatArray | float | torch.Tensor:
    """Direction of steering choice ``index`` (0 = hard left = -1, ``bins - 1`` = hard right = 1).

    Raises :class:`DataError` for an index that is not a whole number in ``[0, bins)``.
    """
    bins = _check_bins(bins)
    i = _numpy(index, "index")
    bad = (i != np.round(i)) | (i < 0) | (i > bins - 1)
    if bad.any():
        raise DataError(
            f"a steering choice is a whole number from 0 to {bins - 1}, "
            f"got {i[bad].ravel()[0]:g}",
            array="index",
        )
    d = -1.0 + 2.0 * i / (bins - 1)
    return _tensor(d, index) if isinstance(index, torch.Tensor) else _number(d)


# --- decoding ------------------------------------------------------------------------------------


def _decode_positions(x: FloatArray, sigma: float, window: int) -> FloatArray:
    """Fractional unit position each row of ``x`` (n, bins) asks for; see :func:`decode`."""
    n, bins = x.shape
    if n == 0:
        return np.zeros(0)
    k_all = np.arange(bins)
    # most active unit; among equals the one nearest the middle (argmin then prefers the left)
    tied = x == x.max(axis=1, keepdims=True)
    peak = np.argmin(np.where(tied, np.abs(k_all - (bins - 1) / 2.0), np.inf), axis=1)  # (n,)

    k = peak[:, None] + np.arange(-window, window + 1)  # (n, 2 window + 1)
    valid = (k >= 0) & (k < bins)
    a = np.take_along_axis(x, np.clip(k, 0, bins - 1), axis=1)
    a = np.where(valid, np.maximum(a, 0.0), 0.0)
    # scale by the peak first so huge activations cannot overflow the weighted sums
    top = a.max(axis=1, keepdims=True)
    hill = np.divide(a, top, out=np.zeros_like(a), where=top > 0)
    mass = hill.sum(axis=1)
    empty = mass == 0
    centre = np.where(empty, peak, (hill * k).sum(axis=1) / np.where(empty, 1.0, mass))

    position = _invert_centroid(k.astype(np.float64), valid, centre, sigma, bins - 1)
    return np.where(empty, peak.astype(np.float64), position)


def _model_centroid(
    k: FloatArray, valid: npt.NDArray[np.bool_], mu: FloatArray, sigma: float
) -> tuple[FloatArray, FloatArray]:
    """Centre of mass and variance, over each row's window ``k``, of a clean hill centred at ``mu``.

    Exponents are shifted by their row maximum before ``exp`` so a hill centred far from its
    window still has finite, non-zero weights.
    """
    e = np.where(valid, -((k - mu[:, None]) ** 2) / (2.0 * sigma**2), -np.inf)
    w = np.exp(e - e.max(axis=1, keepdims=True))
    total = w.sum(axis=1)
    c = (w * k).sum(axis=1) / total
    var = (w * (k - c[:, None]) ** 2).sum(axis=1) / total
    return c, var


def _invert_centroid(
    k: FloatArray, valid: npt.NDArray[np.bool_], target: FloatArray, sigma: float, top: float
) -> FloatArray:
    """Per row, the ``mu`` in ``[0, top]`` whose clean hill has centre of mass ``target`` in ``k``.

    The window's weights form an exponential family in ``mu`` (``w_k ~ exp(k mu / sigma**2)``
    times a factor free of ``mu``), so ``d centroid / d mu = variance / sigma**2 > 0``: the
    centroid rises strictly with ``mu`` and that derivative gives exact Newton steps. Steps that
    leave the bracket known to hold the root fall back to bisection, so it always converges. A
    target beyond what ``mu`` in ``[0, top]`` can reach (noisy outputs) gets the nearer end.
    """
    mu = np.clip(target, 0.0, top)
    # targets out of reach first: then every remaining row has its root strictly inside [0, top]
    c_lo, _ = _model_centroid(k, valid, np.zeros_like(target), sigma)
    c_hi, _ = _model_centroid(k, valid, np.full_like(target, top), sigma)
    mu[target <= c_lo] = 0.0
    mu[target >= c_hi] = top
    todo = np.flatnonzero((target > c_lo) & (target < c_hi))
    lo, hi = np.zeros(todo.size), np.full(todo.size, top)
    for _ in range(_MAX_ITER):
        if todo.size == 0:
            break
        m, t = mu[todo], target[todo]
        c, var = _model_centroid(k[todo], valid[todo], m, sigma)
        f = c - t
        lo, hi = np.where(f < 0, m, lo), np.where(f > 0, m, hi)
        with np.errstate(divide="ignore", invalid="ignore"):
            newton = m - f * sigma**2 / var
        inside = (newton > lo) & (newton < hi)  # False for NaN/inf steps too
        done = (np.abs(f) <= _XTOL) | (hi - lo <= _XTOL)
        mu[todo] = np.where(done, m, np.where(inside, newton, 0.5 * (lo + hi)))
        todo, lo, hi = todo[~done], lo[~done], hi[~done]
    return mu


# --- conversions and checks ----------------------------------------------------------------------


def _check_bins(bins: int) -> int:
    if isinstance(bins, bool) or not isinstance(bins, (int, np.integer)) or bins < 2:
        raise SpecError(f"a steering layer needs a whole number of units >= 2, got {bins!r}")
    return int(bins)


def _check_sigma(sigma: float) -> float:
    if isinstance(sigma, bool) or not isinstance(sigma, (int, float, np.floating, np.integer)):
        raise SpecError(f"sigma must be a number of units, got {sigma!r}")
    if not (math.isfinite(sigma) and sigma > 0):
        raise SpecError(f"sigma (hill width in units) must be positive and finite, got {sigma!r}")
    return float(sigma)


def _numpy(x: Values | torch.Tensor, name: str) -> FloatArray:
    """``x`` as float64 numpy, finite; raises :class:`DataError` naming ``name`` otherwise."""
    try:
        if isinstance(x, torch.Tensor):
            a = x.detach().to(device="cpu", dtype=torch.float64).numpy()
        else:
            a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise DataError(f"expected numbers, got {type(x).__name__}: {e}", array=name) from None
    if not np.all(np.isfinite(a)):
        bad = a[~np.isfinite(a)].ravel()[0]
        raise DataError(f"values must be finite, got {bad}", array=name)
    return a


def _directions(x: Values | torch.Tensor, name: str) -> FloatArray:
    """``x`` as directions: finite, within [-1, 1] up to ``TOLERANCE`` (then clipped)."""
    d = _numpy(x, name)
    outside = np.abs(d) > 1.0 + TOLERANCE
    if outside.any():
        raise DataError(
            f"a direction lies in [-1, 1] (-1 hard left, 0 straight, +1 hard right), "
            f"got {d[outside].ravel()[0]:g}",
            array=name,
        )
    return np.clip(d, -1.0, 1.0)


def _position(d: FloatArray, bins: int) -> FloatArray:
    """Fractional unit index of directions ``d``: -1 -> 0, +1 -> bins - 1."""
    return (d + 1.0) / 2.0 * (bins - 1)


def _number(a: FloatArray) -> FloatArray | float:
    """A result of shape ``()`` as a Python float, any other as the array itself."""
    return float(a) if a.ndim == 0 else a


def _tensor(result: npt.NDArray[np.generic], like: torch.Tensor) -> torch.Tensor:
    """``result`` as a tensor on ``like``'s device.

    Float results take ``like``'s dtype when it is a float tensor, else torch's default dtype;
    integer results stay int64.
    """
    t = torch.from_numpy(np.array(result, order="C"))  # a copy; keeps shape () unlike ascontiguous
    if t.is_floating_point():
        t = t.to(like.dtype if like.is_floating_point() else torch.get_default_dtype())
    return t.to(like.device)
