"""A stage with a validation set, through a real farm: the Trainer selects on it, the store keeps
its curve, the results and the report rank on it and report the test error at the epoch it picked."""

from __future__ import annotations

import math
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from angel import events as E
from angel.report import build_report, read_run
from tests.system.test_farm import Farm, _assert_complete, farms  # noqa: F401

pytestmark = [pytest.mark.system, pytest.mark.timeout(300)]


def test_a_run_with_a_validation_set_selects_and_reports_on_it_and_adam_trains_as_in_one_process(
        tmp_path: Path, farms: list[Farm]) -> None:  # noqa: F811
    """One farm, two runs (a farm's start is most of such a test's time)."""
    farm = Farm(tmp_path / "farm", 1)
    farms.append(farm)
    _validation_run(tmp_path, farm)
    _adam_run(tmp_path, farm)
    _rules_run(tmp_path, farm)


def _descriptor(tmp_path: Path, name: str, repeats: int, train: str) -> Path:
    """One plain stage of 49-2-1 and 49-6-1 nets on the edge images, a quarter of training validating."""
    desc = tmp_path / f"{name}.yaml"
    desc.write_text(textwrap.dedent(f"""\
        name: {name}
        data:
          edges: {{generate: {{scenario: edges, exemplars: 200, seed: 3}}}}
        stages:
          edges:
            kind: plain
            data: edges
            hidden: [2, 6]
            repeats: {repeats}
            validation: 0.25
            train: {train}
        """))
    return desc


def _validation_run(tmp_path: Path, farm: Farm) -> None:
    run = farm.submit(_descriptor(tmp_path, "val", 2, "{max_epochs: 300, learning_rate: 0.3, eval_every: 5}"))
    farm.wait(run)
    _assert_complete(farm.store, run, 4)
    table = farm.store.fitness(run)
    results = {r.net_id: r for e in farm.store.replay(run) if isinstance(e, E.NetFinished) for r in e.results}
    for net_id, r in results.items():
        curve = table.curve(net_id)
        assert curve.selected_on == "validation" and curve.validation_error is not None
        evaluated = ~np.isnan(curve.validation_error)
        assert int(evaluated.sum()) == 61  # epochs 0, 5, ..., 300: with the test set
        assert np.array_equal(evaluated, ~np.isnan(curve.test_error))
        epoch, val = curve.selection()  # type: ignore[misc]
        assert r.best_epoch == epoch and r.best_validation_error == pytest.approx(val, rel=1e-6)
        assert r.best_test_error == pytest.approx(float(curve.test_error[epoch]), rel=1e-6)
        assert math.isfinite(r.best_test_error or math.nan)
    (best,) = build_report(read_run(farm.store, run)).best
    assert best.selected_on == "validation" and best.best is not None
    top = results[best.best.net_id]
    assert best.best.best_validation_error == pytest.approx(min(r.best_validation_error or math.inf
                                                                for r in results.values()), rel=1e-6)
    assert best.best.best_test_error == pytest.approx(top.best_test_error, rel=1e-6)


def _run_and_train_here(cache: Path, farm: Farm, desc: Path, nets: int, routines: list[str] | None = None
                        ) -> tuple[str, dict[str, Any]]:
    """The descriptor's run on the farm, complete; and its nets as this process trains them."""
    from angel.descriptor import load
    from angel.netmaker import History, Maker, StagedChooser
    from angel.netmaker.data import DataService
    from mammoth_core.train import train

    run = farm.submit(desc)
    farm.wait(run)
    _assert_complete(farm.store, run, nets)
    loaded = load(desc)
    made = Maker(loaded).make_all(StagedChooser(loaded).propose(History(), 100))
    data = DataService(cache, lambda r, i: {}).job_data(made[0], run)
    return run, {s.net_id: s for s in train([m.job for m in made], data, routines=routines or ())}


def _adam_run(tmp_path: Path, farm: Farm) -> None:
    """The optimizer travels with the nets to the Trainer: the farm's curves are the library's."""
    desc = _descriptor(tmp_path, "adam", 1, "{max_epochs: 200, learning_rate: 0.01, optimizer: adam, eval_every: 5}")
    run, local = _run_and_train_here(tmp_path / "nm", farm, desc, 2)
    table = farm.store.fitness(run)
    for net_id, s in local.items():
        curve = table.curve(net_id)
        assert s.job.config.optimizer == "adam"
        np.testing.assert_allclose(curve.train_error, s.train_error, rtol=1e-5)
        assert curve.train_error[-1] < 0.9 * curve.train_error[0]  # it learns


def _rules_run(tmp_path: Path, farm: Farm) -> None:
    """Cross-entropy on softmax outputs, Adam on mini-batches, weight decay and a cosine schedule on
    the digits: the rules travel with the nets, the farm's curves are the library's (the
    classification error's as well as the errors), and a result counts each mini-batch update as a
    weight adjustment."""
    npz = Path(__file__).resolve().parents[2] / "descriptors" / "examples" / "digits.npz"  # in the data root
    desc = tmp_path / "rules.yaml"
    desc.write_text(textwrap.dedent(f"""\
        name: rules
        data:
          digits: {{path: {npz}}}
        stages:
          digits:
            kind: plain
            data: digits
            hidden: [8, 16]
            validation: 0.2
            activations: {{hidden: relu}}
            train: {{max_epochs: 30, learning_rate: 0.003, optimizer: adam, loss: cross_entropy, batch: 64,
                    weight_decay: 0.01, schedule: cosine, eval_every: 5}}
            fitness: [classification_error]
        """))
    run, local = _run_and_train_here(tmp_path / "nm2", farm, desc, 2, routines=["classification_error"])
    table = farm.store.fitness(run)
    results = {r.net_id: r for e in farm.store.replay(run) if isinstance(e, E.NetFinished) for r in e.results}
    for net_id, s in local.items():
        assert s.job.config.updates_per_epoch == 12  # 717 training exemplars in batches of 64
        curve = table.curve(net_id)
        np.testing.assert_allclose(curve.train_error, s.train_error, rtol=1e-5)
        assert curve.train_error[-1] < 0.3 * curve.train_error[0]  # cross-entropy falls from ~ln 10 a digit
        assert results[net_id].weight_adjustments == s.spec.connections * 30 * 12
        assert int(curve.weight_adjustments[-1]) == s.spec.connections * 30 * 12
        # the Trainer followed the stage's routine as a curve on both held-out sets (every 5th epoch)
        for split in ("validation", "test"):
            got = curve.routine("classification_error", split)
            assert got is not None and int(np.isfinite(got).sum()) == 7  # epochs 0, 5, ..., 30
            np.testing.assert_allclose(got, s.curves[f"classification_error:{split}"], rtol=1e-5, equal_nan=True)
        assert got[-1] < 50.0  # it learns to tell the digits apart
    shown = farm.nets(run)  # angel status: each net's latest classification error, as its Trainer sent it
    assert all(set(getattr(n, "fitness") or {}) == {"classification_error"} for n in shown.values()), shown
    (stage,) = build_report(read_run(farm.store, run)).best
    assert stage.best is not None and stage.best.best_epoch is not None
    assert stage.best.weight_adjustments_to_peak == stage.best.connections * stage.best.best_epoch * 12
    assert set(stage.by_routine) == {"classification_error"} and stage.best.curves  # each pick carries its curves
