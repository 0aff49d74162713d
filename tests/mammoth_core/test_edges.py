"""The built-in edge images: shape, recipe counts, labelling geometry, determinism, learnability."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mammoth_core.data import Dataset, make_edges
from mammoth_core.data.edges import (
    FAR_MIN,
    MIN_CONTRAST,
    NEAR_MAX,
    draw_edges,
    edge_counts,
)
from mammoth_core.exceptions import DataError


@pytest.fixture(scope="module")
def ds() -> Dataset:
    return make_edges()


@pytest.fixture(scope="module")
def sample():
    return draw_edges(1200, np.random.default_rng(7))


def _centre_contrast(images: np.ndarray, size: int = 7, plus: bool = False) -> np.ndarray:
    """max - min over the centre pixel's 3x3 neighbourhood (or just it and its 4 neighbours)."""
    c = size // 2
    nb = images.reshape(-1, size, size)[:, c - 1 : c + 2, c - 1 : c + 2].reshape(len(images), -1)
    if plus:
        nb = nb[:, [1, 3, 4, 5, 7]]
    return nb.max(axis=1) - nb.min(axis=1)


def test_shape_dtype_range_and_identity(ds):
    assert ds.train_inputs.shape == (900, 49) and ds.test_inputs.shape == (900, 49)
    assert ds.train_targets.shape == (900, 1) and ds.test_targets.shape == (900, 1)
    for t in (ds.train_inputs, ds.train_targets, ds.test_inputs, ds.test_targets):
        assert t.dtype == torch.float32
        assert float(t.min()) >= 0.0 and float(t.max()) <= 1.0
    assert set(ds.train_targets.unique().tolist()) == {0.0, 1.0}
    assert ds.name == "edges" and ds.source == "builtin:edges(seed=0)"
    assert [(m.name, m.width) for m in ds.modalities] == [("retina", 49)]
    assert ds.metadata["seed"] == 0 and ds.metadata["recipe"]["noise"] == 0.04


def test_other_sizes():
    d = make_edges(n_train=10, n_test=5, seed=3, size=9)
    assert d.train_inputs.shape == (10, 81) and d.modalities[0].width == 81
    assert d.metadata["recipe"]["far_max"] == 3.5


def test_deterministic_and_seed_sensitive(ds):
    again = make_edges()
    assert torch.equal(again.train_inputs, ds.train_inputs)
    assert torch.equal(again.test_targets, ds.test_targets)
    assert again.content_hash() == ds.content_hash()
    assert make_edges(seed=1).content_hash() != ds.content_hash()
    assert make_edges(noise=0.0).content_hash() != ds.content_hash()


def test_make_edges_is_draw_edges_on_spawned_streams():
    d = make_edges(n_train=20, n_test=30, seed=5)
    train_ss, test_ss = np.random.SeedSequence(5).spawn(2)
    train = draw_edges(20, np.random.default_rng(train_ss))
    test = draw_edges(30, np.random.default_rng(test_ss))
    assert np.array_equal(d.train_inputs.numpy(), train.images)
    assert np.array_equal(d.test_targets.numpy()[:, 0], test.targets)


def test_train_and_test_distinct(ds):
    train = {r.tobytes() for r in ds.train_inputs.numpy()}
    assert not any(r.tobytes() in train for r in ds.test_inputs.numpy())


@pytest.mark.parametrize(
    ("n", "expected"),
    [
        (900, {"blank": 225, "line_near": 225, "line_far": 113, "step_near": 225, "step_far": 112}),
        (8, {"blank": 2, "line_near": 2, "line_far": 1, "step_near": 2, "step_far": 1}),
        (12, {"blank": 3, "line_near": 3, "line_far": 2, "step_near": 3, "step_far": 1}),
    ],
)
def test_exact_recipe_counts(n, expected):
    assert edge_counts(n) == expected
    d = make_edges(n_train=n, n_test=n, seed=2)
    for split in ("train", "test"):
        meta = d.metadata[split]
        assert meta["blank"] == expected["blank"]
        assert meta["line"] == expected["line_near"] + expected["line_far"]
        assert meta["step"] == expected["step_near"] + expected["step_far"]
        assert meta["near"] == expected["line_near"] + expected["step_near"]
        assert meta["far"] == expected["line_far"] + expected["step_far"]
        assert meta["positive_fraction"] == pytest.approx(0.5)
    assert float(d.train_targets.mean()) == pytest.approx(0.5)


@pytest.mark.parametrize("n", range(0, 40))
def test_counts_sum_and_stay_within_one_of_expectation(n):
    counts = edge_counts(n)
    assert sum(counts.values()) == n
    fractions = (0.25, 0.25, 0.125, 0.25, 0.125)
    assert all(abs(k - n * f) < 1 for k, f in zip(counts.values(), fractions))


def test_drawn_parameters_follow_the_recipe(sample):
    edge = sample.kind != 0
    assert np.array_equal(sample.targets == 1.0, sample.near)
    assert not sample.near[~edge].any()
    assert np.all(sample.offset[edge & sample.near] <= NEAR_MAX)
    far = sample.offset[edge & ~sample.near]
    assert np.all(far >= FAR_MIN) and np.all(far <= 2.5)
    assert np.all(np.abs(sample.foreground - sample.background)[edge] >= MIN_CONTRAST)
    assert np.array_equal(sample.foreground[~edge], sample.background[~edge])
    theta = sample.theta[edge]  # any orientation: every quadrant is used
    assert len(np.unique(np.floor(theta / (np.pi / 2)))) == 4


