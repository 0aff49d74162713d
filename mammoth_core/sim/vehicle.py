"""The simulated Navlab II: simple kinematics, 11 steering choices, wheels on the elevation map.

The vehicle drives at constant speed, ``step`` metres per cycle (one sensor frame per cycle; the
thesis collected an exemplar once per simulated metre). A steering *direction* ``d`` in
[-1, 1] (:mod:`mammoth_core.steering`'s convention: -1 hard left, +1 hard right) is a curvature
``-d / min_turn_radius`` (positive curvature turns left, counter-clockwise). Each cycle moves the
vehicle along that arc exactly: the heading turns by ``kappa * step`` and the centre moves along
the chord.

A pose is the vehicle's centre ``(x, y)`` and heading; :func:`contact` puts the four wheels on the
*elevation* map (never the visual one: vegetation is not felt) to get the body's height, pitch and
roll, which tilt the sensors. Vehicles are handled in batches: every function takes arrays of
shape ``(vehicles,)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mammoth_core.sim.world import KIND_CODES, World

__all__ = ["VehicleSpec", "NAVLAB", "Poses", "advance", "contact", "footprint_hits", "front"]

F64 = npt.NDArray[np.float64]


@dataclass(frozen=True)
class VehicleSpec:
    """Navlab II (an army HMMWV) in round numbers: metres, a 7.5 m minimum turning radius."""

    length: float = 4.6
    width: float = 2.2
    wheelbase: float = 3.3
    track: float = 1.8
    min_turn_radius: float = 7.5
    step: float = 1.0  # metres per cycle
    sensor_height: float = 2.0  # above the ground under the front axle


NAVLAB = VehicleSpec()


@dataclass(frozen=True)
class Poses:
    """A batch of vehicle poses: centres ``x``, ``y`` (metres, wrapped into [0, size)) and
    ``heading`` (radians counter-clockwise from east), each ``(vehicles,)`` float64."""

    x: F64
    y: F64
    heading: F64

    def __len__(self) -> int:
        return int(self.x.size)

    def take(self, idx: npt.NDArray[np.intp] | slice) -> Poses:
        return Poses(self.x[idx], self.y[idx], self.heading[idx])

    @staticmethod
    def concat(parts: list[Poses]) -> Poses:
        return Poses(np.concatenate([p.x for p in parts]), np.concatenate([p.y for p in parts]),
                     np.concatenate([p.heading for p in parts]))


def advance(poses: Poses, direction: F64, size: float, vehicle: VehicleSpec = NAVLAB) -> Poses:
    """Poses one cycle later, steering ``direction`` (clipped to [-1, 1]); positions wrap round
    the torus of side ``size``."""
    kappa = -np.clip(direction, -1.0, 1.0) / vehicle.min_turn_radius
    turn = kappa * vehicle.step
    # exact arc: the centre moves along the chord, 2 sin(turn/2)/kappa long, at the mean heading
    chord = vehicle.step * np.sinc(turn / (2.0 * np.pi))
    mid = poses.heading + 0.5 * turn
    x = (poses.x + chord * np.cos(mid)) % size
    y = (poses.y + chord * np.sin(mid)) % size
    heading = (poses.heading + turn + np.pi) % (2.0 * np.pi) - np.pi
    return Poses(x, y, heading)


def front(poses: Poses, vehicle: VehicleSpec = NAVLAB) -> tuple[F64, F64]:
    """The front centre point of each vehicle: where the IODA measures from and the sensors sit."""
    half = 0.5 * vehicle.length
    return poses.x + half * np.cos(poses.heading), poses.y + half * np.sin(poses.heading)


def contact(poses: Poses, world: World, vehicle: VehicleSpec = NAVLAB) -> tuple[F64, F64, F64]:
    """Sensor height (metres), pitch and roll (radians) from the wheels on the elevation map.

    Pitch is positive nose up, roll positive left side up. The wheels stand at ``(+-wheelbase/2,
    +-track/2)`` around the centre; the body rests on their mean height, tilted by the front-rear
    and left-right height differences. The sensors sit at the front centre, ``sensor_height``
    above the ground under the front axle (height at the centre plus the pitch's rise).
    """
    c, s = np.cos(poses.heading), np.sin(poses.heading)
    hb, ht = 0.5 * vehicle.wheelbase, 0.5 * vehicle.track
    z: dict[str, F64] = {}
    for name, (a, b) in {"fl": (hb, ht), "fr": (hb, -ht), "rl": (-hb, ht), "rr": (-hb, -ht)}.items():
        # a forward, b to the left
        z[name] = np.asarray(
            world.sample("elevation", poses.x + a * c - b * s, poses.y + a * s + b * c), np.float64)
    front_z = 0.5 * (z["fl"] + z["fr"])
    rear_z = 0.5 * (z["rl"] + z["rr"])
    left_z = 0.5 * (z["fl"] + z["rl"])
    right_z = 0.5 * (z["fr"] + z["rr"])
    pitch = np.arctan2(front_z - rear_z, vehicle.wheelbase)
    roll = np.arctan2(left_z - right_z, vehicle.track)
    centre = 0.5 * (front_z + rear_z)
    height = centre + 0.5 * vehicle.length * np.tan(pitch) + vehicle.sensor_height
    return height.astype(np.float64), pitch.astype(np.float64), roll.astype(np.float64)


# sample points of the footprint, as fractions of length and width: 9 along, 5 across (spacing
# ~0.55 m, finer than a mound's 2 m diameter, so no obstacle can slip between them)
_ALONG, _ACROSS = (g.ravel() for g in np.meshgrid(np.linspace(-0.5, 0.5, 9),
                                                   np.linspace(-0.5, 0.5, 5)))


def footprint_hits(poses: Poses, world: World, kinds: frozenset[str] | set[str],
                   vehicle: VehicleSpec = NAVLAB) -> npt.NDArray[np.bool_]:
    """Whether each vehicle's footprint (``length`` x ``width`` rectangle) covers a cell of one of
    ``kinds`` (:data:`~mammoth_core.sim.world.KIND_CODES` names): a collision."""
    if not kinds:
        return np.zeros(len(poses), bool)
    c, s = np.cos(poses.heading)[:, None], np.sin(poses.heading)[:, None]
    a = _ALONG[None, :] * vehicle.length  # forward
    b = _ACROSS[None, :] * vehicle.width  # to the left
    px = poses.x[:, None] + a * c - b * s
    py = poses.y[:, None] + a * s + b * c
    codes = np.array([KIND_CODES[n] for n in kinds], np.int8)
    return np.asarray(np.isin(world.kind_at(px, py), codes).any(axis=1))
