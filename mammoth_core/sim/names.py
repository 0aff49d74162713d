"""Names of the simulator's scenarios (the thesis's experiments and the FeNN training worlds).

Kept apart from the simulator itself so descriptors can be validated without building a world.
"""

from __future__ import annotations

__all__ = ["SCENARIO_NAMES", "SCENARIO_HELP", "STEERING_BINS"]

STEERING_BINS = 11  # the simulator's output units: steering bins (mammoth_core.steering.BINS)

SCENARIO_HELP: dict[str, str] = {
    "road_obstacles": "7.5.1: road with a centre line, black block obstacles on the road and a pit",
    "road_coloured": "7.5.2: the same road, obstacles coloured blue, green and yellow",
    "additive": "7.6.1: avoid dirt mounds (range) and vegetation mounds (colour) alike",
    "conflicting_site2": "7.6.2.3: Site-2 layout, 24 dirt mounds in the central 65 x 65 m to avoid, "
    "vegetation mounds of the same size to drive over",
    "conflicting_random": "7.6.2.9: conflicting obstacles, 20-50 mounds placed at random, layout redrawn "
    "every 100-500 cycles",
    "fenn_dirt": "FeNN world: dirt mounds only (range FeNN)",
    "fenn_vegetation": "FeNN world: green vegetation mounds only, to be avoided (colour FeNN)",
    "fenn_road": "FeNN world: a road only (road-following colour FeNN)",
    "fenn_obstacles": "FeNN world: block obstacles only (obstacle-avoiding range FeNN)",
}
SCENARIO_NAMES: tuple[str, ...] = tuple(SCENARIO_HELP)
