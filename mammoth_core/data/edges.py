"""The built-in artificial edge images of the thesis's "Neural Edge FeNN" (section 6.4.1.3).

Each exemplar is a small square retina (7x7 by default) flattened row-major, with one target:
1.0 if an edge passes near the centre pixel, 0.0 otherwise. The recipe, per split:

* 25% *blank*: a background of one random intensity and nothing else (target 0);
* 37.5% *line*: a straight line one pixel wide, of another intensity, over a background;
* 37.5% *step*: two patches of different intensities meeting along a straight line.

Of the line and step images two thirds are *near* (target 1) and one third *far* (target 0), so
about half of all exemplars are positive. Counts are exact (largest-remainder rounding of the five
cells blank, line-near, line-far, step-near, step-far) and shuffled, so small sets are balanced.

Geometry. Pixel ``(row, col)`` has its centre at ``(x, y) = (col - c, row - c)`` with
``c = (size - 1) / 2``, so the centre pixel's centre is the origin. An edge is the line
``{p : n(theta) . p = offset}`` with ``n(theta) = (cos theta, sin theta)``, ``theta`` uniform in
``[0, 2 pi)`` (any orientation and either polarity) and ``offset >= 0`` its distance from the
centre:

* **near**: ``offset`` uniform in ``[0, NEAR_MAX]`` = ``[0, 1]`` pixel -- the edge line passes
  within one pixel of the centre pixel's centre;
* **far**: ``offset`` uniform in ``[FAR_MIN, c - 0.5]`` = ``[2, 2.5]`` for 7x7 -- at least two
  pixels from the centre, and at least half a pixel inside the outermost pixel centres, so the
  edge always lies well within the retina (on 7x7, a far step's smaller patch covers at least
  about 5.5 pixels' area, a far line at least 4).

Pixels are rendered by 4x4 supersampling (area coverage of a pixel by the line band
``|n . p - offset| <= 0.5`` or by the half plane ``n . p > offset``), so lines between pixel
centres come out anti-aliased. Contrast: the two intensities of an edge image are uniform in
``[0, 1]`` subject to ``|a - b| >= MIN_CONTRAST`` = 0.25, far above the noise. Noise: each pixel's
noise-free intensity ``v`` becomes ``v * (1 + u)``, ``u`` uniform in ``[-noise, noise]`` (the
thesis's "up to 4% from the background intensity"), then clipped to ``[0, 1]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

import mammoth_core._numerics  # noqa: F401  (denormals flushed before torch starts its threads)
from mammoth_core.data.dataset import Dataset, Modality
from mammoth_core.exceptions import DataError

__all__ = ["KINDS", "EdgeImages", "draw_edges", "edge_counts", "make_edges"]

KINDS: tuple[str, ...] = ("blank", "line", "step")
"""Kind codes, in the order of :attr:`EdgeImages.kind`'s integer values."""

NEAR_MAX = 1.0  # pixels: an edge this close to the centre pixel's centre is an "edge" exemplar
FAR_MIN = 2.0  # pixels: an edge at least this far away is "no edge"
FAR_INSET = 0.5  # far edges stay this far inside the outermost pixel centres
MIN_CONTRAST = 0.25  # least intensity difference between line and background, or two patches
LINE_WIDTH = 1.0  # pixels
SUPERSAMPLE = 4  # per axis: pixel coverage is the mean over 4x4 sub-pixel samples

# The five cells of the recipe and their expected fractions: blank, line-near, line-far,
# step-near, step-far. Edges are 75% of images, split half line / half step, 2/3 near.
_CELL_NAMES: tuple[str, ...] = ("blank", "line_near", "line_far", "step_near", "step_far")
_CELLS: tuple[tuple[int, bool], ...] = ((0, False), (1, True), (1, False), (2, True), (2, False))
_FRACTIONS: tuple[float, ...] = (0.25, 0.25, 0.125, 0.25, 0.125)
_Floats = npt.NDArray[np.float64]


