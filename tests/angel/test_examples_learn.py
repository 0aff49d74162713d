"""Every shipped descriptor must learn: its best net beats the constant predictor of its training
targets (the mean target, the best a net that learned nothing can do) on the test set, by a wide
margin. Trained in this process, as each descriptor is shipped (same data, architectures, learning
rates, epochs), and driven the way the NetMaker drives a run: the descriptor's
:class:`StagedChooser` proposes, the :class:`Maker` makes, :class:`DataService` builds each net's
data set (a Task Net's from its FeNN winners' hidden activations), results go back into the
:class:`History` with the fitness routines the NetMaker computes, and the chooser proposes again.

The margin is the test error of the best net as a fraction of the constant predictor's, both
summed squared errors over the test set (``ratio`` below; a net that learned nothing sits at ~1):

* :data:`WIDE` (0.3) for the edge detectors, which learn almost perfectly (measured 0.04).
* :data:`STEERING` (0.6) for the nets with the 11-unit Gaussian steering code: they do not go
  much lower, however trained. ``angel/experiment.py``'s tuned sweeps on 1000 + 1000 exemplars
  bottom out at 327 of 819 (0.40) for the monolith, 282 of 826 (0.34) for the range FeNN, 291 of
  824 (0.35) for the colour FeNN and 261 of 819 (0.32) for the Task Net; measured here 0.32-0.50.
* Per stage for ``own_npz.yaml``'s 64 + 64 noisy exemplars (see its test).

Each test names what it trains; where a stage proposes more than this file can afford, it trains
a deterministic subset and says which. Each test's docstring gives the ratios measured, and a run
with ``-s`` prints them.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import cast

import pytest
import torch

from angel.descriptor import load
from angel.exceptions import StoreError
from angel.fitness import evaluate
from angel.netmaker._base import ChoiceResult, History, NetChoice
from angel.netmaker._staged import StagedChooser
from angel.netmaker.data import DataService
from angel.netmaker.maker import MadeNet, Maker
from angel.outcomes import OK, Ending
from mammoth_core.mlp import forward
from mammoth_core.state import NetState
from mammoth_core.train import train

DESCRIPTORS = Path(__file__).resolve().parents[2] / "descriptors"
EXAMPLES = DESCRIPTORS / "examples"
DEMO = DESCRIPTORS / "demo"

WIDE = 0.3
"""Best test error at most this fraction of the constant predictor's: the default margin."""
STEERING = 0.6
"""The margin for 11-unit steering codes, whose best nets sit at 0.3-0.5 (see the module docstring)."""
STEERING_WHY = ("11-unit Gaussian steering codes: tuned sweeps in angel/experiment.py bottom out at 0.32-0.40 "
                "of the constant predictor, so the limit is 0.6, not 0.3")
NOISY = ("tiny_sensors.npz is 64 + 64 noisy exemplars: a far wider sweep bottoms out at 0.74 (sonar), "
         "0.82 (camera), 0.58 (all inputs), so each stage's limit sits above its floor")


