"""Kinematics: one metre per cycle, 11 steering choices as curvatures, a toroidal world."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mammoth_core import steering
from mammoth_core.sim.vehicle import NAVLAB, Poses, advance
from tests.mammoth_core.sim.helpers import pose


def test_straight_and_turns():
    p = advance(pose(10, 10, 0.0), np.array([0.0]), 100.0)
    assert (p.x[0], p.y[0], p.heading[0]) == pytest.approx((11.0, 10.0, 0.0))
    right = advance(pose(10, 10, 0.0), np.array([1.0]), 100.0)
    left = advance(pose(10, 10, 0.0), np.array([-1.0]), 100.0)
    assert right.heading[0] == pytest.approx(-1.0 / NAVLAB.min_turn_radius)  # clockwise
    assert left.heading[0] == pytest.approx(1.0 / NAVLAB.min_turn_radius)
    assert right.y[0] < 10 < left.y[0]
    assert math.hypot(right.x[0] - 10, right.y[0] - 10) == pytest.approx(1.0, abs=1e-3)


def test_a_hard_turn_is_a_circle_of_the_minimum_radius():
    p = pose(50, 50, 0.5)
    steps = 2 * math.pi * NAVLAB.min_turn_radius / NAVLAB.step
    for _ in range(round(steps)):
        p = advance(p, np.array([steering.from_bin(0)]), 100.0)
    # 47 one-metre arcs of a 7.5 m circle come back within the fraction of a step left over
    assert math.hypot(p.x[0] - 50, p.y[0] - 50) < abs(steps - round(steps)) * NAVLAB.step + 1e-6


def test_positions_wrap_round_the_torus():
    p = advance(Poses(np.array([99.6, 0.2]), np.array([50.0, 0.3]),
                      np.array([0.0, -math.pi / 2])), np.zeros(2), 100.0)
    np.testing.assert_allclose(p.x, [0.6, 0.2], atol=1e-9)
    np.testing.assert_allclose(p.y, [50.0, 99.3], atol=1e-9)
