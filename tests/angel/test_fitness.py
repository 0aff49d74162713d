"""Fitness routines: the built-ins, and third-party ones through the ``angel.fitness`` entry points."""

from __future__ import annotations

import importlib.metadata

import numpy as np
import pytest
import torch

from angel import fitness
from angel.descriptor import loads
from angel.exceptions import DescriptorError, UsageError
from mammoth_core import steering


def hit_rate(outputs: np.ndarray, targets: np.ndarray) -> float:
    """Percent of exemplars whose largest output is right (higher is better)."""
    return 100.0 * float(np.mean(np.argmax(outputs, 1) == np.argmax(targets, 1)))


HIT_RATE = fitness.FitnessRoutine("ignored", hit_rate, "hits", "%", lower_is_better=False)


def test_sse():
    y = np.array([[0.0, 1.0], [0.5, 0.5]])
    t = np.array([[1.0, 1.0], [0.0, 0.0]])
    assert fitness.get("sse")(y, t) == pytest.approx(1.0 + 0.25 + 0.25)
    assert fitness.get("sse")(torch.tensor(y), torch.tensor(t)) == pytest.approx(1.5)


def test_steering_deviation_decodes_both_sides():
    d_out, d_target = np.array([-1.0, 0.0, 0.3]), np.array([1.0, 0.0, 0.1])
    value = fitness.get("steering_deviation")(steering.encode(d_out), steering.encode(d_target))
    assert value == pytest.approx(np.mean(np.abs(d_out - d_target)) / 2 * 100, abs=1e-4)  # 100, 0, 10 -> 36.67


def test_classification_error():
    one = fitness.get("classification_error")
    assert one(np.array([[0.2], [0.7], [0.6]]), np.array([[0.0], [1.0], [0.0]])) == pytest.approx(100 / 3)
    many = np.array([[0.1, 0.8, 0.1], [0.9, 0.0, 0.1]])
    assert one(many, np.array([[0, 1, 0], [0, 0, 1]])) == pytest.approx(50.0)


def test_shape_mismatch_is_a_usage_error():
    with pytest.raises(UsageError, match="differ in shape"):
        fitness.get("sse")(np.zeros((3, 2)), np.zeros((3, 1)))
    with pytest.raises(UsageError, match="unknown fitness routine 'nope'"):
        fitness.get("nope")


@pytest.fixture
def plugin(monkeypatch: pytest.MonkeyPatch):
    eps = [
        importlib.metadata.EntryPoint("hit_rate", "tests.angel.test_fitness:HIT_RATE", fitness.ENTRY_POINT_GROUP),
        importlib.metadata.EntryPoint("plain_fn", "tests.angel.test_fitness:hit_rate", fitness.ENTRY_POINT_GROUP),
        importlib.metadata.EntryPoint("broken", "tests.angel.no_such_module:x", fitness.ENTRY_POINT_GROUP),
        importlib.metadata.EntryPoint("sse", "tests.angel.test_fitness:hit_rate", fitness.ENTRY_POINT_GROUP),
    ]
    monkeypatch.setattr(fitness, "_entry_points", lambda: eps)


def test_third_party_routines_through_entry_points(plugin):
    assert fitness.names() == ("sse", "steering_deviation", "classification_error", "broken", "hit_rate", "plain_fn")
    routine = fitness.get("hit_rate")
    assert routine.name == "hit_rate" and not routine.lower_is_better
    assert routine.score(75.0) == -75.0
    assert fitness.get("plain_fn")(np.eye(3), np.eye(3)) == 100.0
    assert fitness.get("sse") is fitness.BUILTIN["sse"]  # built-ins cannot be overridden
    with pytest.raises(UsageError, match="failed to load"):
        fitness.get("broken")
    assert fitness.evaluate(["sse", "hit_rate"], np.eye(2), np.eye(2)) == {"sse": 0.0, "hit_rate": 100.0}


DESC = """
data: {e: {generate: {scenario: edges}}}
stages: {s: {kind: plain, data: e, hidden: 2, fitness: [sse, {name}]}}
"""


def test_descriptors_may_name_installed_routines(plugin):
    loads(DESC.replace("{name}", "hit_rate"))
    with pytest.raises(DescriptorError, match="unknown fitness routine 'hit_rat'"):
        loads(DESC.replace("{name}", "hit_rat"))


def test_steering_deviation_needs_several_outputs():
    with pytest.raises(DescriptorError, match="steering_deviation needs at least 2 outputs"):
        loads(DESC.replace("{name}", "steering_deviation"))