@dataclass(frozen=True)
class EdgeImages:
    """One split's images and how each was drawn.

    ``images`` ``(n, size*size)`` float32 in ``[0, 1]``, row-major; ``targets`` ``(n,)`` float32,
    1.0 exactly where ``near``; ``kind`` ``(n,)`` int indexing :data:`KINDS`; ``near`` ``(n,)``
    bool (always False for blanks); ``theta`` and ``offset`` ``(n,)`` the edge line (0 for
    blanks); ``background`` and ``foreground`` ``(n,)`` the two noise-free intensities, at least
    :data:`MIN_CONTRAST` apart (equal for blanks): a line's intensity is ``foreground``, and so is
    a step's side ``n . p > offset``.
    """

    images: npt.NDArray[np.float32]
    targets: npt.NDArray[np.float32]
    kind: npt.NDArray[np.int64]
    near: npt.NDArray[np.bool_]
    theta: npt.NDArray[np.float64]
    offset: npt.NDArray[np.float64]
    background: npt.NDArray[np.float64]
    foreground: npt.NDArray[np.float64]

    def summary(self) -> dict[str, int | float]:
        """Counts per kind and near/far, and the fraction of positive targets."""
        counts: dict[str, int | float] = {
            k: int((self.kind == i).sum()) for i, k in enumerate(KINDS)
        }
        edge = self.kind != 0
        counts["near"] = int((edge & self.near).sum())
        counts["far"] = int((edge & ~self.near).sum())
        counts["positive_fraction"] = float(self.targets.mean()) if len(self.targets) else 0.0
        return counts


def edge_counts(n: int) -> dict[str, int]:
    """Exact cell counts for ``n`` images: largest-remainder rounding of the recipe's fractions.

    Keys ``blank``, ``line_near``, ``line_far``, ``step_near``, ``step_far``; they sum to ``n`` and
    each is within 1 of its expectation. Ties go to the earlier cell in that order.
    """
    if n < 0:
        raise DataError(f"cannot draw {n} images", source="builtin:edges")
    quotas = [n * f for f in _FRACTIONS]
    counts = [int(np.floor(q)) for q in quotas]
    by_remainder = sorted(range(len(quotas)), key=lambda i: (-(quotas[i] - counts[i]), i))
    for i in by_remainder[: n - sum(counts)]:
        counts[i] += 1
    return dict(zip(_CELL_NAMES, counts))


def draw_edges(
    n: int, rng: np.random.Generator, *, size: int = 7, noise: float = 0.04
) -> EdgeImages:
    """Draw ``n`` edge images with exact recipe counts (see :func:`edge_counts`), shuffled.

    Deterministic given the generator's state; consumes it. See the module docstring for the
    geometry, contrast and noise.
    """
    _check_params(size, noise)
    counts = list(edge_counts(n).values())
    kind = np.concatenate([np.full(k, cell[0]) for k, cell in zip(counts, _CELLS)]).astype(np.int64)
    near = np.concatenate([np.full(k, cell[1]) for k, cell in zip(counts, _CELLS)]).astype(bool)
    order = rng.permutation(n)
    kind, near = kind[order], near[order]

    c = (size - 1) / 2
    theta = rng.uniform(0.0, 2 * np.pi, n)
    offset = np.where(near, rng.uniform(0.0, NEAR_MAX, n), rng.uniform(FAR_MIN, c - FAR_INSET, n))
    offset[kind == 0] = 0.0
    theta[kind == 0] = 0.0
    background = rng.uniform(0.0, 1.0, n)
    foreground = _other_intensity(background, rng.uniform(0.0, 1.0, n))
    foreground[kind == 0] = background[kind == 0]

    clean = _render(kind, theta, offset, background, foreground, size)  # (n, size*size)
    jitter = rng.uniform(-noise, noise, clean.shape)
    images = np.clip(clean * (1.0 + jitter), 0.0, 1.0).astype(np.float32)
    return EdgeImages(
        images=images, targets=near.astype(np.float32), kind=kind, near=near,
        theta=theta, offset=offset, background=background, foreground=foreground,
    )


