"""The built-in default job's data and settings (small enough for seconds on a laptop)."""

from __future__ import annotations

from mammoth_core.data.dataset import Dataset
from mammoth_core.data.edges import make_edges
from mammoth_core.train import TrainConfig

__all__ = ["DEMO_HIDDEN", "QUICK_HIDDEN", "demo_config", "demo_data"]

DEMO_HIDDEN = (1, 2, 3, 4, 6, 8, 12)
QUICK_HIDDEN = (1, 2, 4, 8)


def demo_data() -> Dataset:
    """The thesis's artificial edge images: 900 training, 900 distinct test exemplars."""
    return make_edges(900, 900, seed=0)


def demo_config(quick: bool = False) -> TrainConfig:
    # The edge task learns slowly at the thesis's 0.002 (see train.py's convention); 0.1 with
    # momentum 0.5 was the best of the rates tried (0.02-0.2, momentum 0.5/0.9) within 2000 epochs.
    return TrainConfig(
        max_epochs=600 if quick else 2000,
        learning_rate=0.1,
        momentum=0.5,
        patience=150 if quick else 400,
    )