def test_blank_images_have_only_noise(sample):
    blank = sample.kind == 0
    spread = sample.images[blank].max(axis=1) - sample.images[blank].min(axis=1)
    # each pixel is within 4% of the background, so the spread is at most 8% of it
    assert np.all(spread <= 2 * 0.04 * sample.background[blank] + 1e-6)
    flat = draw_edges(50, np.random.default_rng(0), noise=0.0)
    assert np.all(np.ptp(flat.images[flat.kind == 0], axis=1) == 0.0)


def test_noise_is_relative_and_bounded():
    rng_a, rng_b = np.random.default_rng(4), np.random.default_rng(4)
    clean = draw_edges(200, rng_a, noise=0.0)
    noisy = draw_edges(200, rng_b, noise=0.04)  # same draws up to the noise, which comes last
    assert np.array_equal(clean.kind, noisy.kind)
    unclipped = clean.images < 1 / 1.04
    diff = np.abs(noisy.images - clean.images)[unclipped]
    assert np.all(diff <= 0.04 * clean.images[unclipped] + 1e-6)
    assert diff.max() > 0.02


def test_labels_match_centre_contrast(sample):
    """Near edges show strong contrast around the centre pixel; far edges and blanks do not."""
    cc = _centre_contrast(sample.images)
    plus = _centre_contrast(sample.images, plus=True)
    edge = sample.kind != 0
    near, far = edge & sample.near, edge & ~sample.near
    assert cc[near].min() > 0.1  # a near edge always crosses the 3x3 neighbourhood
    assert np.median(cc[near]) > 0.3
    # A far edge never reaches the centre pixel or its 4 neighbours: there is only noise there.
    assert plus[far].max() < 0.1
    assert cc[far & (sample.kind == 2)].max() < 0.1  # a far step leaves the whole 3x3 uniform
    assert np.median(cc[far]) < 0.1  # (a thin far line at a diagonal may graze its corners)
    assert cc[sample.kind == 0].max() < 0.1
    # every edge image, far or near, has a visible edge somewhere on the retina
    assert np.ptp(sample.images[edge], axis=1).min() > 0.1


def test_linear_model_fails_but_small_mlp_learns(ds):
    """Not linearly solvable (either polarity, any angle) but easy for a 49-16-1 net."""
    threads = torch.get_num_threads()
    # Tiny products run several times faster on one thread (after LAPACK, two threads thrash).
    torch.set_num_threads(1)
    try:
        linear_err, mlp_err = _linear_and_mlp_test_errors(ds)
    finally:
        torch.set_num_threads(threads)
    assert linear_err > 0.35  # measured 0.47 for seed 0; 0.45-0.54 over seeds 0-4: chance
    assert mlp_err < 0.15  # measured 0.013


def _linear_and_mlp_test_errors(ds: Dataset) -> tuple[float, float]:
    """Test error of least squares, and of a 49-16-1 tanh net after 300 full-batch GD steps.

    The net is trained with plain autograd and momentum (torch.optim's first import alone costs
    most of a second).
    """
    x, y = ds.train_inputs, ds.train_targets
    xt, yt = ds.test_inputs, ds.test_targets
    ones = lambda a: torch.cat([a, torch.ones(len(a), 1)], dim=1)  # noqa: E731
    w = torch.linalg.lstsq(ones(x), y).solution
    linear_err = float(((ones(xt) @ w > 0.5).float() != yt).float().mean())

    g = torch.Generator().manual_seed(0)
    w1 = (torch.randn(49, 16, generator=g) / 7).requires_grad_()
    b1 = torch.zeros(16, requires_grad=True)
    w2 = (torch.randn(16, 1, generator=g) / 4).requires_grad_()
    b2 = torch.zeros(1, requires_grad=True)
    params = [w1, b1, w2, b2]
    velocity = [torch.zeros_like(p) for p in params]
    mean = x.mean(dim=0)

    def logits(a: torch.Tensor) -> torch.Tensor:
        return torch.tanh((a - mean) @ w1 + b1) @ w2 + b2  # (batch, 16) -> (batch, 1)

    for _ in range(300):
        loss = torch.nn.functional.binary_cross_entropy_with_logits(logits(x), y)
        grads = torch.autograd.grad(loss, params)
        with torch.no_grad():
            for p, grad, vel in zip(params, grads, velocity):
                vel.mul_(0.9).add_(grad)
                p.sub_(0.5 * vel)
    with torch.no_grad():
        mlp_err = float(((logits(xt) > 0).float() != yt).float().mean())
    return linear_err, mlp_err


@pytest.mark.parametrize(
    "kwargs",
    [{"n_train": 0}, {"n_test": 0}, {"size": 5}, {"size": 8}, {"noise": -0.1}, {"noise": 1.0}],
)
def test_bad_arguments_raise_data_error(kwargs):
    with pytest.raises(DataError):
        make_edges(**kwargs)
