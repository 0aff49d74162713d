"""The simulator's scenarios: the thesis's experiments and the FeNN training worlds.

A :class:`Scenario` says how to lay out its world (a function of a random generator returning a
:class:`~mammoth_core.sim.world.WorldSpec`), which feature kinds its IODA avoids (and the
collision and distance metrics count), whether the IODA follows a road, whether the layout is
redrawn every so many cycles, and how often the data-collecting driver makes a deliberate mistake
to record the recovery. :data:`SCENARIOS` holds one per name in
:data:`~mammoth_core.sim.names.SCENARIO_NAMES`; :func:`scenario` looks one up.

Layouts (all on the 100 m x 100 m torus):

* ``road_obstacles`` / ``road_coloured`` (7.5.1, 7.5.2, Figure 42): a paved road with a yellow
  centre line crossing the world north-south as one sine wave (amplitude 12 m, 7 m wide, ~110 m
  round, so 4000 cycles are ~36 traversals), a brown dirt road east-west, block obstacles A, B, C
  on the lanes (black; or blue, green, yellow from north to south), a black pit D beside a bend,
  and four grey blocks off-road. Grass ground. The IODA follows the right-hand lane and avoids
  blocks and the pit.
* ``additive`` (7.6.1): 24 dirt and 24 vegetation mounds at random, every gap wide enough for
  the vehicle; avoid both.
* ``conflicting_site2`` (7.6.2.3, Figure 44): Site 2 recreated — 24 dirt mounds on a jittered
  13 m lattice in the central 65 x 65 m, 24 vegetation mounds of the same size between lattice
  neighbours (so they lie in the paths and are run over); avoid dirt only. Fixed layout.
* ``conflicting_random`` (7.6.2.9): 20-50 dirt mounds anywhere, the vehicle fitting between
  them, plus as many vegetation mounds anywhere they do not overlap another mound; a new layout
  every 100-500 cycles; avoid dirt only.
* ``fenn_dirt`` / ``fenn_vegetation`` (7.6.2.5, Figure 45): 40 mounds of assorted sizes, dirt
  or green vegetation, the vehicle fitting between them; avoid them (the colour FeNN is trained
  to *avoid* vegetation — opposite to the conflicting task's wish, as in the thesis).
* ``fenn_road`` (7.5.1, Figure 43): the paved road alone on grass; follow it.
* ``fenn_obstacles`` (7.5.1, Figure 43): 30 blocks of assorted sizes, heights and shades; avoid.

Fixed layouts ignore the generator; the others draw a new layout from it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from mammoth_core.exceptions import SpecError
from mammoth_core.sim.ioda import IODAConfig
from mammoth_core.sim.names import SCENARIO_HELP, SCENARIO_NAMES
from mammoth_core.sim.vehicle import NAVLAB, Poses
from mammoth_core.sim.world import (
    BLOCK_BLACK,
    DIRT_BROWN,
    GRASS_GREEN,
    VEGETATION_GREEN,
    Block,
    Feature,
    FeatureKind,
    Mound,
    Pit,
    Road,
    WorldSpec,
    obstacle_distance,
    obstacles_of,
)

__all__ = [
    "Perturb",
    "Scenario",
    "SCENARIOS",
    "scenario",
    "start_poses",
    "place_mounds",
    "FIT_GAP",
    "SITE2_SEED",
]

Layout = Callable[[np.random.Generator], WorldSpec]

FIT_GAP = NAVLAB.width + 1.0
"""Edge-to-edge gap (metres) random layouts keep between obstacles: the vehicle plus 1 m."""
SITE2_SEED = 2
"""Seed of the fixed Site 2 and road layouts (so every data set and drive sees the same course)."""


@dataclass(frozen=True)
class Perturb:
    """Deliberate mistakes of the data-collecting driver (recording off), so the data hold
    recoveries (thesis 7.5.1): each cycle, with probability ``rate``, a vehicle steers a random
    turn of magnitude ``magnitude`` for ``cycles`` cycles (both ranges inclusive)."""

    rate: float = 0.02
    cycles: tuple[int, int] = (2, 5)
    magnitude: tuple[float, float] = (0.4, 1.0)


@dataclass(frozen=True)
class Scenario:
    """One task world. ``avoid`` is what the IODA treats as repulsors and what counts as a
    collision; ``redraw`` is the range of cycles (inclusive) after which a new layout is drawn,
    ``None`` for a layout that stays; ``fixed`` layouts ignore the seed."""

    name: str
    layout: Layout
    avoid: frozenset[FeatureKind]
    follow_road: bool = False
    fixed: bool = False
    redraw: tuple[int, int] | None = None
    ioda: IODAConfig = IODAConfig()
    perturb: Perturb = field(default_factory=Perturb)
    help: str = ""

    def world_spec(self, rng: np.random.Generator) -> WorldSpec:
        """A layout: the fixed one, or a new draw from ``rng``."""
        return self.layout(np.random.default_rng(SITE2_SEED) if self.fixed else rng)


def scenario(name: str) -> Scenario:
    """The scenario called ``name``; :class:`SpecError` listing the names for an unknown one."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise SpecError(
            f"unknown scenario {name!r}; choose from {', '.join(SCENARIO_NAMES)}"
        ) from None


