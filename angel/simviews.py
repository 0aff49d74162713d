"""Pictures of the simulator, so people can see what the nets see and where they drove.

* :func:`dataset_grid_png` — exemplars of a simulator :class:`~mammoth_core.data.Dataset`: the
  range image (grey: near is dark, no return is white), the colour image, and the 11-unit
  steering target under them.
* :func:`trajectory_png` — a :class:`~mammoth_core.sim.DriveResult`'s paths over the world's
  colour map and visual elevation map, collisions marked.

Matplotlib (Agg backend) is imported inside the functions, so importing this module is cheap and
``mammoth_core`` stays free of plotting.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from mammoth_core import steering
from mammoth_core.sim.sensors import CAMERA, LASER
from mammoth_core.sim.world import KIND_CODES, build_world

if TYPE_CHECKING:
    from mammoth_core.data.dataset import Dataset
    from mammoth_core.sim.driving import DriveResult

__all__ = ["dataset_grid_png", "trajectory_png"]


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def dataset_grid_png(dataset: Dataset, path: str | Path, n: int = 16, split: str = "train",
                     columns: int = 4) -> Path:
    """Write a grid of the first ``n`` exemplars of ``split`` (``"train"`` or ``"test"``) to
    ``path`` (PNG); returns the path. Works on any selection of the ``range`` and ``colour``
    modalities. Each tile is titled with the decoded target direction (-1 hard left .. +1 hard
    right)."""
    plt = _pyplot()
    inputs = (dataset.train_inputs if split == "train" else dataset.test_inputs).numpy()
    targets = (dataset.train_targets if split == "train" else dataset.test_targets).numpy()
    names = [m.name for m in dataset.modalities]
    n = min(n, inputs.shape[0])
    columns = max(1, min(columns, n))
    rows = -(-n // columns)
    panels = [m for m in ("range", "colour") if m in names] + ["target"]
    ratios = {"range": 1.0, "colour": 1.6, "target": 0.55}
    fig = plt.figure(figsize=(3.4 * columns, 1.3 * rows * sum(ratios[p] for p in panels) + 0.8))
    # a thin spacer row after each exemplar's panels keeps titles clear of the row above
    heights = ([ratios[p] for p in panels] + [0.35]) * rows
    grid = fig.add_gridspec(rows * (len(panels) + 1), columns, height_ratios=heights,
                            hspace=0.12, wspace=0.15, top=1.0 - 0.5 / fig.get_figheight(),
                            bottom=0.02)
    for i in range(n):
        r, c = divmod(i, columns)
        direction = float(steering.decode(targets[i].astype(np.float64)))
        for j, panel in enumerate(panels):
            ax = fig.add_subplot(grid[r * (len(panels) + 1) + j, c])
            ax.set_xticks([])
            ax.set_yticks([])
            if panel == "range":
                img = inputs[i, dataset.modality_slice("range")].reshape(LASER.rows, LASER.cols)
                ax.imshow(img, cmap="gray", vmin=0.0, vmax=1.0, aspect="auto",
                          interpolation="nearest")
                ax.set_title(f"#{i}  target {direction:+.1f}", fontsize=8)
            elif panel == "colour":
                planes = inputs[i, dataset.modality_slice("colour")].reshape(
                    3, CAMERA.rows, CAMERA.cols)
                ax.imshow(np.clip(planes.transpose(1, 2, 0), 0, 1), aspect="auto",
                          interpolation="nearest")
                if "range" not in names:
                    ax.set_title(f"#{i}  target {direction:+.1f}", fontsize=8)
            else:
                ax.bar(np.arange(targets.shape[1]), targets[i], color="tab:orange", width=0.8)
                ax.set_ylim(0, 1.05)
                ax.set_xlim(-0.6, targets.shape[1] - 0.4)
                if r == rows - 1:
                    ax.set_xlabel("hard left  ..  hard right", fontsize=7)
    fig.suptitle(f"{dataset.name} ({split}): range (near = dark), colour, steering target",
                 fontsize=10, y=1.0 - 0.15 / fig.get_figheight())
    out = Path(path)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out


def _segments(x: npt.NDArray[np.float64], y: npt.NDArray[np.float64], size: float
              ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """A path with NaN breaks where it wraps round the torus (so no line crosses the map)."""
    jump = (np.abs(np.diff(x)) > size / 2) | (np.abs(np.diff(y)) > size / 2)
    cut = np.flatnonzero(jump) + 1
    return np.insert(x, cut, np.nan), np.insert(y, cut, np.nan)


def trajectory_png(result: DriveResult, path: str | Path, layout: int | None = None,
                   max_vehicles: int = 8) -> Path:
    """Write the paths of up to ``max_vehicles`` vehicles of ``result`` over the colour map
    (left) and the visual elevation map (right) of one layout (default: the one driven longest)
    to ``path`` (PNG); returns the path. Collisions are red crosses, avoided obstacles ringed."""
    plt = _pyplot()
    if layout is None:
        layout = int(np.bincount(result.layout.ravel()).argmax())
    world = build_world(result.specs[layout])
    size = world.size
    fig, axes = plt.subplots(1, 2, figsize=(13, 6.4))
    extent = (0.0, size, 0.0, size)
    axes[0].imshow(world.colour, origin="lower", extent=extent, interpolation="nearest")
    elev = axes[1].imshow(world.visual, origin="lower", extent=extent, cmap="terrain",
                          interpolation="nearest")
    fig.colorbar(elev, ax=axes[1], fraction=0.046, pad=0.04, label="visual elevation (m)")
    from mammoth_core.sim.scenarios import scenario

    avoid = scenario(result.scenario).avoid
    ob = world.obstacles
    sel = ob.mask(avoid) if len(ob) else np.zeros(0, bool)
    colours = plt.get_cmap("tab10")
    for ax in axes:
        for k in np.flatnonzero(sel):
            ax.add_patch(plt.Circle((ob.x[k], ob.y[k]), ob.radius[k] + 0.4, fill=False,
                                    color="red", lw=0.6, alpha=0.8))
        for v in range(min(max_vehicles, result.vehicles)):
            mine = result.layout[:, v] == layout
            if not mine.any():
                continue
            px, py = _segments(result.x[mine, v], result.y[mine, v], size)
            ax.plot(px, py, lw=0.9, color=colours(v % 10))
            hits = result.onset[mine, v]
            ax.plot(result.x[mine, v][hits], result.y[mine, v][hits], "x", color="red", ms=7,
                    mew=2)
        ax.set_xlim(0, size)
        ax.set_ylim(0, size)
        ax.set_xlabel("x (m, east)")
        ax.set_ylabel("y (m, north)")
    veg = int((world.kind_map == KIND_CODES["vegetation"]).any())
    axes[0].set_title("colour map" + (" (green: vegetation)" if veg else ""))
    axes[1].set_title("visual elevation (what the sensors see)")
    s = result.summary()
    fig.suptitle(
        f"{result.scenario}, seed {result.seed}: {s['cycles']} cycles, deviation "
        f"{s['mean_deviation']:.1f}%, mean min distance {s['mean_min_distance']:.1f} m, "
        f"{s['collisions']} collisions; avoided: {', '.join(sorted(avoid)) or 'none'}",
        fontsize=10)
    out = Path(path)
    fig.savefig(out, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return out
