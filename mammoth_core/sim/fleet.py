"""A batch of vehicles driving one scenario, with the IODA riding along: the loop under both
data collection (:mod:`mammoth_core.sim.data`) and closed-loop evaluation
(:mod:`mammoth_core.sim.driving`).

Each vehicle drives in a *layout* (a :class:`~mammoth_core.sim.world.WorldSpec` in the fleet's
layout table). In scenarios that redraw their layout every 100-500 cycles, a vehicle whose time is
up gets a new layout and a fresh start; with ``shared=True`` all vehicles share one layout and are
redrawn together (one course at a time, as the thesis drove), otherwise each has its own schedule
(more courses per data set). The IODA needs only the layout's obstacle list, never its raster, so
collecting candidate exemplars costs no rendering; :func:`world_of` rasterises a layout when its
images or collisions are needed, and caches the last few.

Random streams: everything the fleet draws (layouts, starts, redraw times) comes from the
generator it is given, so a run is a pure function of its seed.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import numpy.typing as npt

from mammoth_core import steering
from mammoth_core.exceptions import SpecError
from mammoth_core.sim.ioda import Repulsors, ioda_step
from mammoth_core.sim.scenarios import Scenario, start_poses
from mammoth_core.sim.vehicle import NAVLAB, Poses, VehicleSpec, advance
from mammoth_core.sim.world import Road, World, WorldSpec, build_world, obstacles_of

__all__ = ["Fleet", "world_of", "STRAIGHT_CHOICE"]

I64 = npt.NDArray[np.int64]
STRAIGHT_CHOICE = (steering.BINS - 1) // 2  # 5: the middle of the 11 steering choices


@lru_cache(maxsize=4)
def world_of(spec: WorldSpec) -> World:
    """The rasterised world of a layout (cached: a fixed course is built once per process)."""
    return build_world(spec)


class Fleet:
    """``vehicles`` vehicles in scenario ``sc``; ``first`` is the starting layout (default: a
    new one from ``rng``; fixed scenarios always use their fixed layout).

    State: ``poses``, ``layout`` (index into ``specs`` per vehicle), ``teacher`` (the IODA's
    previous choice per vehicle) and the cycles left before each vehicle's next redraw.
    """

    def __init__(self, sc: Scenario, vehicles: int, rng: np.random.Generator,
                 first: WorldSpec | None = None, shared: bool = False,
                 vehicle: VehicleSpec = NAVLAB) -> None:
        if vehicles < 1:
            raise SpecError(f"a fleet needs at least one vehicle, got {vehicles}")
        if sc.follow_road and sc.redraw is not None:
            raise SpecError(f"scenario {sc.name!r}: a followed road cannot be redrawn")
        self.scenario = sc
        self.vehicles = vehicles
        self.rng = rng
        self.shared = shared
        self.vehicle = vehicle
        spec = first if first is not None else sc.world_spec(rng)
        self.specs: list[WorldSpec] = [spec]
        self.size = spec.size
        self.layout = np.zeros(vehicles, np.int64)
        self.poses = start_poses(sc, spec, rng, vehicles)
        if first is None and not shared and sc.redraw is not None and vehicles > 1:
            # each vehicle on its own course from the start, not only after its first redraw
            self.specs.extend(sc.world_spec(rng) for _ in range(vehicles - 1))
            self.layout = np.arange(vehicles, dtype=np.int64)
            parts = [start_poses(sc, self.specs[v], rng, 1) for v in range(vehicles)]
            self.poses = Poses.concat(parts)
        self.teacher = np.full(vehicles, STRAIGHT_CHOICE, np.int64)
        self.countdown = self._new_countdown(vehicles)
        self.road: Road | None = (
            next((f for f in spec.features if isinstance(f, Road) and f.follow), None)
            if sc.follow_road else None
        )
        self._avoid: dict[int, tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]] = {}
        self._repulsors = self._build_repulsors()

    # -- the loop ---------------------------------------------------------------------------
    def teach(self) -> I64:
        """The IODA's choice for every vehicle at its current pose (updates the teacher state)."""
        self.teacher = ioda_step(self.poses, self.teacher, self._repulsors, self.size, self.road,
                                 self.scenario.ioda, self.vehicle)
        return self.teacher

    def move(self, directions: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        """Drive one cycle steering ``directions``; then redraw the layouts whose time is up.

        Returns which vehicles were restarted in a new layout (their poses are fresh starts).
        """
        self.poses = advance(self.poses, directions, self.size, self.vehicle)
        restarted = np.zeros(self.vehicles, bool)
        if self.scenario.redraw is None:
            return restarted
        self.countdown -= 1
        due = self.countdown <= 0
        if not due.any():
            return restarted
        if self.shared:
            due[:] = True
            self._restart(np.flatnonzero(due), [self.scenario.world_spec(self.rng)])
            self.countdown[:] = self._new_countdown(1)[0]
        else:
            idx = np.flatnonzero(due)
            self._restart(idx, [self.scenario.world_spec(self.rng) for _ in idx])
            self.countdown[idx] = self._new_countdown(idx.size)
        return due

    def world(self, layout: int) -> World:
        """The rasterised world of layout ``layout``."""
        return world_of(self.specs[layout])

    # -- internals --------------------------------------------------------------------------
    def _new_countdown(self, n: int) -> I64:
        if self.scenario.redraw is None:
            return np.zeros(n, np.int64)
        lo, hi = self.scenario.redraw
        return self.rng.integers(lo, hi + 1, n).astype(np.int64)

    def _restart(self, idx: I64, specs: list[WorldSpec]) -> None:
        """Put vehicles ``idx`` at fresh starts in new layouts (one shared, or one each)."""
        first = len(self.specs)
        self.specs.extend(specs)
        ids = np.full(idx.size, first) if len(specs) == 1 else first + np.arange(idx.size)
        self.layout[idx] = ids
        x, y, h = self.poses.x.copy(), self.poses.y.copy(), self.poses.heading.copy()
        for layout in np.unique(ids):
            mine = idx[ids == layout]
            p = start_poses(self.scenario, self.specs[int(layout)], self.rng, mine.size)
            x[mine], y[mine], h[mine] = p.x, p.y, p.heading
        self.poses = Poses(x, y, h)
        self.teacher[idx] = STRAIGHT_CHOICE
        live = set(int(v) for v in np.unique(self.layout))
        self._avoid = {k: v for k, v in self._avoid.items() if k in live}
        self._repulsors = self._build_repulsors()

    def _avoided(self, layout: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        if layout not in self._avoid:
            ob = obstacles_of(self.specs[layout])
            sel = ob.mask(self.scenario.avoid)
            self._avoid[layout] = (ob.x[sel], ob.y[sel])
        return self._avoid[layout]

    def _build_repulsors(self) -> Repulsors:
        per = [self._avoided(int(k)) for k in self.layout]
        width = max(1, max(len(x) for x, _ in per))
        x = np.zeros((self.vehicles, width))
        y = np.zeros((self.vehicles, width))
        valid = np.zeros((self.vehicles, width), bool)
        for v, (ox, oy) in enumerate(per):
            x[v, : ox.size], y[v, : oy.size], valid[v, : ox.size] = ox, oy, True
        return Repulsors(x, y, valid)
