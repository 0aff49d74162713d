"""Closed-loop evaluation: a policy drives the simulated vehicle while the IODA says what it would
have done (thesis 7.6.2.7 and 7.6.2.9.2).

A :class:`Policy` maps a batch of exemplar rows ``(vehicles, 1924)`` (float32, the layout of
:func:`~mammoth_core.sim.sensors.render`) to ``(vehicles, 11)`` steering activations — a trained
monolith's or MAMMOTH net's forward pass (:func:`mlp_policy`), drive-straight
(:func:`straight_policy`), or the IODA itself (:data:`IODA`, which needs no images). Each cycle:

1. the IODA's choice at every vehicle's pose is computed (its rate-limited state follows the
   vehicles wherever the policy takes them: "what the IODA would say here");
2. the policy's outputs are decoded (:func:`mammoth_core.steering.decode`) to a direction, and
   the vehicle executes the nearest of its 11 steering choices;
3. the metrics are recorded: the **deviation** ``|policy - IODA|`` as a percent of the steering
   range (:func:`~mammoth_core.steering.deviation_percent`, the decoded direction against the
   IODA's choice); the **distance** from the vehicle's centre to the edge of the nearest obstacle
   of the avoided kinds; whether the footprint overlaps such an obstacle (a **collision** is
   counted once when it starts); and, in road worlds, whether the centre is off the road.

Several vehicles drive in parallel (a batch dimension) for speed; ``cycles`` counts vehicle-cycles.
In scenarios with redrawn layouts all vehicles share one course and are restarted together on it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt
import torch

import mammoth_core._numerics  # noqa: F401  (denormals flushed before torch starts its threads)
from mammoth_core import steering
from mammoth_core.exceptions import SpecError
from mammoth_core.mlp import forward
from mammoth_core.sim.data import rng_for
from mammoth_core.sim.fleet import Fleet
from mammoth_core.sim.ioda import lane_offset
from mammoth_core.sim.scenarios import scenario as find_scenario
from mammoth_core.sim.sensors import COLOUR_INPUTS, RANGE_INPUTS, render
from mammoth_core.sim.vehicle import footprint_hits
from mammoth_core.sim.world import WorldSpec
from mammoth_core.spec import Activation
from mammoth_core.stats import ZTest, z_test

__all__ = [
    "Policy",
    "Teacher",
    "IODA",
    "DriveResult",
    "drive",
    "mlp_policy",
    "straight_policy",
    "function_policy",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
_COLUMNS = {"range": slice(0, RANGE_INPUTS),
            "colour": slice(RANGE_INPUTS, RANGE_INPUTS + COLOUR_INPUTS)}


class Policy(Protocol):
    """A driver: ``(vehicles, 1924)`` float32 exemplar rows in, ``(vehicles, 11)`` steering
    activations out (anything numpy can read; decoded with :func:`steering.decode`)."""

    def __call__(self, inputs: F32) -> npt.NDArray[np.floating] | torch.Tensor: ...


@dataclass(frozen=True)
class Teacher:
    """The IODA as the driver: the reference run (deviation 0 by definition)."""


IODA = Teacher()
"""Pass as ``policy`` to let the IODA drive (no images are rendered)."""


def mlp_policy(weights: Sequence[torch.Tensor], biases: Sequence[torch.Tensor],
               activations: Sequence[Activation],
               modalities: Sequence[str] = ("range", "colour")) -> Policy:
    """A trained MLP (weights ``(out, in)`` per layer, as :class:`~mammoth_core.state.NetState`
    holds them) as a policy. ``modalities`` picks the input columns the net takes, in its
    order: ``("range",)`` for a 1024-input range FeNN, ``("colour",)`` for a 900-input colour
    FeNN."""
    cols = [_COLUMNS[m] for m in modalities]
    width = sum(s.stop - s.start for s in cols)
    if weights[0].shape[1] != width:
        raise SpecError(f"the net takes {weights[0].shape[1]} inputs but modalities "
                        f"{list(modalities)} give {width}")
    w, b, acts = list(weights), list(biases), list(activations)

    def policy(inputs: F32) -> torch.Tensor:
        x = inputs if len(cols) == 2 else np.concatenate([inputs[:, s] for s in cols], axis=1)
        return forward(w, b, acts, torch.from_numpy(np.ascontiguousarray(x)))

    return policy


def straight_policy() -> Policy:
    """Always straight ahead: the baseline every net must beat."""
    target = steering.encode(0.0)

    def policy(inputs: F32) -> F32:
        return np.broadcast_to(target, (inputs.shape[0], target.size))

    return policy


def function_policy(fn: Callable[[F32], F64]) -> Policy:
    """A policy from a function of exemplar rows to *directions* in [-1, 1] (encoded for you)."""

    def policy(inputs: F32) -> F32:
        return steering.encode(np.clip(fn(inputs), -1.0, 1.0))

    return policy


@dataclass(frozen=True, eq=False)
class DriveResult:
    """Everything one closed-loop run recorded; arrays are ``(steps, vehicles)``.

    ``direction`` is the policy's decoded direction, ``executed`` the steering choice driven
    (as a direction), ``teacher`` the IODA's choice, ``deviation`` their difference in percent,
    ``distance`` the clearance to the nearest avoided obstacle (``inf`` where there is none),
    ``colliding`` whether the footprint overlaps one, ``onset`` the first cycle of each
    collision, ``off_road`` whether the centre is off the followed road (all False without one).
    ``layout`` indexes ``specs``, the layouts driven.
    """

    scenario: str
    seed: int
    x: F64
    y: F64
    heading: F64
    direction: F64
    executed: F64
    teacher: F64
    deviation: F64
    distance: F64
    colliding: npt.NDArray[np.bool_]
    onset: npt.NDArray[np.bool_]
    off_road: npt.NDArray[np.bool_]
    layout: npt.NDArray[np.int64]
    specs: tuple[WorldSpec, ...]

    @property
    def steps(self) -> int:
        return int(self.x.shape[0])

    @property
    def vehicles(self) -> int:
        return int(self.x.shape[1])

    @property
    def cycles(self) -> int:
        """Vehicle-cycles driven."""
        return int(self.x.size)

    @property
    def deviations(self) -> F64:
        """Per-cycle deviations (percent), flattened: the sample for :func:`stats.z_test`."""
        return np.asarray(self.deviation.ravel())

    @property
    def mean_deviation(self) -> float:
        return float(self.deviation.mean())

    @property
    def mean_min_distance(self) -> float:
        """Average over cycles of the distance to the nearest avoided obstacle (NaN if none)."""
        finite = np.isfinite(self.distance)
        return float(self.distance[finite].mean()) if finite.any() else math.nan

    @property
    def collisions(self) -> int:
        return int(self.onset.sum())

    @property
    def collision_rate(self) -> float:
        """Collisions per cycle (the thesis reports them per 1,000,000 cycles)."""
        return self.collisions / self.cycles

    @property
    def off_road_rate(self) -> float:
        return float(self.off_road.mean())

    def summary(self) -> dict[str, float | int | str]:
        """The thesis's table row: deviation %, average minimum distance, collisions."""
        return {
            "scenario": self.scenario, "cycles": self.cycles,
            "mean_deviation": self.mean_deviation, "mean_min_distance": self.mean_min_distance,
            "collisions": self.collisions, "collisions_per_million": 1e6 * self.collision_rate,
            "off_road_rate": self.off_road_rate,
        }

    def z_test(self, other: DriveResult) -> ZTest:
        """Two-sample z-test of this run's mean deviation against ``other``'s (7.6.2.9.2)."""
        return z_test(self.deviations, other.deviations)


