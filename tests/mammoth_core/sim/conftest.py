"""Shared fixtures for the simulator tests: small worlds described once per session."""

from __future__ import annotations

import pytest

from mammoth_core.sim.world import Mound, WorldSpec
from tests.mammoth_core.sim.helpers import ahead_of


@pytest.fixture(scope="session")
def flat_spec() -> WorldSpec:
    """Flat, untextured ground: images differ only where features are."""
    return WorldSpec((), relief=0.0, texture=0.0)


@pytest.fixture(scope="session")
def two_mounds_spec() -> WorldSpec:
    """A dirt mound 10 m ahead and 2.5 m left, and a vegetation mound 10 m ahead and 2.5 m
    right, of a vehicle at (40, 50) heading east."""
    dx, dy = ahead_of(40.0, 50.0, 10.0, -2.5)
    vx, vy = ahead_of(40.0, 50.0, 10.0, 2.5)
    return WorldSpec((Mound(dx, dy, kind="dirt"), Mound(vx, vy, kind="vegetation")),
                     texture=0.0)