# --- placement -----------------------------------------------------------------------------------


def place_mounds(
    rng: np.random.Generator, count: int, region: tuple[float, float, float, float],
    placed: list[tuple[float, float, float]], gap: float, radius: tuple[float, float],
    size: float = 100.0, tries: int = 400,
) -> list[tuple[float, float, float]]:
    """Up to ``count`` discs ``(x, y, r)`` at random in ``region`` = ``(x0, y0, width, height)``,
    each at least ``gap`` metres (edge to edge, toroidally) from every disc in ``placed`` and from
    each other; ``r`` uniform in ``radius``. A disc that finds no room in ``tries`` draws is
    skipped. ``placed`` is extended in place; the new discs are returned."""
    new: list[tuple[float, float, float]] = []
    x0, y0, w, h = region
    block = 16  # candidate positions drawn at a time; most discs fit in the first block
    for _ in range(count):
        r = float(rng.uniform(*radius))
        for _attempt in range(0, tries, block):
            xs = x0 + w * rng.random(block)
            ys = y0 + h * rng.random(block)
            if placed:
                p = np.asarray(placed)
                dx = (xs[:, None] - p[:, 0] + size / 2) % size - size / 2
                dy = (ys[:, None] - p[:, 1] + size / 2) % size - size / 2
                ok = (np.hypot(dx, dy) - p[:, 2] - r >= gap).all(axis=1)
            else:
                ok = np.ones(block, bool)
            hit = np.flatnonzero(ok)
            if hit.size:
                disc = (float(xs[hit[0]] % size), float(ys[hit[0]] % size), r)
                placed.append(disc)
                new.append(disc)
                break
    return new


def _shade(rng: np.random.Generator, rgb: tuple[float, float, float], spread: float
           ) -> tuple[float, float, float]:
    f = 1.0 + spread * rng.uniform(-1, 1)
    r, g, b = (min(1.0, max(0.0, c * f)) for c in rgb)
    return (r, g, b)


