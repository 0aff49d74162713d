"""The Improved Omniscient Driving Algorithm (IODA, thesis 7.2.1.1): the simulator's teacher.

**ODA.** Every obstacle of the kinds a scenario avoids acts as a *repulsor* at its centre. Those
whose centre lies within the sensors' field of view (``half_fov`` either side of the heading) and
within ``max_range`` of the vehicle's front centre point push the vehicle away from their side::

    push_j = -side_j * (lateral_gain / max(|b_j|, min_lateral) + euclid_gain / max(e_j, 1 m))

with ``b_j`` the lateral offset of the repulsor (positive to the right), ``e_j`` its euclidean
distance, both from the front centre, and ``side_j = +1`` for repulsors on the right (and dead
ahead, so the tie turns left) and ``-1`` on the left. The pushes add up. The lateral term
says how much an obstacle is in the way; the euclidean term how soon it will matter. In a road
world a pure-pursuit pull towards a look-ahead point on the right-hand lane adds
``road_gain * 2 b_t / (a_t**2 + b_t**2) * min_turn_radius`` (the curvature that reaches the
point, as a direction). The sum is clipped to [-1, 1] and rounded to the nearest of the
vehicle's 11 steering choices.

**IODA** = ODA + a limit: the chosen steering moves at most ``max_step`` choices per cycle from
the previous cycle's choice, which tames the first reaction to an obstacle that has just come
into range (and so still makes a small image). The teacher is therefore stateful; its state is
its own previous choice, one integer per vehicle (:func:`ioda_step`).

**Coefficients** (the thesis: "the exact coefficients depend on the density of repulsors and the
desired driving behavior"): ``lateral_gain = 0.6``, ``euclid_gain = 3.0``, ``max_range = 15 m``,
``half_fov = 40 deg`` (the sensors' 80 deg), ``max_step = 2`` choices (0.4 of the range) per
cycle. A mound dead ahead at 10 m gives 0.6 / 0.25 + 0.3 = 2.7, a hard turn; one 3 m to the
side at 10 m gives 0.2 + 0.3 = 0.5; one at the edge of the field of view at 15 m gives 0.06 +
0.2 = 0.26, a gentle turn. With a minimum turning radius of 7.5 m, one metre per cycle and a
rate limit of 2 choices, a hard turn is reached 3 cycles after a mound comes into view; a 2 m
mound met dead ahead at 15 m is passed with 3.3 m between it and the vehicle's side (2.1 m if it
appears at 10 m, 1.3 m at 8 m). Measured over 20,000 cycles: no collisions on Site 2, 0.05 per
thousand cycles on the random conflicting courses (mean distance to the nearest dirt mound 9.1 m:
the thesis's IODA had 0.375 per thousand and 9.1 m), up to ~2 per thousand on the additive
course, the densest (48 mounds, all avoided). Most are the thesis's own failure: an obstacle
that has left the field of view beside the vehicle while it turns away from the next one.

Road worlds (``road_*``, ``fenn_road``) use ``euclid_gain = 1.0`` (a block in the other lane should
not push the vehicle off the road), ``road_gain = 2.0`` and a 6 m look-ahead, which keep the
vehicle on its lane through the sine road's bends (radius ~21 m) and past the blocks: the
look-ahead target moves to the left lane while an obstacle stands in the right one, as a driver
would overtake. (The thesis's road experiments were driven by a person; this teacher stands in.)

**Known failure (kept on purpose, Figure 34).** Two repulsors side by side, one just left and
one just right of the centre line at the same distance, push equally hard in opposite
directions: the sum is straight ahead and the IODA drives into both. The thesis's training
layouts avoid gaps narrower than the vehicle for that reason, and so do this simulator's random
layouts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mammoth_core import steering
from mammoth_core.sim.vehicle import NAVLAB, Poses, VehicleSpec, front
from mammoth_core.sim.world import Road, wrap_delta

__all__ = ["IODAConfig", "Repulsors", "oda_direction", "ioda_step", "road_pull", "lane_offset"]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]


@dataclass(frozen=True)
class IODAConfig:
    """Coefficients of the teacher (see the module docstring for the formula and the choice)."""

    lateral_gain: float = 0.6
    euclid_gain: float = 3.0
    min_lateral: float = 0.25  # metres: a repulsor dead ahead pushes like one 0.25 m to the side
    max_range: float = 15.0  # metres from the front centre
    half_fov: float = 40.0  # degrees either side of the heading
    max_step: int = 2  # steering choices the IODA may move per cycle
    road_gain: float = 1.0
    lookahead: float = 8.0  # metres along the road to the pure-pursuit target
    lane: float = 0.25  # target offset right of the centre line, as a fraction of the road width


@dataclass(frozen=True)
class Repulsors:
    """Centres of the obstacles each vehicle's teacher avoids: ``(vehicles, n)`` arrays, padded
    with ``valid = False`` where vehicles drive in layouts with fewer obstacles."""

    x: F64
    y: F64
    valid: npt.NDArray[np.bool_]

    @staticmethod
    def shared(x: F64, y: F64, vehicles: int) -> Repulsors:
        """The same repulsors for every vehicle."""
        shape = (vehicles, x.size)
        return Repulsors(np.broadcast_to(x, shape), np.broadcast_to(y, shape),
                         np.ones(shape, bool))


def oda_direction(poses: Poses, repulsors: Repulsors, size: float, road: Road | None = None,
                  config: IODAConfig = IODAConfig(), vehicle: VehicleSpec = NAVLAB) -> F64:
    """The ODA's unquantised, unlimited direction for each vehicle: the summed pushes (and the
    road pull where ``road`` is given), clipped to [-1, 1]."""
    fx, fy = front(poses, vehicle)
    c, s = np.cos(poses.heading)[:, None], np.sin(poses.heading)[:, None]
    dx = wrap_delta(repulsors.x - fx[:, None], size)  # (V, n)
    dy = wrap_delta(repulsors.y - fy[:, None], size)
    ahead = dx * c + dy * s
    right = dx * s - dy * c  # lateral offset, positive to the right of the heading
    dist = np.hypot(ahead, right)
    seen = (
        repulsors.valid
        & (ahead > 0)
        & (dist <= config.max_range)
        & (np.abs(np.arctan2(right, ahead)) <= math.radians(config.half_fov))
    )
    side = np.where(right >= 0, 1.0, -1.0)
    push = config.lateral_gain / np.maximum(np.abs(right), config.min_lateral)
    push = push + config.euclid_gain / np.maximum(dist, 1.0)
    total = -(side * push * seen).sum(axis=1)
    if road is not None:
        total = total + config.road_gain * road_pull(poses, road, size, config, vehicle,
                                                     repulsors)
    return np.asarray(np.clip(total, -1.0, 1.0))


def ioda_step(poses: Poses, previous: I64, repulsors: Repulsors, size: float,
              road: Road | None = None, config: IODAConfig = IODAConfig(),
              vehicle: VehicleSpec = NAVLAB) -> I64:
    """The IODA's steering choice (0 hard left .. 10 hard right) for each vehicle this cycle.

    ``previous`` is each vehicle's teacher choice of the last cycle (start at 5, straight). The
    ODA's direction is rounded to the nearest choice and the move from ``previous`` limited to
    ``max_step`` choices. Pure: returns the new state, which is also the answer.
    """
    target = np.asarray(steering.to_bin(oda_direction(poses, repulsors, size, road, config,
                                                      vehicle)), np.int64).reshape(-1)
    move = np.clip(target - previous, -config.max_step, config.max_step)
    return np.asarray(previous + move, np.int64)


def lane_offset(poses: Poses, road: Road, size: float) -> F64:
    """Signed distance (metres) of each vehicle's centre from the road's centre line, positive
    to the right of the direction of travel (the road's direction nearest the heading)."""
    _, offset, travel = _road_position(poses.x, poses.y, poses.heading, road, size)
    return np.asarray(offset * travel)


def road_pull(poses: Poses, road: Road, size: float, config: IODAConfig = IODAConfig(),
              vehicle: VehicleSpec = NAVLAB, repulsors: Repulsors | None = None) -> F64:
    """Pure pursuit of a point ``lookahead`` metres ahead on the right-hand lane, as a direction.

    The curvature that takes the front centre to a point ``(a, b)`` ahead and to the right is
    ``2 b / (a**2 + b**2)``; times the minimum turning radius it is a steering direction (not
    clipped here). Like a driver, the pursuit changes to the left-hand lane while one of
    ``repulsors`` lies on the right-hand lane between the vehicle's rear and ``max_range`` ahead,
    so the road pull gives way to an obstacle instead of fighting its push.
    """
    fx, fy = front(poses, vehicle)
    along, _, travel = _road_position(fx, fy, poses.heading, road, size)
    lane = np.full(along.shape, config.lane * road.width)
    if repulsors is not None and repulsors.valid.any():
        o_along, o_off, _ = _road_position(repulsors.x, repulsors.y, np.zeros(1), road, size)
        ahead = wrap_delta(o_along - along[:, None], size) * travel[:, None]
        right = o_off * travel[:, None]  # obstacle offset right of our direction of travel
        blocked = (repulsors.valid & (ahead > -vehicle.length) & (ahead < config.max_range)
                   & (right > -1.0) & (right < 0.5 * road.width + 1.0)).any(axis=1)
        lane = np.where(blocked, -lane, lane)
    _, slope = road.centre(along, size)
    target_along = along + travel * config.lookahead / np.sqrt(1.0 + slope**2)
    c_t, slope_t = road.centre(target_along, size)
    n_t = np.sqrt(1.0 + slope_t**2)
    # unit tangent (along, across) in the direction of travel; its right-hand normal is
    # (-tc, ta) in (along, across) for a north-south road (x across, y along) and (tc, -ta) for
    # an east-west one, whose axis swap mirrors the frame
    ta, tc = travel / n_t, travel * slope_t / n_t
    sign = -1.0 if road.axis == "ns" else 1.0
    p_along = target_along + sign * lane * tc
    p_across = c_t - sign * lane * ta
    if road.axis == "ns":
        tx, ty = p_across, p_along
    else:
        tx, ty = p_along, p_across
    dx, dy = wrap_delta(tx - fx, size), wrap_delta(ty - fy, size)
    c, s = np.cos(poses.heading), np.sin(poses.heading)
    a = dx * c + dy * s
    b = dx * s - dy * c
    return np.asarray(2.0 * b / np.maximum(a**2 + b**2, 1e-6) * vehicle.min_turn_radius)


def _road_position(x: F64, y: F64, heading: F64, road: Road, size: float
                   ) -> tuple[F64, F64, F64]:
    """Road coordinates of points: the along-coordinate, the perpendicular offset from the
    centre line (positive to the right of travel in the road's positive direction), and the
    direction of travel (+1 along the road's positive direction, -1 against) of ``heading``."""
    along, across, t_along, t_across = _road_frame(x, y, heading, road)
    centre, slope = road.centre(along, size)
    # for a north-south road travelled north the right side is east = +across; the axis swap of
    # an east-west road mirrors that
    mirror = 1.0 if road.axis == "ns" else -1.0
    offset = mirror * wrap_delta(across - centre, size) / np.sqrt(1.0 + slope**2)
    travel = np.where(t_along + t_across * slope >= 0, 1.0, -1.0)
    return along, offset, travel


def _road_frame(x: F64, y: F64, heading: F64, road: Road) -> tuple[F64, F64, F64, F64]:
    """Points and headings in the road's (along, across) coordinates."""
    c, s = np.cos(heading), np.sin(heading)
    if road.axis == "ns":
        return y, x, s, c
    return x, y, c, s
