"""The world's three maps, the feature rules, the torus."""

from __future__ import annotations

from typing import Literal

import numpy as np
import pytest

from mammoth_core.exceptions import SpecError
from mammoth_core.sim.scenarios import FIT_GAP, SCENARIOS, place_mounds
from mammoth_core.sim.world import (
    KIND_CODES,
    VEGETATION_GREEN,
    Block,
    Mound,
    Pit,
    Road,
    World,
    WorldSpec,
    build_world,
    obstacles_of,
    wrap_delta,
)


def at(world: World, layer: Literal["elevation", "visual"], x: float, y: float) -> float:
    return float(world.sample(layer, np.array([x]), np.array([y]))[0])


def test_dirt_is_felt_and_seen_vegetation_only_seen():
    w = build_world(WorldSpec((Mound(30, 30, kind="dirt"), Mound(70, 70, kind="vegetation")),
                              texture=0.0))
    assert at(w, "elevation", 30, 30) == pytest.approx(1.0, abs=0.05)
    assert at(w, "visual", 30, 30) == pytest.approx(1.0, abs=0.05)
    assert at(w, "elevation", 70, 70) == 0.0  # the wheels do not feel vegetation
    assert at(w, "visual", 70, 70) == pytest.approx(1.0, abs=0.05)  # the sensors see it
    # dirt is ground-coloured, vegetation green
    ix = w.cell_index(np.array([30.0, 70.0, 10.0]), np.array([30.0, 70.0, 10.0]))
    rgb = w.colour.reshape(-1, 3)[ix]
    np.testing.assert_allclose(rgb[0], rgb[2], atol=1e-6)
    np.testing.assert_allclose(rgb[1], VEGETATION_GREEN, atol=1e-6)
    assert int(w.kind_at(np.array([30.0]), np.array([30.0]))[0]) == KIND_CODES["dirt"]
    assert int(w.kind_at(np.array([70.0]), np.array([70.0]))[0]) == KIND_CODES["vegetation"]


def test_blocks_pits_and_roads():
    road = Road(axis="ns", offset=20.0, amplitude=0.0, width=6.0)
    w = build_world(WorldSpec((road, Block(60, 60, 2, 2, 1.5), Pit(80, 20, 3, 2)), texture=0.0))
    assert at(w, "elevation", 60, 60) == pytest.approx(1.5)
    assert at(w, "elevation", 80, 20) == pytest.approx(-2.0)
    ix = w.cell_index(np.array([20.0, 22.0, 30.0]), np.array([50.0, 50.0, 50.0]))
    rgb = w.colour.reshape(-1, 3)[ix]
    np.testing.assert_allclose(rgb[0], road.line_colour, atol=1e-6)  # the centre line
    np.testing.assert_allclose(rgb[1], road.colour, atol=1e-6)  # the road
    np.testing.assert_allclose(rgb[2], w.spec.ground_colour, atol=1e-6)  # beside it
    assert at(w, "elevation", 20, 50) == 0.0  # a road is a surface only
    assert w.road == road


def test_features_wrap_round_the_torus():
    w = build_world(WorldSpec((Mound(99.8, 0.1, radius=1.0),), texture=0.0))
    # the mound's centre is in the corner cell; its body spills over all four edges
    for x, y in ((0.6, 0.1), (99.0, 0.1), (99.8, 99.4), (0.3, 99.7)):
        assert at(w, "elevation", x, y) > 0.2, (x, y)
    assert at(w, "elevation", 50, 50) == 0.0
    d = w.distance_to(np.array([0.8]), np.array([0.1]), {"dirt"})
    assert d[0] == pytest.approx(0.0, abs=1e-9)  # 1 m from the centre, the short way round
    np.testing.assert_allclose(wrap_delta(np.array([99.0, -99.0, 49.0]), 100.0), [-1, 1, 49])


def test_distance_to_boxes_and_discs():
    w = build_world(WorldSpec((Block(50, 50, 4, 2, 1), Mound(20, 20, radius=1.5))))
    d = w.distance_to(np.array([55.0, 50.0, 50.0, 23.0]), np.array([50.0, 54.0, 50.0, 20.0]),
                      {"block", "dirt"})
    np.testing.assert_allclose(d, [3.0, 3.0, -1.0, 1.5])
    assert np.isinf(w.distance_to(np.array([1.0]), np.array([1.0]), {"pit"})).all()


def test_build_is_deterministic_and_texture_seeded():
    spec = SCENARIOS["conflicting_site2"].world_spec(np.random.default_rng(0))
    a, b = build_world(spec), build_world(spec)
    np.testing.assert_array_equal(a.colour, b.colour)
    np.testing.assert_array_equal(a.visual, b.visual)
    other = build_world(WorldSpec(spec.features, seed=spec.seed + 1))
    assert not np.array_equal(a.colour, other.colour)


def test_world_size_must_be_whole_cells():
    with pytest.raises(SpecError):
        WorldSpec(size=100.1, resolution=0.25)
    with pytest.raises(SpecError):
        WorldSpec((Road(), Road(axis="ew")))  # two roads to follow


def test_random_layouts_leave_room_for_the_vehicle():
    rng = np.random.default_rng(3)
    placed: list[tuple[float, float, float]] = []
    discs = place_mounds(rng, 50, (0, 0, 100, 100), placed, FIT_GAP, (0.9, 1.1))
    p = np.asarray(discs)
    dx = wrap_delta(p[:, None, 0] - p[None, :, 0], 100.0)
    dy = wrap_delta(p[:, None, 1] - p[None, :, 1], 100.0)
    gap = np.hypot(dx, dy) - p[:, None, 2] - p[None, :, 2]
    np.fill_diagonal(gap, np.inf)
    assert len(discs) == 50 and gap.min() >= FIT_GAP
    # so in the scenarios whose IODA avoids everything, every gap fits the vehicle
    for name in ("additive", "fenn_dirt", "fenn_vegetation"):
        ob = obstacles_of(SCENARIOS[name].world_spec(np.random.default_rng(1)))
        dx = wrap_delta(ob.x[:, None] - ob.x[None, :], 100.0)
        dy = wrap_delta(ob.y[:, None] - ob.y[None, :], 100.0)
        gap = np.hypot(dx, dy) - ob.radius[:, None] - ob.radius[None, :]
        np.fill_diagonal(gap, np.inf)
        assert gap.min() >= FIT_GAP, name