def drive(policy: Policy | Teacher, scenario: str, cycles: int = 4000, seed: int = 0, *,
          vehicles: int = 16, noise: bool = True) -> DriveResult:
    """Let ``policy`` drive the scenario named ``scenario`` for at least ``cycles``
    vehicle-cycles.

    ``vehicles`` drive in parallel for ``ceil(cycles / vehicles)`` cycles each. Deterministic in
    ``seed`` (a per-seed layout is the one :func:`~mammoth_core.sim.data.make_dataset` uses with
    the same seed; starts, redraws and sensor noise come from their own stream). ``noise=False``
    renders noise-free images.
    """
    sc = find_scenario(scenario)
    if cycles < 1 or vehicles < 1:
        raise SpecError(f"need cycles >= 1 and vehicles >= 1, got {cycles} and {vehicles}")
    vehicles = min(vehicles, cycles)
    steps = -(-cycles // vehicles)
    rng = rng_for(seed, 3)
    first = None if sc.redraw is not None else sc.world_spec(rng_for(seed, 0))
    fleet = Fleet(sc, vehicles, rng, first=first, shared=True)
    noise_rng = rng if noise else None
    shape = (steps, vehicles)
    rec = {k: np.zeros(shape) for k in ("x", "y", "heading", "direction", "executed", "teacher",
                                        "distance")}
    colliding = np.zeros(shape, bool)
    onset = np.zeros(shape, bool)
    off_road = np.zeros(shape, bool)
    layout = np.zeros(shape, np.int64)
    was = np.zeros(vehicles, bool)
    for t in range(steps):
        lay = int(fleet.layout[0])
        world = fleet.world(lay)
        poses = fleet.poses
        teacher = np.asarray(steering.from_bin(fleet.teach()), np.float64)
        if isinstance(policy, Teacher):
            direction = teacher
        else:
            out = policy(render(world, poses, rng=noise_rng))
            out_np = out.detach().cpu().numpy() if isinstance(out, torch.Tensor) else out
            direction = np.asarray(steering.decode(np.asarray(out_np, np.float64)),
                                   np.float64).reshape(vehicles)
        executed = np.asarray(steering.from_bin(steering.to_bin(direction)), np.float64)
        hit = footprint_hits(poses, world, sc.avoid)
        rec["x"][t], rec["y"][t], rec["heading"][t] = poses.x, poses.y, poses.heading
        rec["direction"][t], rec["executed"][t], rec["teacher"][t] = direction, executed, teacher
        rec["distance"][t] = world.distance_to(poses.x, poses.y, sc.avoid)
        colliding[t], onset[t] = hit, hit & ~was
        if fleet.road is not None:
            off_road[t] = np.abs(lane_offset(poses, fleet.road, world.size)) > 0.5 * fleet.road.width
        layout[t] = lay
        restarted = fleet.move(executed)
        was = hit & ~restarted
    deviation = np.asarray(steering.deviation_percent(rec["direction"], rec["teacher"]), np.float64)
    return DriveResult(
        scenario=sc.name, seed=seed, x=rec["x"], y=rec["y"], heading=rec["heading"],
        direction=rec["direction"], executed=rec["executed"], teacher=rec["teacher"],
        deviation=deviation, distance=rec["distance"], colliding=colliding, onset=onset,
        off_road=off_road, layout=layout, specs=tuple(fleet.specs),
    )
