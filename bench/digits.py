"""The digits example (``descriptors/examples/digits.yaml``) in one process, against
scikit-learn's MLPClassifier on the same split.

    python bench/digits.py            # the example's two stages, then MLPClassifier (if installed)
    python bench/digits.py --json

Each stage's nets train as the NetMaker makes them (validation carved from the training half); a
stage's net is picked on validation accuracy (its ``winners`` routine), and its accuracy on the
untouched test half is the figure. MLPClassifier (its defaults: 100 hidden units, Adam,
cross-entropy; ``max_iter=2000``) trains on the whole training half and on the same training
exemplars without the validation fifth, three seeds each, in the same run. It runs only where
scikit-learn is installed (it is not a dependency). Nothing here asserts a result.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import torch

from angel.descriptor import load
from angel.fitness import evaluate
from angel.netmaker import ChoiceResult, History, Maker, StagedChooser
from angel.netmaker.data import DataService
from mammoth_core.data.dataset import Dataset
from mammoth_core.mlp import forward
from mammoth_core.state import NetState
from mammoth_core.train import train

EXAMPLE = Path(__file__).resolve().parents[1] / "descriptors" / "examples" / "digits.yaml"


def _accuracy(s: NetState, x: torch.Tensor, t: torch.Tensor) -> float:
    w, b = s.best_model()
    return float((forward(w, b, s.spec.activations, x).argmax(1) == t.argmax(1)).float().mean())


def angel_example(path: Path = EXAMPLE) -> tuple[dict[str, dict[str, Any]], Dataset, Dataset]:
    """Per stage: the picked net and its test accuracy, the stage's best test accuracy (for
    reference: a pick the test set made), seconds; and the data (with and without validation)."""
    loaded = load(path)
    chooser, maker = StagedChooser(loaded), Maker(loaded)
    out: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        service = DataService(Path(tmp), lambda r, i: {})
        h = History()
        while new := chooser.propose(h, 100_000):
            h = h.with_chosen(new)
            results = []
            by_stage: dict[str, list[Any]] = {}
            for m in maker.make_all(new):
                by_stage.setdefault(m.stage, []).append(m)
            for stage, made in by_stage.items():
                data = service.job_data(made[0], "bench")
                t0 = time.perf_counter()
                states = train([m.job for m in made], data)
                out.setdefault(stage, {"nets": 0, "seconds": 0.0, "picked": None, "best_test_accuracy": 0.0})
                out[stage]["seconds"] += time.perf_counter() - t0
                results += _results(made, states, data, out[stage])
            h = h.with_results(results)
        raw = service.raw(made[0].data)
    figures = {stage: {"nets": r["nets"], "seconds": r["seconds"], "picked": r["picked"][1],
                       "picked_best_epoch": r["picked"][3], "picked_test_accuracy": r["picked"][2],
                       "best_test_accuracy_any_net": r["best_test_accuracy"]} for stage, r in out.items()}
    return figures, raw, data


def _results(made: list[Any], states: list[NetState], data: Dataset, row: dict[str, Any]) -> list[ChoiceResult]:
    """What the chooser learns of these nets (as the NetMaker tells it: sse and accuracy on the
    validation set), and the stage's row updated with each net's test accuracy."""
    results = []
    for m, s in zip(made, states):
        assert data.validation_inputs is not None and data.validation_targets is not None
        w, b = s.best_model()
        y = forward(w, b, s.spec.activations, data.validation_inputs).numpy()
        fit = {"sse": s.selection_error, **evaluate(["classification_error"], y, data.validation_targets.numpy())}
        results.append(ChoiceResult(m.choice, status=s.status.value, fitness=fit,  # type: ignore[arg-type]
                                    best_epoch=s.best_epoch, epochs=s.epoch))
        row["nets"] += 1
        test = _accuracy(s, data.test_inputs, data.test_targets)
        row["best_test_accuracy"] = max(row["best_test_accuracy"], test)
        key = (fit["classification_error"], fit["sse"])
        if row["picked"] is None or key < row["picked"][0]:
            row["picked"] = (key, m.net_id, test, s.best_epoch)
    return results


def sklearn_baseline(whole: Dataset, carved: Dataset, seeds: int = 3) -> dict[str, Any] | None:
    try:
        from sklearn.exceptions import ConvergenceWarning  # type: ignore[import-untyped]
        from sklearn.neural_network import MLPClassifier  # type: ignore[import-untyped]
    except ImportError:
        return None
    out: dict[str, Any] = {}
    for name, ds in (("whole_training_half", whole), ("without_the_validation_fifth", carved)):
        x, y = ds.train_inputs.numpy(), ds.train_targets.numpy().argmax(1)
        xt, yt = ds.test_inputs.numpy(), ds.test_targets.numpy().argmax(1)
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            accs = [float(MLPClassifier(max_iter=2000, random_state=s).fit(x, y).score(xt, yt)) for s in range(seeds)]
        out[name] = {"test_accuracy": accs, "seconds": time.perf_counter() - t0}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--descriptor", type=Path, default=EXAMPLE, help="a variant of the example (same data)")
    ap.add_argument("--no-sklearn", action="store_true", help="skip the MLPClassifier baseline")
    args = ap.parse_args()
    torch.set_num_threads(1)  # small nets: one thread is faster (and the baseline is single-threaded too)
    figures, raw, carved = angel_example(args.descriptor)
    base = None if args.no_sklearn else sklearn_baseline(raw, carved)
    if args.json:
        print(json.dumps({"angel": figures, "sklearn_mlpclassifier": base}))
        return
    print(f"digits: {carved.n_train} training + {carved.n_validation} validation + {carved.n_test} test exemplars")
    for stage, f in figures.items():
        print(f"  {stage:5s} {f['nets']} nets in {f['seconds']:.1f} s: picked on validation {f['picked']} "
              f"(epoch {f['picked_best_epoch']}): test accuracy {f['picked_test_accuracy']:.4f} "
              f"(the best of any of its nets on test: {f['best_test_accuracy_any_net']:.4f})")
    if args.no_sklearn:
        return
    if base is None:
        print("  scikit-learn is not installed: no MLPClassifier baseline (pip install scikit-learn)")
        return
    for name, b in base.items():
        accs = ", ".join(f"{a:.4f}" for a in b["test_accuracy"])
        print(f"  MLPClassifier (100 hidden, adam, cross-entropy) on the {name.replace('_', ' ')}: {accs} "
              f"({b['seconds']:.1f} s)")


if __name__ == "__main__":
    main()
