"""Closed-loop driving: metrics, reference policies, and a trained net that beats drive-straight."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mammoth_core.exceptions import SpecError
from mammoth_core.sim.data import make_dataset
from mammoth_core.sim.driving import IODA, drive, function_policy, mlp_policy, straight_policy
from mammoth_core.spec import MLPSpec
from mammoth_core.state import NetJob, TrainConfig
from mammoth_core.train import train


def test_ioda_as_policy_is_the_reference():
    r = drive(IODA, "conflicting_random", cycles=1000, seed=0, vehicles=10)
    assert r.cycles == 1000 and r.deviation.shape == (100, 10)
    assert r.mean_deviation == 0.0
    assert r.collision_rate < 0.005
    assert 3.0 < r.mean_min_distance < 20.0  # the thesis's IODA: 9.1 m


def test_drive_straight_deviates_and_collides():
    ioda = drive(IODA, "conflicting_site2", cycles=1600, seed=1)
    straight = drive(straight_policy(), "conflicting_site2", cycles=1600, seed=1)
    assert np.all(straight.direction == 0.0)
    assert straight.mean_deviation > 5.0
    assert straight.collisions >= 5 > ioda.collisions
    assert straight.mean_min_distance < ioda.mean_min_distance
    z = straight.z_test(ioda)
    assert z.n1 == z.n2 == 1600 and z.z > 2.576 and z.significant()
    # a collision is counted once when it starts, however long it lasts
    assert straight.collisions == int(straight.onset.sum()) <= int(straight.colliding.sum())
    road = drive(straight_policy(), "road_obstacles", cycles=800, seed=0)
    assert road.off_road_rate > 0.3 and road.mean_deviation > 10.0


def test_metrics_without_obstacles_and_determinism():
    a = drive(straight_policy(), "fenn_road", cycles=200, seed=5, vehicles=4)
    b = drive(straight_policy(), "fenn_road", cycles=200, seed=5, vehicles=4)
    assert math.isnan(a.mean_min_distance) and a.collisions == 0
    np.testing.assert_array_equal(a.x, b.x)
    assert a.summary()["cycles"] == 200


def test_a_policy_sees_the_images():
    """A hand-written policy that steers away from whichever half of the range image is nearer
    drives Site 2 with fewer collisions than drive-straight: the images carry the obstacles."""

    def away(inputs: np.ndarray) -> np.ndarray:
        nearness = 1.0 - inputs[:, :1024].reshape(-1, 16, 64)[:, :6]  # the far rows
        left, right = nearness[:, :, :32].sum(axis=(1, 2)), nearness[:, :, 32:].sum(axis=(1, 2))
        return np.asarray(np.clip(2.0 * (left - right), -1.0, 1.0))

    smart = drive(function_policy(away), "fenn_dirt", cycles=1600, seed=2)
    straight = drive(straight_policy(), "fenn_dirt", cycles=1600, seed=2)
    assert smart.collisions < straight.collisions


def test_mlp_policy_checks_its_inputs():
    w = [torch.zeros(4, 1024), torch.zeros(11, 4)]
    b = [torch.zeros(4), torch.zeros(11)]
    with pytest.raises(SpecError, match="1024"):
        mlp_policy(w, b, ["sigmoid", "sigmoid"])
    range_fenn = mlp_policy(w, b, ["sigmoid", "sigmoid"], modalities=("range",))
    out = range_fenn(np.zeros((3, 1924), np.float32))
    assert tuple(out.shape) == (3, 11)


def test_a_briefly_trained_net_beats_drive_straight():
    """1924-6-11 on Site 2 data, trained with the engine (which centres its inputs by default and
    folds the centring into the first-layer biases of ``best_model``): it drives from raw images."""
    data = make_dataset("conflicting_site2", exemplars=300, seed=0)
    job = NetJob("mono", MLPSpec((1924, 6, 11)), seed=1,
                 config=TrainConfig(max_epochs=600, learning_rate=0.1, eval_every=20))
    state = train([job], data)[0]
    w, b = state.best_model()
    assert state.best_test_error < 0.8 * state.test_error[0]
    net = drive(mlp_policy(w, b, state.spec.activations), "conflicting_site2", 1600, seed=1)
    straight = drive(straight_policy(), "conflicting_site2", 1600, seed=1)
    assert net.mean_deviation < straight.mean_deviation
    assert net.collisions < straight.collisions
    assert net.z_test(straight).z < -2.576  # significantly less deviation at the 1% level
