"""The UCI handwritten digits as a :class:`~mammoth_core.data.dataset.Dataset`, from scikit-learn's
bundled copy (1,797 8x8 images of the digits 0-9; E. Alpaydin and C. Kaynak, UCI Machine Learning
Repository, CC BY 4.0).

:func:`digits_dataset` splits them half and half into training and test, stratified by class and
seeded; pixels (0-16) are scaled to [0, 1]; targets are one-hot over the ten classes. It needs
scikit-learn (``pip install scikit-learn``); the example ``descriptors/examples/digits.npz`` was
made with it (``angel data digits``).
"""

from __future__ import annotations

import numpy as np

import mammoth_core._numerics  # noqa: F401  (denormals flushed before torch starts its threads)
import torch

from mammoth_core.data.dataset import Dataset
from mammoth_core.data.modality import Modality
from mammoth_core.exceptions import DataError

__all__ = ["digits_dataset"]


def digits_dataset(seed: int = 0) -> Dataset:
    """The digits, half of each class for training (the smaller half where a class is odd) and the
    rest for testing, drawn by ``seed``."""
    try:
        from sklearn.datasets import load_digits  # type: ignore[import-untyped]
    except ImportError:
        raise DataError("the digits come from scikit-learn's bundled copy: pip install scikit-learn",
                        source="sklearn.datasets.load_digits") from None
    x, y = load_digits(return_X_y=True)
    rng = np.random.default_rng(seed)
    train_rows, test_rows = [], []
    for c in range(10):
        rows = rng.permutation(np.flatnonzero(y == c))
        half = len(rows) // 2
        train_rows.append(rows[:half])
        test_rows.append(rows[half:])
    tr, te = np.sort(np.concatenate(train_rows)), np.sort(np.concatenate(test_rows))
    inputs = torch.from_numpy((x / 16.0).astype(np.float32))
    targets = torch.zeros(len(y), 10)
    targets[torch.arange(len(y)), torch.from_numpy(y)] = 1.0
    return Dataset(inputs[tr], targets[tr], inputs[te], targets[te], name="digits", source="sklearn digits",
                   modalities=(Modality("pixels", 64, (8, 8)),), metadata={"split_seed": seed})
