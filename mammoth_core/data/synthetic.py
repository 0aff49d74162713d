"""A fast, thesis-shaped synthetic steering task (until the driving simulator provides real ones).

Each exemplar is what a vehicle's sensors might see: a 16 x 64 range image (1024 inputs) and a
15 x 20 RGB image (3 x 300 inputs), 1924 inputs in all, as the thesis's Navlab II nets take. Up to
two mounds stand at random bearings and distances; they are closer than the ground in the range
image and greener than the ground in the colour image. The target steers away from them
(nearer and more central mounds push harder), encoded as the 11-unit Gaussian steering pattern.
Inputs are in [0, 1] with sensor noise, so nets must generalise rather than memorise.

It exists for benchmarks and tests that need the thesis's *shapes* (1024-H-11, 1924-H-11) with a
learnable signal; it makes no claim to be Malsim.
"""

from __future__ import annotations

import numpy as np
import torch

import mammoth_core._numerics  # noqa: F401  (denormals flushed before torch starts its threads)
from mammoth_core.data.dataset import Dataset, Modality
from mammoth_core.exceptions import DataError
from mammoth_core.steering import encode

__all__ = ["steering_blobs"]

RANGE_SHAPE = (16, 64)
COLOUR_SHAPE = (3, 15, 20)


def _exemplars(n: int, rng: np.random.Generator, noise: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    k = 2
    present = rng.random((n, k)) < np.array([0.75, 0.4])  # 0, 1 or 2 mounds
    bearing = rng.uniform(-1, 1, (n, k))
    dist = rng.uniform(0.25, 1.0, (n, k))
    half_width = 0.12 / dist  # angular half width shrinks with distance
    # range image: ground range grows towards the top rows; a mound caps it at its distance
    rows = np.linspace(1.0, 0.15, RANGE_SHAPE[0])[None, :, None]
    cols = np.linspace(-1, 1, RANGE_SHAPE[1])[None, None, :]
    rng_img = np.broadcast_to(rows, (n, *RANGE_SHAPE)).copy()
    ccols = np.linspace(-1, 1, COLOUR_SHAPE[2])[None, None, :]
    crows = np.linspace(0, 1, COLOUR_SHAPE[1])[None, :, None]
    green = np.zeros((n, *COLOUR_SHAPE[1:]))
    for i in range(k):
        on = present[:, i, None, None]
        hit = (np.abs(cols - bearing[:, i, None, None]) < half_width[:, i, None, None]) & on
        # a mound occupies the rows below its apparent height
        tall = rows >= (1.0 - 0.55 / dist[:, i, None, None]).clip(0.15, 1.0)
        rng_img = np.where(hit & tall, np.minimum(rng_img, dist[:, i, None, None]), rng_img)
        chit = (np.abs(ccols - bearing[:, i, None, None]) < half_width[:, i, None, None]) & on
        ctall = crows >= (0.45 - 0.3 * (1 - dist[:, i, None, None]))
        green = np.maximum(green, (chit & ctall) * (1.2 - dist[:, i, None, None]).clip(0, 1))
    colour = np.empty((n, *COLOUR_SHAPE))
    colour[:, 0] = 0.55 - 0.3 * green  # ground is brown; mounds are green
    colour[:, 1] = 0.40 + 0.35 * green
    colour[:, 2] = 0.25 + 0.05 * green
    rng_img += rng.normal(0, noise, rng_img.shape)
    colour += rng.normal(0, noise, colour.shape)
    push = (-np.sign(bearing) * (1.2 - np.abs(bearing)) * 0.35 / dist * present).sum(1)
    direction = np.clip(push, -1, 1)
    x = np.concatenate([rng_img.reshape(n, -1), colour.reshape(n, -1)], axis=1).clip(0, 1)
    return x.astype(np.float32), direction, present.sum(1)


def steering_blobs(
    n_train: int = 1000, n_test: int = 1000, inputs: int = 1924, seed: int = 0, noise: float = 0.05
) -> Dataset:
    """The synthetic steering task. ``inputs=1924`` gives range + colour, ``1024`` range only,
    ``900`` colour only."""
    if inputs not in (1924, 1024, 900):
        raise DataError(f"inputs must be 1924 (range+colour), 1024 (range) or 900 (colour), got {inputs}",
                        source="builtin:steering_blobs")
    train_rng, test_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    splits = []
    for n, rng in ((n_train, train_rng), (n_test, test_rng)):
        x, d, count = _exemplars(n, rng, noise)
        if inputs == 1024:
            x = x[:, :1024]
        elif inputs == 900:
            x = x[:, 1024:]
        splits.append((torch.from_numpy(np.ascontiguousarray(x)), torch.from_numpy(encode(d).astype(np.float32)), d, count))
    (xtr, ttr, dtr, ctr), (xte, tte, dte, cte) = splits
    range_, colour = Modality("range", 1024, RANGE_SHAPE), Modality("colour", 900, COLOUR_SHAPE)
    mods = {1924: (range_, colour), 1024: (range_,), 900: (colour,)}[inputs]
    return Dataset(
        xtr, ttr, xte, tte, name="steering_blobs", source=f"builtin:steering_blobs(seed={seed})",
        modalities=mods,
        metadata={"seed": seed, "noise": noise, "train_straight_fraction": float(np.mean(np.abs(dtr) < 0.1)),
                  "test_straight_fraction": float(np.mean(np.abs(dte) < 0.1))},
    )
