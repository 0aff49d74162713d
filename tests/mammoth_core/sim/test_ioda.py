"""The IODA teacher: who it is repelled by, its rate limit, its road following, its blind spot."""

from __future__ import annotations

import numpy as np
import pytest

from mammoth_core import steering
from mammoth_core.sim.driving import IODA, drive
from mammoth_core.sim.fleet import world_of
from mammoth_core.sim.ioda import IODAConfig, Repulsors, ioda_step, oda_direction
from mammoth_core.sim.scenarios import SCENARIOS
from mammoth_core.sim.vehicle import Poses, advance, footprint_hits
from mammoth_core.sim.world import Block, Feature, Mound, Pit, WorldSpec, build_world, obstacles_of
from tests.mammoth_core.sim.helpers import ahead_of, pose

X0, Y0 = 40.0, 50.0


def repulsors(spec: WorldSpec, avoid: frozenset[str], vehicles: int = 1) -> Repulsors:
    ob = obstacles_of(spec)
    sel = ob.mask(avoid)
    return Repulsors.shared(ob.x[sel], ob.y[sel], vehicles)


def push(name: str, feature: Feature) -> float:
    """The ODA's direction in scenario ``name`` with ``feature`` alone in the world."""
    sc = SCENARIOS[name]
    spec = WorldSpec((feature,))
    return float(oda_direction(pose(X0, Y0), repulsors(spec, sc.avoid), 100.0, None, sc.ioda)[0])


def right_of_path(kind: str) -> Feature:
    """A feature of ``kind`` 8 m ahead, 1 m right of the vehicle's path."""
    x, y = ahead_of(X0, Y0, 8.0, 1.0)
    if kind == "block":
        return Block(x, y)
    if kind == "pit":
        return Pit(x, y, radius=1.5)
    return Mound(x, y, kind="dirt" if kind == "dirt" else "vegetation")


@pytest.mark.parametrize(("name", "avoided", "ignored"), [
    ("conflicting_site2", ["dirt"], ["vegetation"]),
    ("conflicting_random", ["dirt"], ["vegetation"]),
    ("additive", ["dirt", "vegetation"], []),
    ("fenn_dirt", ["dirt"], ["vegetation"]),
    ("fenn_vegetation", ["vegetation"], ["dirt"]),
    ("fenn_obstacles", ["block"], ["dirt", "vegetation"]),
    ("road_obstacles", ["block", "pit"], ["dirt", "vegetation"]),
    ("road_coloured", ["block", "pit"], ["vegetation"]),
])
def test_repelled_by_the_scenarios_obstacles_only(name, avoided, ignored):
    for kind in avoided:
        assert push(name, right_of_path(kind)) < -0.3, kind  # obstacle on the right: turn left
    for kind in ignored:
        assert push(name, right_of_path(kind)) == 0.0, kind


def test_repulsion_is_mirror_symmetric_and_limited_to_the_field_of_view():
    cfg = IODAConfig()

    def direction(forward: float, right: float) -> float:
        x, y = ahead_of(X0, Y0, forward, right)
        rep = Repulsors.shared(np.array([x]), np.array([y]), 1)
        return float(oda_direction(pose(X0, Y0), rep, 100.0, None, cfg)[0])

    assert direction(8.0, 1.5) == pytest.approx(-direction(8.0, -1.5))
    assert direction(4.0, 1.0) < direction(12.0, 1.0) < 0  # nearer pushes harder
    assert direction(cfg.max_range + 1.0, 0.5) == 0.0  # beyond range
    assert direction(4.0, 6.0) == 0.0  # 56 deg to the side: outside the 40 deg half-field
    assert direction(-3.0, 0.5) == 0.0  # behind the front
    # the formula: lateral and euclidean inverses, linearly combined
    expected = cfg.lateral_gain / 2.0 + cfg.euclid_gain / np.hypot(10.0, 2.0)
    assert direction(10.0, 2.0) == pytest.approx(-expected)


def test_rate_limit_eases_into_a_hard_turn():
    x, y = ahead_of(X0, Y0, 5.0, 0.3)
    rep = Repulsors.shared(np.array([x]), np.array([y]), 1)
    assert oda_direction(pose(X0, Y0), rep, 100.0)[0] == -1.0
    prev = np.array([5])
    steps = []
    for _ in range(3):
        prev = ioda_step(pose(X0, Y0), prev, rep, 100.0)
        steps.append(int(prev[0]))
    assert steps == [3, 1, 0]  # two choices per cycle, from straight to hard left


def _drive_ioda(spec: WorldSpec, start: Poses, avoid: frozenset[str], cycles: int = 25
                ) -> tuple[bool, list[int]]:
    world = build_world(spec)
    rep = repulsors(spec, avoid, len(start))
    p, prev, hit, choices = start, np.array([5]), False, []
    for _ in range(cycles):
        prev = ioda_step(p, prev, rep, 100.0)
        choices.append(int(prev[0]))
        p = advance(p, np.asarray(steering.from_bin(prev), np.float64), 100.0)
        hit |= bool(footprint_hits(p, world, avoid)[0])
    return hit, choices


def test_two_obstacles_closer_than_the_vehicle_is_wide_defeat_the_ioda():
    """Figure 34: each mound pushes towards the other; the sum is straight into both."""
    avoid = frozenset({"dirt"})
    (lx, ly), (rx, ry) = ahead_of(X0, Y0, 12.0, -0.9), ahead_of(X0, Y0, 12.0, 0.9)
    pair = WorldSpec((Mound(lx, ly, radius=0.7), Mound(rx, ry, radius=0.7)))
    gap = 1.8 - 2 * 0.7
    assert gap < 2.2  # far narrower than the vehicle
    assert oda_direction(pose(X0, Y0), repulsors(pair, avoid), 100.0)[0] == 0.0
    hit, choices = _drive_ioda(pair, pose(X0, Y0), avoid)
    assert hit and set(choices) == {5}
    # either mound alone is avoided
    for mx, my in ((lx, ly), (rx, ry)):
        hit, choices = _drive_ioda(WorldSpec((Mound(mx, my, radius=0.7),)), pose(X0, Y0), avoid)
        assert not hit and set(choices) != {5}


def test_conflicting_ioda_drives_over_vegetation_and_around_dirt():
    result = drive(IODA, "conflicting_site2", cycles=2000, seed=0, vehicles=16)
    world = world_of(result.specs[0])
    poses = Poses(result.x.ravel(), result.y.ravel(), result.heading.ravel())
    over_vegetation = footprint_hits(poses, world, frozenset({"vegetation"}))
    assert over_vegetation.mean() > 0.01  # it runs vegetation over
    assert result.collisions <= 2  # but not dirt
    assert result.mean_deviation == 0.0


def test_ioda_follows_the_road_and_passes_the_blocks():
    road = drive(IODA, "fenn_road", cycles=1600, seed=0)
    assert road.off_road_rate == 0.0
    assert np.abs(road.teacher).max() > 0  # the road bends
    obstacles = drive(IODA, "road_obstacles", cycles=1600, seed=0)
    assert obstacles.off_road_rate < 0.01
    assert obstacles.collisions <= 2