@pytest.fixture(autouse=True)
def one_thread() -> Iterator[None]:
    """Tiny nets train several times faster on one thread than on two (measured: the edge sweep
    1.1 s against 7.6 s), and the file's time stays steady when another suite shares the cores.
    The results are the same."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


class Run:
    """One descriptor's run in this process, as the NetMaker drives it.

    ``finals`` plays the Monitor's part: the final states of this run's nets, which
    :class:`DataService` asks for to harvest a Task Net's inputs from its FeNN winners. Results
    reach the chooser as the coordinator tells them (sse: the selection error, for a net that
    finished or stopped: on the validation set where its data has one, else the test error) with
    the stage's other fitness routines computed from the net's best weights over that same set,
    as the NetMaker does before the chooser may rank them.
    """

    RUN_ID = "learns"

    def __init__(self, path: Path, tmp: Path) -> None:
        self.loaded = load(path)
        self.chooser = StagedChooser(self.loaded)
        self.maker = Maker(self.loaded)
        self.states: dict[str, NetState] = {}
        self.data = DataService(tmp, self.finals)
        self.history = History()
        self.ratios: dict[str, float] = {}  # stage -> its best net's test error / the constant predictor's

    def finals(self, run_id: str, net_ids: tuple[str, ...]) -> dict[str, NetState]:
        if run_id != self.RUN_ID:
            return {}  # an earlier run's FeNN: no such run here
        return {i: self.states[i] for i in net_ids if i in self.states}

    def propose(self) -> list[NetChoice]:
        """The chooser's next nets (all it will propose now), now chosen."""
        new = self.chooser.propose(self.history, 100_000)
        self.history = self.history.with_chosen(new)
        return new

    def train(self, choices: Iterable[NetChoice]) -> None:
        """Train these chosen nets, one data set at a time, and tell the chooser how they did."""
        groups: dict[tuple[object, ...], list[MadeNet]] = {}
        for m in self.maker.make_all(choices):
            groups.setdefault((m.data.key, m.features), []).append(m)
        results = []
        for made in groups.values():
            data = self.data.job_data(made[0], self.RUN_ID)
            prior = data.train_targets.mean(0)  # the constant predictor: the training targets' mean
            constants = {"sse": float(((data.test_targets - prior) ** 2).sum()),  # its error in either loss
                         "cross_entropy": float(-(data.test_targets * prior.clamp_min(1e-12).log()).sum())}
            for m, s in zip(made, train([m.job for m in made], data)):
                constant = constants[m.job.config.loss]
                self.states[m.net_id] = s
                status = cast(Ending, s.status.value)
                fitness: dict[str, float] = {}
                if status in OK:
                    fitness["sse"] = s.selection_error
                    others = [f for f in m.fitness if f != "sse"]
                    if others:
                        w, b = s.best_model()
                        x, t = ((data.validation_inputs, data.validation_targets)
                                if data.validation_inputs is not None and data.validation_targets is not None
                                else (data.test_inputs, data.test_targets))
                        y = forward(w, b, s.spec.activations, x).numpy()
                        fitness.update(evaluate(others, y, t.numpy()))
                    ratio = s.best_test_error / constant
                    self.ratios[m.stage] = min(self.ratios.get(m.stage, ratio), ratio)
                results.append(ChoiceResult(m.choice, status=status, fitness=fitness, best_epoch=s.best_epoch,
                                            epochs=s.epoch))
        self.history = self.history.with_results(results)

    def run(self) -> None:
        """Propose and train until the chooser proposes nothing more: the whole run."""
        while new := self.propose():
            self.train(new)

    def check(self, limits: dict[str, float], why: str = "") -> None:
        """Each named stage's best net within its limit (and every stage named); ``why``: the
        reason for a limit other than :data:`WIDE`, for the failure message."""
        assert sorted(self.ratios) == sorted(limits), f"stages trained: {sorted(self.ratios)}"
        print("  ".join(f"{stage} {self.ratios[stage]:.3f}" for stage in limits))
        failed = {stage: round(self.ratios[stage], 3) for stage, limit in limits.items()
                  if not self.ratios[stage] < limit}
        assert not failed, (f"best test error as a fraction of the constant predictor's: {failed}, over the "
                            f"limits {limits}{f' ({why})' if why else ''}: learned too little")


def test_the_minimal_example_learns(tmp_path: Path) -> None:
    """``minimal.yaml``: its 3 nets (edges 49-{2,4,8}-1). Measured 0.068."""
    run = Run(EXAMPLES / "minimal.yaml", tmp_path)
    run.run()
    assert len(run.history) == 3
    run.check({"edges": WIDE})


