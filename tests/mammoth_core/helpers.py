"""Small data sets and nets for the engine tests."""

from __future__ import annotations

import torch

from mammoth_core.data.dataset import Dataset
from mammoth_core.spec import MLPSpec
from mammoth_core.state import NetJob, TrainConfig


def teacher_data(n_in: int = 20, n_out: int = 5, n_train: int = 120, n_test: int = 100, seed: int = 0,
                 dtype: torch.dtype = torch.float32) -> Dataset:
    """A learnable regression task: targets from a random sigmoid teacher plus noise."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n_train + n_test, n_in, generator=g, dtype=torch.float64)
    w = torch.randn(n_in, n_out, generator=g, dtype=torch.float64)
    t = torch.sigmoid(x @ w - 1.0) + 0.05 * torch.randn(n_train + n_test, n_out, generator=g, dtype=torch.float64)
    x, t = x.to(dtype), t.to(dtype)
    return Dataset(x[:n_train], t[:n_train], x[n_train:], t[n_train:], name="teacher")


def sweep(n_in: int, n_out: int, hidden: list[int], seeds: int = 1, **cfg: object) -> list[NetJob]:
    config = TrainConfig(**cfg)  # type: ignore[arg-type]
    return [
        NetJob(f"h{h}-s{s}", MLPSpec((n_in, h, n_out)), seed=1000 * h + s, config=config)
        for h in hidden for s in range(seeds)
    ]
