"""Malsim-lite's world: a 2.5D toroidal terrain built from a small typed world description.

Malsim (thesis 7.2.1) keeps three maps of the world, and so does this module:

* ``elevation`` — what the wheels feel (metres);
* ``visual`` — what the sensors see (metres): the elevation plus anything that can be seen but
  driven through, i.e. vegetation;
* ``colour`` — RGB in [0, 1] per cell.

A world is *described* by a :class:`WorldSpec`: ground (colour, gentle relief, texture) and a tuple
of features — :class:`Mound` (``kind="dirt"`` is solid and ground-coloured by default,
``kind="vegetation"`` is visual only and green by default), :class:`Block`, :class:`Pit` and
:class:`Road` (a periodic curve with an optional yellow centre line). :func:`build_world`
rasterises the description into a :class:`World`; each feature kind has its own rule for the
elevation, visual elevation and colour of the cells it covers (Malsim's "corresponding algorithm"),
applied in the order the features are listed, roads first.

Coordinates: ``x`` east, ``y`` north, metres in ``[0, size)``; headings are radians counter-
clockwise from east. The world is a torus: ``x`` and ``y`` wrap, so driving off the top brings the
vehicle back at the bottom. Cell ``(iy, ix)`` covers ``[ix, ix + 1) * resolution`` in ``x``.
The maps are stored with a margin of ``pad`` wrapped cells on every side so that rays up to
``pad * resolution`` metres long can be sampled without a modulo per sample (see
:meth:`World.padded_index`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from mammoth_core.exceptions import SpecError

__all__ = [
    "RGB",
    "FeatureKind",
    "KIND_CODES",
    "Mound",
    "Block",
    "Pit",
    "Road",
    "Feature",
    "WorldSpec",
    "Obstacles",
    "World",
    "build_world",
    "obstacles_of",
    "obstacle_distance",
    "wrap_delta",
    "DIRT_BROWN",
    "VEGETATION_GREEN",
    "VEGETATION_BROWNISH",
    "GRASS_GREEN",
    "ROAD_BLACK",
    "LINE_YELLOW",
    "BLOCK_BLACK",
    "PIT_BLACK",
    "SKY",
]

FloatArray = npt.NDArray[np.float32]
RGB = tuple[float, float, float]

FeatureKind = Literal["dirt", "vegetation", "block", "pit"]
"""Kinds of discrete features an IODA can be told to avoid (roads are surfaces, not obstacles)."""
KIND_CODES: dict[str, int] = {"dirt": 1, "vegetation": 2, "block": 3, "pit": 4}
"""Codes of :attr:`World.kind_map` (0 is open ground or road)."""

DIRT_BROWN: RGB = (0.46, 0.34, 0.22)
VEGETATION_GREEN: RGB = (0.20, 0.52, 0.14)
VEGETATION_BROWNISH: RGB = (0.50, 0.44, 0.20)  # Site 2's "tall, brownish weeds and brush"
GRASS_GREEN: RGB = (0.33, 0.50, 0.24)
ROAD_BLACK: RGB = (0.10, 0.10, 0.11)
LINE_YELLOW: RGB = (0.92, 0.80, 0.10)
BLOCK_BLACK: RGB = (0.04, 0.04, 0.04)
PIT_BLACK: RGB = (0.0, 0.0, 0.0)
SKY: RGB = (0.62, 0.76, 0.95)


@dataclass(frozen=True)
class Mound:
    """A dome ``height`` metres high and ``2 radius`` across, centred at ``(x, y)``.

    ``kind="dirt"``: solid (elevation and visual elevation), coloured like the ground unless
    ``colour`` is given. ``kind="vegetation"``: visual elevation only — the sensors see it, the
    wheels do not — and green unless ``colour`` is given.
    """

    x: float
    y: float
    radius: float = 1.0
    height: float = 1.0
    kind: Literal["dirt", "vegetation"] = "dirt"
    colour: RGB | None = None


@dataclass(frozen=True)
class Block:
    """A solid box ``length`` x ``width`` x ``height`` metres, centred at ``(x, y)``, its length
    along ``yaw`` (radians counter-clockwise from east)."""

    x: float
    y: float
    length: float = 2.0
    width: float = 2.0
    height: float = 1.5
    yaw: float = 0.0
    colour: RGB = BLOCK_BLACK

    @property
    def kind(self) -> Literal["block"]:
        return "block"


@dataclass(frozen=True)
class Pit:
    """A round hole ``depth`` metres deep with vertical walls, black by default."""

    x: float
    y: float
    radius: float = 3.0
    depth: float = 2.0
    colour: RGB = PIT_BLACK

    @property
    def kind(self) -> Literal["pit"]:
        return "pit"


@dataclass(frozen=True)
class Road:
    """A road that crosses the torus once as a sine wave: a closed loop on the torus.

    ``axis="ns"``: the centre line is ``x = offset + amplitude * sin(2 pi waves (y - phase) /
    size)`` for every ``y`` (north-south); ``axis="ew"`` swaps ``x`` and ``y``. ``waves`` is a
    whole number so the curve closes on itself. A road is a surface (colour only, flat as the
    ground under it); ``line_width > 0`` paints a centre line. ``follow`` marks the road an IODA
    follows (at most one per world).
    """

    axis: Literal["ns", "ew"] = "ns"
    offset: float = 50.0
    amplitude: float = 0.0
    waves: int = 1
    phase: float = 0.0
    width: float = 7.0
    colour: RGB = ROAD_BLACK
    line_colour: RGB = LINE_YELLOW
    line_width: float = 0.5
    follow: bool = True

    def centre(self, along: npt.NDArray[np.float64], size: float) -> tuple[
        npt.NDArray[np.float64], npt.NDArray[np.float64]
    ]:
        """Across-coordinate of the centre line and its slope d(across)/d(along) at ``along``."""
        k = 2.0 * math.pi * self.waves / size
        arg = k * (along - self.phase)
        return self.offset + self.amplitude * np.sin(arg), self.amplitude * k * np.cos(arg)


Feature = Mound | Block | Pit | Road


@dataclass(frozen=True)
class WorldSpec:
    """A world description: the ground and the features on it.

    ``relief`` is the amplitude (metres) of each of four gentle periodic undulations of the
    ground. It is 0 (flat, as Malsim's worlds were) by default: a slope of one degree pitches the
    vehicle and shifts the whole range image by half a row, a change far larger than a mound's,
    and it made the IODA's steering several times harder to learn from the images (ridge R^2
    from 0.5 to 0.1 at 0.06 m). ``texture`` is the relative spread of a fixed per-cell brightness
    texture ("shades of brown"). ``seed`` fixes both. ``size`` is the side of the square torus,
    ``resolution`` the cell side (metres).
    """

    features: tuple[Feature, ...] = ()
    ground_colour: RGB = DIRT_BROWN
    relief: float = 0.0
    texture: float = 0.08
    seed: int = 0
    size: float = 100.0
    resolution: float = 0.25

    def __post_init__(self) -> None:
        cells = self.size / self.resolution
        if not (self.size > 0 and self.resolution > 0 and abs(cells - round(cells)) < 1e-9):
            raise SpecError(
                f"world size {self.size} m must be a positive whole number of cells of "
                f"{self.resolution} m"
            )
        if sum(isinstance(f, Road) and f.follow for f in self.features) > 1:
            raise SpecError("at most one road of a world can be the one to follow")


@dataclass(frozen=True)
class Obstacles:
    """The discrete features of a world as arrays (structure of arrays), one entry per feature.

    ``kind`` holds :data:`KIND_CODES`; ``radius`` is a mound's or pit's radius and a block's
    half-diagonal; ``half`` is ``(half length, half width)`` for blocks and ``(radius, radius)``
    otherwise; ``yaw`` is 0 except for blocks; ``box`` marks blocks (distance to a box rather than
    a disc).
    """

    kind: npt.NDArray[np.int8]
    x: npt.NDArray[np.float64]
    y: npt.NDArray[np.float64]
    radius: npt.NDArray[np.float64]
    half: npt.NDArray[np.float64]  # (n, 2)
    yaw: npt.NDArray[np.float64]
    box: npt.NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.kind.size)

    def mask(self, kinds: frozenset[str] | set[str] | tuple[str, ...]) -> npt.NDArray[np.bool_]:
        """Which obstacles are of one of ``kinds``."""
        codes = [KIND_CODES[k] for k in kinds]
        return np.isin(self.kind, codes)


@dataclass(frozen=True, eq=False)
class World:
    """A rasterised world (see the module docstring). Build it with :func:`build_world`.

    ``elevation``, ``visual`` and ``colour`` are ``(cells, cells)`` / ``(cells, cells, 3)``
    float32 maps indexed ``[iy, ix]``; ``kind_map`` (int8) says which feature kind covers each
    cell (0 none). ``padded_visual`` and ``padded_colour`` are the same maps with ``pad`` wrapped
    cells on every side, flattened for fast sampling by the sensors.
    """

    spec: WorldSpec
    elevation: FloatArray
    visual: FloatArray
    colour: FloatArray
    kind_map: npt.NDArray[np.int8]
    obstacles: Obstacles
    road: Road | None
    pad: int
    padded_visual: FloatArray = field(repr=False)
    padded_colour: FloatArray = field(repr=False)  # (3, cells_padded ** 2): one plane per band

    @property
    def size(self) -> float:
        return self.spec.size

    @property
    def resolution(self) -> float:
        return self.spec.resolution

    @property
    def cells(self) -> int:
        return int(self.elevation.shape[0])

    def cell_index(
        self, x: npt.NDArray[np.floating], y: npt.NDArray[np.floating]
    ) -> npt.NDArray[np.intp]:
        """Flat index into the unpadded maps of the cells holding points ``(x, y)`` (any reals)."""
        n = self.cells
        ix = np.floor(np.asarray(x) / self.resolution).astype(np.intp) % n
        iy = np.floor(np.asarray(y) / self.resolution).astype(np.intp) % n
        return iy * n + ix

    def sample(self, layer: Literal["elevation", "visual"], x: npt.NDArray[np.floating],
               y: npt.NDArray[np.floating]) -> FloatArray:
        """Nearest-cell heights of one map at points ``(x, y)``; wraps around the torus."""
        grid = self.elevation if layer == "elevation" else self.visual
        return np.asarray(grid.ravel()[self.cell_index(x, y)])

    def kind_at(self, x: npt.NDArray[np.floating], y: npt.NDArray[np.floating]
                ) -> npt.NDArray[np.int8]:
        """The :data:`KIND_CODES` of the features covering points ``(x, y)`` (0: none)."""
        return np.asarray(self.kind_map.ravel()[self.cell_index(x, y)])

    def padded_index(self, x: FloatArray, y: FloatArray) -> npt.NDArray[np.int32]:
        """Flat index into the padded maps for points within ``pad`` cells of ``[0, size)``.

        The caller guarantees the range (sensor rays from a wrapped position are never longer than
        the margin), which is what lets ray marching skip the modulo.
        """
        inv = np.float32(1.0 / self.resolution)
        off = np.float32(self.pad)
        ix = (x * inv + off).astype(np.int32)
        iy = (y * inv + off).astype(np.int32)
        iy *= self.cells + 2 * self.pad
        iy += ix
        return iy

    def distance_to(
        self, x: npt.NDArray[np.float64], y: npt.NDArray[np.float64],
        kinds: frozenset[str] | set[str] | tuple[str, ...],
    ) -> npt.NDArray[np.float64]:
        """Distance (metres) from each point to the edge of the nearest obstacle of ``kinds``;
        see :func:`obstacle_distance`."""
        return obstacle_distance(self.obstacles, x, y, self.size, self.obstacles.mask(kinds))


def obstacle_distance(
    ob: Obstacles, x: npt.NDArray[np.float64], y: npt.NDArray[np.float64], size: float,
    select: npt.NDArray[np.bool_] | None = None,
) -> npt.NDArray[np.float64]:
    """Distance (metres) from each point to the edge of the nearest selected obstacle.

    Discs (mounds, pits) give ``|p - c| - r``, blocks the distance to the box; negative inside.
    Toroidal. ``inf`` where nothing is selected. Shape: that of ``x`` and ``y`` broadcast.
    """
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    sel = np.ones(len(ob), bool) if select is None else select
    if not sel.any():
        return np.full(np.broadcast(x, y).shape, np.inf)
    dx = wrap_delta(x[..., None] - ob.x[sel], size)  # (..., k)
    dy = wrap_delta(y[..., None] - ob.y[sel], size)
    disc = np.hypot(dx, dy) - ob.radius[sel]
    c, s = np.cos(ob.yaw[sel]), np.sin(ob.yaw[sel])
    u = np.abs(dx * c + dy * s) - ob.half[sel, 0]
    v = np.abs(-dx * s + dy * c) - ob.half[sel, 1]
    outside = np.hypot(np.maximum(u, 0.0), np.maximum(v, 0.0))
    box = outside + np.minimum(np.maximum(u, v), 0.0)
    d = np.where(ob.box[sel], box, disc)
    return np.asarray(d.min(axis=-1))


def wrap_delta(d: npt.NDArray[np.float64], size: float) -> npt.NDArray[np.float64]:
    """Coordinate differences taken the short way round a torus of side ``size``: in [-size/2,
    size/2)."""
    return np.asarray((d + 0.5 * size) % size - 0.5 * size)


# --- rasterisation -------------------------------------------------------------------------------


def build_world(spec: WorldSpec, pad_m: float = 42.0) -> World:
    """Rasterise ``spec`` into a :class:`World`. Deterministic in ``spec`` (its ``seed``).

    ``pad_m`` is the margin (metres) kept around the padded maps: the longest sensor ray must not
    exceed it. Cost: a few milliseconds for the thesis's worlds (400 x 400 cells, ~100 features).
    """
    n = int(round(spec.size / spec.resolution))
    rng = np.random.default_rng(spec.seed)
    centres = np.asarray((np.arange(n) + 0.5) * spec.resolution, np.float64)
    ground = _relief(centres, spec, rng)
    texture = (1.0 + spec.texture * rng.standard_normal((n, n), np.float32)).astype(np.float32)

    elevation = ground.copy()
    visual = ground.copy()
    colour = np.empty((n, n, 3), np.float32)
    colour[:] = spec.ground_colour
    kind_map = np.zeros((n, n), np.int8)
    road: Road | None = None

    for f in spec.features:  # roads are surfaces: painted first, everything else stands on them
        if isinstance(f, Road):
            _paint_road(f, centres, spec.size, colour)
            if f.follow:
                road = f
    for f in spec.features:
        if isinstance(f, Mound):
            _mound(f, spec, ground, elevation, visual, colour, kind_map)
        elif isinstance(f, Block):
            _block(f, spec, ground, elevation, visual, colour, kind_map)
        elif isinstance(f, Pit):
            _pit(f, spec, ground, elevation, visual, colour, kind_map)
    colour = np.clip(colour * texture[..., None], 0.0, 1.0).astype(np.float32)

    pad = int(math.ceil(pad_m / spec.resolution))
    if pad > n:
        raise SpecError(f"sensor margin {pad_m} m exceeds the world size {spec.size} m")
    padded_visual = np.pad(visual, pad, mode="wrap").ravel()
    padded_colour = np.stack([np.pad(colour[..., b], pad, mode="wrap").ravel() for b in range(3)])
    return World(
        spec=spec, elevation=elevation, visual=visual, colour=colour, kind_map=kind_map,
        obstacles=obstacles_of(spec), road=road, pad=pad,
        padded_visual=np.ascontiguousarray(padded_visual),
        padded_colour=np.ascontiguousarray(padded_colour),
    )


def _relief(centres: npt.NDArray[np.float64], spec: WorldSpec, rng: np.random.Generator
            ) -> FloatArray:
    """Four sine undulations with whole wave numbers (up to 6 per side) so the torus stays
    seamless. ``sin(u + v) = sin u cos v + cos u sin v`` makes each one two outer products."""
    n = centres.size
    z = np.zeros((n, n))
    if spec.relief > 0:
        for _ in range(4):
            kx, ky = rng.integers(-6, 7, 2)
            if kx == 0 and ky == 0:
                kx = 2
            phase = rng.uniform(0, 2 * math.pi)
            u = 2 * math.pi * kx * centres / spec.size  # along x (columns)
            v = 2 * math.pi * ky * centres / spec.size + phase  # along y (rows)
            z += spec.relief * (np.outer(np.cos(v), np.sin(u)) + np.outer(np.sin(v), np.cos(u)))
    return z.astype(np.float32)


def _window(x: float, y: float, reach: float, spec: WorldSpec) -> tuple[
    npt.NDArray[np.intp], npt.NDArray[np.intp], npt.NDArray[np.float64], npt.NDArray[np.float64]
]:
    """Cells within ``reach`` metres (a square) of ``(x, y)``: wrapped row and column indices and
    the offsets of their centres from the point (true offsets, never wrapped)."""
    n = int(round(spec.size / spec.resolution))
    r = spec.resolution
    k = int(math.ceil(reach / r)) + 1
    ix0, iy0 = int(math.floor(x / r)), int(math.floor(y / r))
    cols = np.arange(ix0 - k, ix0 + k + 1)
    rows = np.arange(iy0 - k, iy0 + k + 1)
    dx = np.asarray((cols + 0.5) * r - x, np.float64)
    dy = np.asarray((rows + 0.5) * r - y, np.float64)
    return rows % n, cols % n, dx[None, :], dy[:, None]


def _mound(f: Mound, spec: WorldSpec, ground: FloatArray, elevation: FloatArray,
           visual: FloatArray, colour: FloatArray, kind_map: npt.NDArray[np.int8]) -> None:
    rows, cols, dx, dy = _window(f.x, f.y, f.radius, spec)
    q = (dx**2 + dy**2) / f.radius**2
    # a paraboloid dome: 1 m high and 2 m across is steep at the rim, as a dumped mound is
    profile = f.height * np.clip(1.0 - q, 0.0, None)
    inside = q < 1.0
    ix = np.ix_(rows, cols)
    top = (ground[ix] + profile).astype(np.float32)
    visual[ix] = np.where(inside, np.maximum(visual[ix], top), visual[ix])
    if f.kind == "dirt":
        elevation[ix] = np.where(inside, np.maximum(elevation[ix], top), elevation[ix])
        rgb = f.colour or spec.ground_colour
    else:
        rgb = f.colour or VEGETATION_GREEN
    colour[ix] = np.where(inside[..., None], np.asarray(rgb, np.float32), colour[ix])
    kind_map[ix] = np.where(inside, KIND_CODES[f.kind], kind_map[ix])


def _block(f: Block, spec: WorldSpec, ground: FloatArray, elevation: FloatArray,
           visual: FloatArray, colour: FloatArray, kind_map: npt.NDArray[np.int8]) -> None:
    rows, cols, dx, dy = _window(f.x, f.y, 0.5 * math.hypot(f.length, f.width), spec)
    c, s = math.cos(f.yaw), math.sin(f.yaw)
    inside = (np.abs(dx * c + dy * s) <= 0.5 * f.length) & (np.abs(-dx * s + dy * c) <= 0.5 * f.width)
    ix = np.ix_(rows, cols)
    base = float(ground.ravel()[_flat(f.x, f.y, spec)])
    top = np.float32(base + f.height)  # a flat top, level even on sloping ground
    elevation[ix] = np.where(inside, np.maximum(elevation[ix], top), elevation[ix])
    visual[ix] = np.where(inside, np.maximum(visual[ix], top), visual[ix])
    colour[ix] = np.where(inside[..., None], np.asarray(f.colour, np.float32), colour[ix])
    kind_map[ix] = np.where(inside, KIND_CODES["block"], kind_map[ix])


def _pit(f: Pit, spec: WorldSpec, ground: FloatArray, elevation: FloatArray,
         visual: FloatArray, colour: FloatArray, kind_map: npt.NDArray[np.int8]) -> None:
    rows, cols, dx, dy = _window(f.x, f.y, f.radius, spec)
    inside = dx**2 + dy**2 < f.radius**2
    ix = np.ix_(rows, cols)
    bottom = np.float32(float(ground.ravel()[_flat(f.x, f.y, spec)]) - f.depth)
    elevation[ix] = np.where(inside, bottom, elevation[ix])
    visual[ix] = np.where(inside, bottom, visual[ix])
    colour[ix] = np.where(inside[..., None], np.asarray(f.colour, np.float32), colour[ix])
    kind_map[ix] = np.where(inside, KIND_CODES["pit"], kind_map[ix])


def _paint_road(f: Road, centres: npt.NDArray[np.float64], size: float, colour: FloatArray
                ) -> None:
    along = centres[:, None] if f.axis == "ns" else centres[None, :]  # rows are y, columns x
    across = centres[None, :] if f.axis == "ns" else centres[:, None]
    centre, slope = f.centre(along, size)
    # perpendicular distance to the centre line, to first order in the curve's curvature:
    # the across-offset shrinks by cos(atan(slope)) when measured square to the road
    lateral = np.abs(wrap_delta(across - centre, size)) / np.sqrt(1.0 + slope**2)
    colour[lateral <= 0.5 * f.width] = f.colour
    if f.line_width > 0:
        colour[lateral <= 0.5 * f.line_width] = f.line_colour


def _flat(x: float, y: float, spec: WorldSpec) -> int:
    n = int(round(spec.size / spec.resolution))
    return (int(math.floor(y / spec.resolution)) % n) * n + int(math.floor(x / spec.resolution)) % n


def obstacles_of(spec: WorldSpec) -> Obstacles:
    """The discrete features of ``spec`` as :class:`Obstacles`, without rasterising anything."""
    rows: list[tuple[int, float, float, float, float, float, float, bool]] = []
    for f in spec.features:
        if isinstance(f, Mound):
            rows.append((KIND_CODES[f.kind], f.x, f.y, f.radius, f.radius, f.radius, 0.0, False))
        elif isinstance(f, Pit):
            rows.append((KIND_CODES["pit"], f.x, f.y, f.radius, f.radius, f.radius, 0.0, False))
        elif isinstance(f, Block):
            rows.append((KIND_CODES["block"], f.x, f.y, 0.5 * math.hypot(f.length, f.width),
                         0.5 * f.length, 0.5 * f.width, f.yaw, True))
    a = np.array([r[1:7] for r in rows], np.float64).reshape(-1, 6)
    return Obstacles(
        kind=np.array([r[0] for r in rows], np.int8),
        x=a[:, 0] % spec.size, y=a[:, 1] % spec.size, radius=a[:, 2],
        half=np.ascontiguousarray(a[:, 3:5]), yaw=a[:, 5],
        box=np.array([r[7] for r in rows], bool),
    )