def _height(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


# --- layouts -------------------------------------------------------------------------------------

_WHOLE = (0.0, 0.0, 100.0, 100.0)


def _paved_road() -> Road:
    return Road(axis="ns", offset=50.0, amplitude=12.0, waves=1, phase=0.0, width=7.0)


def _road_world(colours: tuple[tuple[float, float, float], ...]) -> Layout:
    def layout(rng: np.random.Generator) -> WorldSpec:
        road = _paved_road()
        dirt_road = Road(axis="ew", offset=25.0, width=5.0, colour=(0.52, 0.40, 0.27),
                         line_width=0.0, follow=False)
        features: list[Feature] = [dirt_road, road]
        size = 100.0
        # A, B, C from north to south, alternately in the east and west lanes
        for (y, side), rgb in zip(((80.0, 1.0), (50.0, -1.0), (18.0, 1.0)), colours):
            xc, slope = road.centre(np.array([y]), size)
            norm = math.sqrt(1.0 + float(slope[0]) ** 2)
            x = float(xc[0]) + side * 0.25 * road.width * norm
            yaw = math.atan2(1.0, float(slope[0]))
            features.append(Block(x, y, length=2.0, width=2.0, height=1.5, yaw=yaw, colour=rgb))
        xd, _ = road.centre(np.array([62.0]), size)  # D: beside the bend after B
        features.append(Pit(float(xd[0]) - 9.0, 62.0, radius=3.0, depth=2.0))
        for x, y, length, width, h in ((15.0, 70.0, 3.0, 2.0, 1.2), (85.0, 40.0, 2.0, 2.0, 2.0),
                                       (20.0, 10.0, 4.0, 1.5, 1.0), (80.0, 88.0, 2.5, 2.5, 1.5)):
            features.append(Block(x, y, length, width, h, yaw=float(rng.uniform(0, math.pi)),
                                  colour=_shade(rng, (0.45, 0.45, 0.47), 0.2)))
        return WorldSpec(tuple(features), ground_colour=GRASS_GREEN, seed=SITE2_SEED)

    return layout


def _site2(rng: np.random.Generator) -> WorldSpec:
    spacing = 13.0
    grid = [(50.0 + (i - 2) * spacing, 50.0 + (j - 2) * spacing) for j in range(5) for i in range(5)]
    drop = int(rng.integers(len(grid)))
    features: list[Feature] = []
    dirt = []
    for k, (x, y) in enumerate(grid):
        if k == drop:
            continue
        x, y = x + rng.uniform(-2.0, 2.0), y + rng.uniform(-2.0, 2.0)
        dirt.append((x, y))
        features.append(Mound(x, y, radius=float(rng.uniform(0.9, 1.1)),
                              height=_height(rng, 0.9, 1.1), kind="dirt"))
    # vegetation between lattice neighbours: in the lanes the vehicle must use
    edges = [(a, b) for a in range(25) for b in (a + 1, a + 5)
             if b < 25 and (b == a + 5 or a % 5 != 4)]
    for e in rng.choice(len(edges), size=24, replace=False):
        a, b = edges[int(e)]
        x = 0.5 * (grid[a][0] + grid[b][0]) + rng.uniform(-1.0, 1.0)
        y = 0.5 * (grid[a][1] + grid[b][1]) + rng.uniform(-1.0, 1.0)
        features.append(Mound(x, y, radius=float(rng.uniform(0.9, 1.1)),
                              height=_height(rng, 0.9, 1.1), kind="vegetation",
                              colour=_shade(rng, VEGETATION_GREEN, 0.15)))
    return WorldSpec(tuple(features), ground_colour=DIRT_BROWN, seed=SITE2_SEED)


def _random_mounds(rng: np.random.Generator, dirt: int, vegetation: int, *, veg_fits: bool,
                   radius: tuple[float, float] = (0.9, 1.1),
                   height: tuple[float, float] = (0.9, 1.1)) -> WorldSpec:
    placed: list[tuple[float, float, float]] = []
    features: list[Feature] = []
    for x, y, r in place_mounds(rng, dirt, _WHOLE, placed, FIT_GAP, radius):
        features.append(Mound(x, y, r, _height(rng, *height), kind="dirt"))
    gap = FIT_GAP if veg_fits else 0.5
    for x, y, r in place_mounds(rng, vegetation, _WHOLE, placed, gap, radius):
        features.append(Mound(x, y, r, _height(rng, *height), kind="vegetation",
                              colour=_shade(rng, VEGETATION_GREEN, 0.15)))
    return WorldSpec(tuple(features), ground_colour=DIRT_BROWN, seed=int(rng.integers(2**31)))


def _additive(rng: np.random.Generator) -> WorldSpec:
    return _random_mounds(rng, 24, 24, veg_fits=True)


def _conflicting_random(rng: np.random.Generator) -> WorldSpec:
    n = int(rng.integers(20, 51))
    return _random_mounds(rng, n, n, veg_fits=False)


def _fenn_dirt(rng: np.random.Generator) -> WorldSpec:
    return _random_mounds(rng, 40, 0, veg_fits=True, radius=(0.8, 1.4), height=(0.7, 1.3))


def _fenn_vegetation(rng: np.random.Generator) -> WorldSpec:
    return _random_mounds(rng, 0, 40, veg_fits=True, radius=(0.8, 1.4), height=(0.7, 1.3))


def _fenn_road(rng: np.random.Generator) -> WorldSpec:
    return WorldSpec((_paved_road(),), ground_colour=GRASS_GREEN, seed=SITE2_SEED)


def _fenn_obstacles(rng: np.random.Generator) -> WorldSpec:
    placed: list[tuple[float, float, float]] = []
    features: list[Feature] = []
    for _ in range(30):
        length, width = (float(v) for v in rng.uniform(1.0, 3.0, 2))
        r = 0.5 * math.hypot(length, width)
        for x, y, _r in place_mounds(rng, 1, _WHOLE, placed, FIT_GAP, (r, r)):
            features.append(Block(x, y, length, width, height=_height(rng, 0.8, 2.0),
                                  yaw=float(rng.uniform(0, math.pi)),
                                  colour=_shade(rng, (0.12, 0.12, 0.13), 0.9)))
    return WorldSpec(tuple(features), ground_colour=DIRT_BROWN, seed=int(rng.integers(2**31)))


# road worlds: a gentler euclidean term, a stronger and shorter road pull (see the ioda module);
# more deliberate mistakes, since recovering onto the road is what those nets must learn
_ROAD_IODA = IODAConfig(lateral_gain=0.6, euclid_gain=1.0, road_gain=2.0, lookahead=6.0)
_ROAD_PERTURB = Perturb(rate=0.05, cycles=(2, 6), magnitude=(0.4, 1.0))


def _sc(name: str, layout: Layout, avoid: set[FeatureKind], *, follow_road: bool = False,
        fixed: bool = False, redraw: tuple[int, int] | None = None,
        ioda: IODAConfig | None = None, perturb: Perturb | None = None) -> Scenario:
    return Scenario(name, layout, frozenset(avoid), follow_road=follow_road, fixed=fixed,
                    redraw=redraw, ioda=ioda or IODAConfig(), perturb=perturb or Perturb(),
                    help=SCENARIO_HELP[name])


SCENARIOS: dict[str, Scenario] = {
    "road_obstacles": _sc("road_obstacles", _road_world((BLOCK_BLACK,) * 3), {"block", "pit"},
                          follow_road=True, fixed=True, ioda=_ROAD_IODA, perturb=_ROAD_PERTURB),
    "road_coloured": _sc("road_coloured",
                         _road_world(((0.10, 0.25, 0.95), (0.10, 0.80, 0.15), (0.95, 0.90, 0.10))),
                         {"block", "pit"}, follow_road=True, fixed=True, ioda=_ROAD_IODA,
                         perturb=_ROAD_PERTURB),
    "additive": _sc("additive", _additive, {"dirt", "vegetation"}),
    "conflicting_site2": _sc("conflicting_site2", _site2, {"dirt"}, fixed=True),
    "conflicting_random": _sc("conflicting_random", _conflicting_random, {"dirt"},
                              redraw=(100, 500)),
    "fenn_dirt": _sc("fenn_dirt", _fenn_dirt, {"dirt"}),
    "fenn_vegetation": _sc("fenn_vegetation", _fenn_vegetation, {"vegetation"}),
    "fenn_road": _sc("fenn_road", _fenn_road, set(), follow_road=True, fixed=True,
                     ioda=_ROAD_IODA, perturb=_ROAD_PERTURB),
    "fenn_obstacles": _sc("fenn_obstacles", _fenn_obstacles, {"block"}),
}
"""Every scenario, keyed (and ordered) as :data:`~mammoth_core.sim.names.SCENARIO_NAMES`."""


# --- start poses ---------------------------------------------------------------------------------


def start_poses(sc: Scenario, spec: WorldSpec, rng: np.random.Generator, n: int,
                clearance: float = 4.0) -> Poses:
    """``n`` starting poses in a layout: on the road's right-hand lane (either direction, a little
    jitter) for road-following scenarios, anywhere with a random heading otherwise; always with
    ``clearance`` metres between the vehicle's centre and every obstacle's edge, and a clear run
    of 12 m ahead (no start is a collision the driver could not avoid)."""
    ob = obstacles_of(spec)
    size = spec.size
    road = next((f for f in spec.features if isinstance(f, Road) and f.follow), None)
    xs: list[npt.NDArray[np.float64]] = []
    ys: list[npt.NDArray[np.float64]] = []
    hs: list[npt.NDArray[np.float64]] = []
    got = 0
    for _ in range(100):
        m = 4 * n
        if sc.follow_road and road is not None:
            along = rng.uniform(0, size, m)
            centre, slope = road.centre(along, size)
            travel = rng.choice([-1.0, 1.0], m)
            norm = np.sqrt(1.0 + slope**2)
            # right of travel: +across for a north-south road travelled north (see ioda)
            sign = 1.0 if road.axis == "ns" else -1.0
            shift = (sc.ioda.lane * road.width + rng.uniform(-0.5, 0.5, m)) * travel * sign
            across = centre + shift * norm
            tangent = np.arctan2(1.0, slope) if road.axis == "ns" else np.arctan2(slope, 1.0)
            heading = tangent + np.where(travel > 0, 0.0, np.pi) + rng.normal(0, 0.05, m)
            x, y = (across, along) if road.axis == "ns" else (along, across)
        else:
            x, y = rng.uniform(0, size, m), rng.uniform(0, size, m)
            heading = rng.uniform(-np.pi, np.pi, m)
        ok = np.ones(m, bool)
        if len(ob):
            ok = obstacle_distance(ob, x, y, size) >= clearance
            # and a clear run ahead, so no start is a collision the driver cannot avoid
            for k in (3.0, 6.0, 9.0, 12.0):
                ax, ay = x + k * np.cos(heading), y + k * np.sin(heading)
                ok &= obstacle_distance(ob, ax, ay, size) >= NAVLAB.width
        keep = np.flatnonzero(ok)[: n - got]
        xs.append(np.asarray(x)[keep] % size)
        ys.append(np.asarray(y)[keep] % size)
        hs.append((np.asarray(heading)[keep] + np.pi) % (2 * np.pi) - np.pi)
        got += keep.size
        if got >= n:
            break
    if got < n:
        raise SpecError(f"scenario {sc.name!r}: no room for {n} starting poses")
    return Poses(np.concatenate(xs), np.concatenate(ys), np.concatenate(hs))
