"""Every name a simulator module exports exists (and the package re-exports the main API)."""

from __future__ import annotations

import importlib

import mammoth_core.sim as sim

MODULES = ("world", "vehicle", "sensors", "ioda", "scenarios", "fleet", "data", "driving", "names")


def test_exported_names_exist():
    for name in MODULES:
        module = importlib.import_module(f"mammoth_core.sim.{name}")
        for member in module.__all__:
            assert hasattr(module, member), f"{name}.{member}"
    for member in sim.__all__:
        assert hasattr(sim, member), member
    assert {"make_dataset", "drive", "DriveResult", "Policy", "mlp_policy", "IODA"} <= set(sim.__all__)
