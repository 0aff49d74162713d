"""Malsim-lite: the driving simulator that produces the thesis's Navlab II tasks (7.2.1).

A 2.5D toroidal world (:mod:`.world`: elevation, visual elevation and colour maps built from a
typed world description), a vehicle with 11 steering choices (:mod:`.vehicle`), a laser range
finder and a colour camera made by ray marching (:mod:`.sensors`), the IODA teacher
(:mod:`.ioda`), the thesis's scenarios (:mod:`.scenarios`, names in :mod:`.names`), balanced data
sets (:mod:`.data`) and closed-loop evaluation (:mod:`.driving`). Pure numpy (torch only to run
policies); pictures live in ``angel.simviews``.

Typical use::

    from mammoth_core.sim import make_dataset, drive, mlp_policy, IODA
    data = make_dataset("conflicting_site2", exemplars=1000, seed=0)   # a Dataset, 1924 inputs
    result = drive(mlp_policy(w, b, acts), "conflicting_site2", cycles=4000, seed=1)
    result.mean_deviation, result.mean_min_distance, result.collisions
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from mammoth_core._lazy import attributes

if TYPE_CHECKING:
    from mammoth_core.sim.data import MODALITIES, STRAIGHT_LIMIT, classify, make_dataset, quotas
    from mammoth_core.sim.driving import (
        IODA,
        DriveResult,
        Policy,
        Teacher,
        drive,
        function_policy,
        mlp_policy,
        straight_policy,
    )
    from mammoth_core.sim.ioda import IODAConfig, Repulsors, ioda_step, oda_direction
    from mammoth_core.sim.names import SCENARIO_HELP, SCENARIO_NAMES
    from mammoth_core.sim.scenarios import SCENARIOS, Scenario, scenario, start_poses
    from mammoth_core.sim.sensors import CAMERA, INPUTS, LASER, SensorSpec, render, split_inputs
    from mammoth_core.sim.vehicle import NAVLAB, Poses, VehicleSpec, advance, contact, footprint_hits
    from mammoth_core.sim.world import (
        Block,
        Mound,
        Pit,
        Road,
        World,
        WorldSpec,
        build_world,
    )

# Names load on first use (PEP 562): importing ``mammoth_core.sim.names`` -- the scenario names a
# descriptor is checked against -- must not import torch and build the simulator.
_WHERE: dict[str, str] = {
    "MODALITIES": "mammoth_core.sim.data",
    "STRAIGHT_LIMIT": "mammoth_core.sim.data",
    "classify": "mammoth_core.sim.data",
    "make_dataset": "mammoth_core.sim.data",
    "quotas": "mammoth_core.sim.data",
    "IODA": "mammoth_core.sim.driving",
    "DriveResult": "mammoth_core.sim.driving",
    "Policy": "mammoth_core.sim.driving",
    "Teacher": "mammoth_core.sim.driving",
    "drive": "mammoth_core.sim.driving",
    "function_policy": "mammoth_core.sim.driving",
    "mlp_policy": "mammoth_core.sim.driving",
    "straight_policy": "mammoth_core.sim.driving",
    "IODAConfig": "mammoth_core.sim.ioda",
    "Repulsors": "mammoth_core.sim.ioda",
    "ioda_step": "mammoth_core.sim.ioda",
    "oda_direction": "mammoth_core.sim.ioda",
    "SCENARIO_HELP": "mammoth_core.sim.names",
    "SCENARIO_NAMES": "mammoth_core.sim.names",
    "SCENARIOS": "mammoth_core.sim.scenarios",
    "Scenario": "mammoth_core.sim.scenarios",
    "scenario": "mammoth_core.sim.scenarios",
    "start_poses": "mammoth_core.sim.scenarios",
    "CAMERA": "mammoth_core.sim.sensors",
    "INPUTS": "mammoth_core.sim.sensors",
    "LASER": "mammoth_core.sim.sensors",
    "SensorSpec": "mammoth_core.sim.sensors",
    "render": "mammoth_core.sim.sensors",
    "split_inputs": "mammoth_core.sim.sensors",
    "NAVLAB": "mammoth_core.sim.vehicle",
    "Poses": "mammoth_core.sim.vehicle",
    "VehicleSpec": "mammoth_core.sim.vehicle",
    "advance": "mammoth_core.sim.vehicle",
    "contact": "mammoth_core.sim.vehicle",
    "footprint_hits": "mammoth_core.sim.vehicle",
    "Block": "mammoth_core.sim.world",
    "Mound": "mammoth_core.sim.world",
    "Pit": "mammoth_core.sim.world",
    "Road": "mammoth_core.sim.world",
    "World": "mammoth_core.sim.world",
    "WorldSpec": "mammoth_core.sim.world",
    "build_world": "mammoth_core.sim.world",
}


__getattr__ = attributes(__name__, _WHERE)


__all__ = [
    "make_dataset",
    "classify",
    "quotas",
    "STRAIGHT_LIMIT",
    "MODALITIES",
    "drive",
    "DriveResult",
    "Policy",
    "Teacher",
    "IODA",
    "mlp_policy",
    "straight_policy",
    "function_policy",
    "IODAConfig",
    "Repulsors",
    "ioda_step",
    "oda_direction",
    "SCENARIO_NAMES",
    "SCENARIO_HELP",
    "SCENARIOS",
    "Scenario",
    "scenario",
    "start_poses",
    "SensorSpec",
    "LASER",
    "CAMERA",
    "INPUTS",
    "render",
    "split_inputs",
    "VehicleSpec",
    "NAVLAB",
    "Poses",
    "advance",
    "contact",
    "footprint_hits",
    "World",
    "WorldSpec",
    "Mound",
    "Block",
    "Pit",
    "Road",
    "build_world",
]
