"""A shipped example must learn: its best net beats the constant predictor of its training targets
(the mean target, the best a net that learned nothing can do) on the test set, by a wide margin.
Trained in this process, as the descriptor is shipped."""

from __future__ import annotations

from pathlib import Path

from angel.descriptor import loads
from angel.netmaker._base import History
from angel.netmaker._staged import StagedChooser
from angel.netmaker.data import DataService
from angel.netmaker.maker import Maker
from mammoth_core.train import train

EXAMPLES = Path(__file__).resolve().parents[2] / "descriptors" / "examples"


def test_the_minimal_example_learns(tmp_path: Path) -> None:
    path = EXAMPLES / "minimal.yaml"
    loaded = loads(path.read_text(), file=str(path))
    made = Maker(loaded).make_all(StagedChooser(loaded).propose(History(), 100))
    assert len(made) == 3
    data = DataService(tmp_path, lambda run, nets: {}).job_data(made[0], "minimal")
    states = train([m.job for m in made], data)
    constant = float(((data.test_targets - data.train_targets.mean(0)) ** 2).sum())
    best = min(s.best_test_error for s in states) / constant
    assert best < 0.3, f"the best net's test error is {best:.3f} of the constant predictor's: it learned too little"
