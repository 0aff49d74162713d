"""Small builders for the simulator tests."""

from __future__ import annotations

import numpy as np

from mammoth_core.sim.vehicle import NAVLAB, Poses


def pose(x: float, y: float, heading: float = 0.0) -> Poses:
    """One vehicle pose."""
    return Poses(np.array([x]), np.array([y]), np.array([heading]))


def ahead_of(x: float, y: float, forward: float, right: float = 0.0) -> tuple[float, float]:
    """The point ``forward`` metres ahead of the front centre of a vehicle at ``(x, y)`` heading
    east, ``right`` metres to its right."""
    return x + 0.5 * NAVLAB.length + forward, y - right