def test_the_pruned_example_learns(tmp_path: Path) -> None:
    """``pruned.yaml``: its 36 nets (edges 49-{1..12}-1 x 3 repeats), each to the end here (the
    pruner is the Monitor's: tests/system/test_farm.py prunes on a real farm)."""
    run = Run(EXAMPLES / "pruned.yaml", tmp_path)
    assert run.loaded.stage("edges").pruner.kind == "asha"
    run.run()
    assert len(run.history) == 36
    run.check({"edges": WIDE})


def test_the_quick_demo_learns(tmp_path: Path) -> None:
    """``demo/edges.yaml`` (``angel demo --quick``): all 10 nets (49-{1,2,4,8,12}-1 x 2 repeats).
    Measured 0.04."""
    run = Run(DEMO / "edges.yaml", tmp_path)
    run.run()
    assert len(run.history) == 10
    run.check({"edge_fenn": WIDE})


def test_the_digits_example_learns_and_is_picked_on_its_validation_set(tmp_path: Path) -> None:
    """``digits.yaml``: 12 sgd and 12 adam nets of 64-H-10 on SSE, and 18 of 64-H-10 with relu,
    softmax and cross-entropy, Adam on mini-batches with weight decay, on the handwritten digits, a
    fifth of the training half set aside to validate. Each stage's net picked on validation
    accuracy reaches at least 95% on the untouched test half (measured: sgd 96.8%, adam 96.2%,
    cross_entropy 97.3%; scikit-learn's MLPClassifier on the same split: 97.0-97.3%,
    bench/digits.py); the cross-entropy stage's at least 96.5%."""
    run = Run(EXAMPLES / "digits.yaml", tmp_path)
    run.run()
    assert len(run.history) == 42
    run.check({"sgd": WIDE, "adam": WIDE, "cross_entropy": WIDE})
    for stage in ("sgd", "adam", "cross_entropy"):
        picked = min((r for r in run.history.results.values() if r.choice.stage == stage),
                     key=lambda r: (r.fitness.get("classification_error", 1.0), r.fitness.get("sse", 1e9)))
        made = run.maker.make(picked.choice)
        s = run.states[made.net_id]
        data = run.data.job_data(made, run.RUN_ID)
        assert data.n_validation == 179 and data.n_test == 901
        w, b = s.best_model()
        y = forward(w, b, s.spec.activations, data.test_inputs)
        accuracy = float((y.argmax(1) == data.test_targets.argmax(1)).float().mean())
        print(f"{stage}: {made.net_id} test accuracy {accuracy:.4f}")
        assert accuracy >= (0.965 if stage == "cross_entropy" else 0.95), (stage, accuracy)
        if stage == "cross_entropy":  # a softmax: each output row a distribution over the 10 digits
            assert torch.allclose(y.sum(1), torch.ones(len(y)), atol=1e-5)


def test_the_own_npz_example_learns(tmp_path: Path) -> None:
    """``own_npz.yaml``, the whole run: both FeNN sweeps (32 + 12 nets), the Task Net on their
    winners' hidden activations (16 of its 2 combinations x 3 sizes x 2 rates x 2 repeats, its
    random chooser's 8 samples), and the monolith's 4 genetic generations (24 nets).

    ``tiny_sensors.npz`` is 64 + 64 exemplars of mostly noise, so no net comes near ``WIDE``: a
    sweep far wider than the descriptor's (2-16 hidden units, rates 0.05-2, 3000 epochs, no early
    stop) reaches no lower than 0.74 on sonar alone, 0.82 on camera alone and 0.58 on all 40
    inputs. The shipped settings reach those floors (measured: sonar_fenn 0.709, camera_fenn
    0.824, monolith 0.580) and the Task Net goes below them (0.439): the limits keep a margin over
    each floor and are still far from 1.
    """
    run = Run(EXAMPLES / "own_npz.yaml", tmp_path)
    run.run()
    assert len(run.history) == 32 + 12 + 16 + 24
    run.check({"sonar_fenn": 0.85, "camera_fenn": 0.9, "task": 0.6, "monolith": 0.7}, NOISY)


