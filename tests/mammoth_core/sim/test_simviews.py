"""The simulator's pictures (``angel.simviews``) are written and are PNGs."""

from __future__ import annotations

from mammoth_core.sim.data import make_dataset
from mammoth_core.sim.driving import IODA, drive

PNG = b"\x89PNG\r\n\x1a\n"


def test_dataset_grid_and_trajectory_pngs(tmp_path):
    from angel.simviews import dataset_grid_png, trajectory_png

    data = make_dataset("conflicting_site2", exemplars=8, seed=0)
    grid = dataset_grid_png(data, tmp_path / "grid.png", n=8)
    colour_only = dataset_grid_png(data.select(["colour"]), tmp_path / "colour.png", n=4,
                                   split="test")
    path = trajectory_png(drive(IODA, "conflicting_random", 300, seed=0, vehicles=3),
                          tmp_path / "trajectory.png")
    for p in (grid, colour_only, path):
        assert p.read_bytes()[:8] == PNG and p.stat().st_size > 10_000