def make_edges(
    n_train: int = 900, n_test: int = 900, seed: int = 0, size: int = 7, noise: float = 0.04
) -> Dataset:
    """The edge data set: ``size*size`` inputs (one ``retina`` modality), one 0/1 target.

    Deterministic given the arguments. Train and test come from two independent streams spawned
    from ``np.random.SeedSequence(seed)``, so the test set is distinct (continuous draws; the
    :class:`Dataset` checks it). ``metadata`` holds each split's :meth:`EdgeImages.summary`, the
    recipe parameters and the seed.
    """
    if n_train < 1 or n_test < 1:
        raise DataError(
            f"need at least one exemplar per split, got n_train={n_train}, n_test={n_test}",
            source=f"builtin:edges(seed={seed})",
        )
    train_rng, test_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    train = draw_edges(n_train, train_rng, size=size, noise=noise)
    test = draw_edges(n_test, test_rng, size=size, noise=noise)
    c = (size - 1) / 2
    return Dataset(
        train_inputs=torch.from_numpy(train.images),
        train_targets=torch.from_numpy(train.targets[:, None]),
        test_inputs=torch.from_numpy(test.images),
        test_targets=torch.from_numpy(test.targets[:, None]),
        name="edges",
        source=f"builtin:edges(seed={seed})",
        modalities=(Modality("retina", size * size, (size, size)),),
        metadata={
            "seed": seed,
            "recipe": {
                "size": size, "noise": noise, "near_max": NEAR_MAX, "far_min": FAR_MIN,
                "far_max": c - FAR_INSET, "min_contrast": MIN_CONTRAST, "line_width": LINE_WIDTH,
                "supersample": SUPERSAMPLE, "fractions": dict(zip(_CELL_NAMES, _FRACTIONS)),
            },
            "train": train.summary(),
            "test": test.summary(),
        },
    )


def _check_params(size: int, noise: float) -> None:
    if size < 7 or size % 2 == 0:
        # Far edges need FAR_MIN <= offset <= c - FAR_INSET, i.e. c >= 2.5; odd for a centre pixel.
        raise DataError(
            f"retina size must be odd and at least 7, got {size}", source="builtin:edges"
        )
    if not 0.0 <= noise < 1.0:
        raise DataError(f"noise must be in [0, 1), got {noise}", source="builtin:edges")


def _other_intensity(a: _Floats, u: _Floats) -> _Floats:
    """Map ``u`` uniform in [0, 1) to ``b`` uniform on ``{b in [0, 1] : |a - b| >= m}``.

    ``m`` is :data:`MIN_CONTRAST`; the set is never empty since ``m <= 0.5``.
    """
    below = np.maximum(a - MIN_CONTRAST, 0.0)  # length of [0, a - m]
    above = np.maximum(1.0 - MIN_CONTRAST - a, 0.0)  # length of [a + m, 1]
    t = u * (below + above)
    out: np.ndarray = np.where(t < below, t, a + MIN_CONTRAST + (t - below))
    return out


def _render(
    kind: npt.NDArray[np.int64], theta: _Floats, offset: _Floats,
    background: _Floats, foreground: _Floats, size: int,
) -> _Floats:
    """Noise-free images ``(n, size*size)``: background + (foreground - background) * coverage."""
    c = (size - 1) / 2
    sub = (np.arange(SUPERSAMPLE) + 0.5) / SUPERSAMPLE - 0.5  # sub-pixel offsets in (-0.5, 0.5)
    rows, cols = np.meshgrid(np.arange(size) - c, np.arange(size) - c, indexing="ij")
    sy, sx = np.meshgrid(sub, sub, indexing="ij")
    x = (cols.reshape(-1, 1) + sx.reshape(1, -1)).astype(np.float32)  # (pixels, samples)
    y = (rows.reshape(-1, 1) + sy.reshape(1, -1)).astype(np.float32)
    cos = np.cos(theta).astype(np.float32)[:, None, None]
    sin = np.sin(theta).astype(np.float32)[:, None, None]
    s = cos * x + sin * y - offset.astype(np.float32)[:, None, None]  # (n, pixels, samples)
    line = (np.abs(s) <= LINE_WIDTH / 2).mean(axis=2)
    step = (s > 0).mean(axis=2)
    coverage = np.where((kind == 1)[:, None], line, np.where((kind == 2)[:, None], step, 0.0))
    return background[:, None] + (foreground - background)[:, None] * coverage