@pytest.mark.slow
def test_the_genetic_example_learns(tmp_path: Path) -> None:
    """``genetic.yaml``: from its first generation (the chooser's first proposal: 12 points x 2
    repeats, all 1924 inputs on 1000 + 1000 exemplars for up to 3000 epochs) the first repeat of
    each point whose first hidden layer has at most 8 units: 1924-4-5-11 at 0.01 with momentum 0.5
    and 0.9, 1924-7-11 at 0.001 / 0.9. The whole search (8 generations, 192 nets, up to 64 + 5
    hidden units) takes far too long here; these three cover both layer layouts and the largest
    and smallest learning rates. Measured 0.410 (all 24: 0.376)."""
    run = Run(EXAMPLES / "genetic.yaml", tmp_path)
    first = run.propose()
    assert len(first) == 12 * 2
    picked = [c for c in first if c.repeat == 0 and c.layers[1] <= 8]
    assert sorted((c.architecture, c.learning_rate, c.momentum) for c in picked) == [
        ("1924-4-5-11", 0.01, 0.5), ("1924-4-5-11", 0.01, 0.9), ("1924-7-11", 0.001, 0.9)]
    run.train(picked)
    run.check({"monolith": STEERING}, STEERING_WHY)


@pytest.mark.slow
def test_the_reuse_fenn_example_learns_what_can_train_here(tmp_path: Path) -> None:
    """``reuse_fenn.yaml``: its colour FeNN sweep, all 36 nets (900-{1..12}-11 x 3 repeats).

    Its Task Net is not trained: it reads a FeNN reused from run ``additive-2024-05-01``, which
    does not exist here, so its data cannot be harvested -- checked below: once the colour FeNN
    sweep is done the Task Net is proposed, and making its data fails for want of the reused net's
    weights. (With a stand-in 1024-7-11 range FeNN trained on ``fenn_dirt`` its shipped settings,
    0.002 for 1000 epochs, measured 0.507.)

    The colour FeNN learned nothing at the thesis's default rate, 0.002 (measured 0.991 after its
    800 epochs); the descriptor now sets 0.02: measured 0.352 (0.01 for 2000 epochs: 0.353).
    """
    run = Run(EXAMPLES / "reuse_fenn.yaml", tmp_path)
    colour = run.propose()
    assert len(colour) == 36 and {c.stage for c in colour} == {"colour_fenn"}
    run.train(colour)
    run.check({"colour_fenn": STEERING}, STEERING_WHY)
    task = run.propose()
    assert task and {c.stage for c in task} == {"task"}
    assert {w.source for w in task[0].winners} == {"run:additive-2024-05-01", "colour_fenn"}
    with pytest.raises(StoreError, match="has no final state"):
        run.data.job_data(run.maker.make(task[0]), run.RUN_ID)


@pytest.mark.slow
def test_the_demo_learns(tmp_path: Path) -> None:
    """``demo/conflicting.yaml`` (``angel demo``), the whole run: the monolith sweep on raw range +
    colour (8 nets of 1924-{2,4,6,8}-11), the range and colour FeNN sweeps on their own worlds (8
    nets each), then the Task Net sweep on the FeNN winners' hidden activations over the Site 2 data
    (6 nets). Measured: monolith 0.495, range_fenn 0.319, colour_fenn 0.413, task 0.401."""
    run = Run(DEMO / "conflicting.yaml", tmp_path)
    run.run()
    assert len(run.history) == 8 + 8 + 8 + 6
    task = run.history.for_stage("task")
    assert {w.source for w in task[0].winners} == {"range_fenn", "colour_fenn"}
    run.check({"monolith": STEERING, "range_fenn": STEERING, "colour_fenn": STEERING, "task": STEERING},
              STEERING_WHY)

