"""Simulated ERIM laser range finder (16 x 64) and colour camera (15 x 20 x 3) by ray marching.

Geometry (both sensors at the vehicle's front centre, ``VehicleSpec.sensor_height`` above the
ground, looking straight ahead; angles are *depressions*, positive below the horizontal):

=============  =====  ====  ==========  =====================  ==========================
sensor         rows   cols  horizontal  row centres            reach
=============  =====  ====  ==========  =====================  ==========================
laser (range)  16     64    80 deg      3 .. 33 deg, 2 apart   19.5 m (the ERIM's 64 ft)
camera (RGB)   15     20    80 deg      4 .. 46 deg, 3 apart   40 m, 3 x 3 rays per pixel
=============  =====  ====  ==========  =====================  ==========================

At 2 m the laser's rows meet flat ground from 38 m (top row: beyond reach, so 1.0) down to 3 m;
a 1 m mound 10 m ahead covers ~9 columns and the rows between 5.7 and 12 deg. The camera's top row
sees the ground 28 m ahead and its bottom row 2 m ahead, so it never sees the sky on level
ground. Both share the 80 deg field of view the IODA uses, so whatever the teacher reacts to is
in both images. Column 0 is the leftmost, row 0 the top.

Values: range = euclidean distance to the first surface hit / 19.5 m, clipped to [0, 1] (1 = no
return within reach), so nearer is smaller; colour = the hit cell's RGB in [0, 1], averaged over
the pixel's 3 x 3 rays (a ray still pointing down at 40 m takes the ground's colour there, one
pointing up, as a pitched-up vehicle's top rows may, the sky's). Gaussian sensor noise (``noise``) is
added and the result clipped to [0, 1]. Exemplar layout (:func:`render`): 1024 range values
(row-major 16 x 64), then 300 red, 300 green and 300 blue values (each row-major 15 x 20).

Ray marching over a 2.5D map (the "voxel space" trick): every ray of one image *column* shares
the column's ground track, so the visual elevation is sampled once per column at horizontal
distances ``t_k``. A surface point ``k`` is seen at depression ``atan((z0 - h_k) / t_k)`` and a ray
of depression ``theta`` has hit the surface by step ``k`` iff ``theta >= min_{j<=k} atan((z0 -
h_j) / t_j)``. With that running minimum, the first hit of *every* row follows from one
histogram of how many rows each step still lets through, instead of marching each ray. Vehicle
pitch and roll tilt column ``c`` (azimuth ``phi``, positive to the left) up by ``pitch cos phi +
roll sin phi`` to first order; that shifts the column's depressions and keeps the trick exact
otherwise. The hit distance is refined by linear interpolation between the two samples that
bracket it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import numpy.typing as npt

from mammoth_core.exceptions import SpecError
from mammoth_core.sim.vehicle import NAVLAB, Poses, VehicleSpec, contact, front
from mammoth_core.sim.world import SKY, World

__all__ = [
    "SensorSpec",
    "LASER",
    "CAMERA",
    "RANGE_SHAPE",
    "COLOUR_SHAPE",
    "RANGE_INPUTS",
    "COLOUR_INPUTS",
    "INPUTS",
    "render",
    "split_inputs",
    "sensor_origin",
    "trace_ray",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SensorSpec:
    """One imaging sensor: ``rows`` x ``cols`` pixels over ``h_fov`` degrees of azimuth and
    depressions ``top`` .. ``bottom`` degrees (row centres), marched to ``reach`` metres
    horizontally with steps of ``near_step`` up to ``near`` metres and ``far_step`` beyond.
    ``supersample`` rays per pixel side are averaged. ``noise`` is the standard deviation of the
    Gaussian noise added to the normalised values."""

    rows: int
    cols: int
    h_fov: float
    top: float
    bottom: float
    reach: float
    supersample: int = 1
    near: float = 12.0
    near_step: float = 0.25
    far_step: float = 0.5
    noise: float = 0.01


LASER = SensorSpec(rows=16, cols=64, h_fov=80.0, top=3.0, bottom=33.0, reach=19.5, near=19.5)
CAMERA = SensorSpec(rows=15, cols=20, h_fov=80.0, top=4.0, bottom=46.0, reach=40.0, supersample=3)
RANGE_SHAPE = (LASER.rows, LASER.cols)
COLOUR_SHAPE = (3, CAMERA.rows, CAMERA.cols)
RANGE_INPUTS = LASER.rows * LASER.cols  # 1024
COLOUR_INPUTS = 3 * CAMERA.rows * CAMERA.cols  # 900
INPUTS = RANGE_INPUTS + COLOUR_INPUTS  # 1924


@dataclass(frozen=True)
class _Rays:
    """Precomputed ray table of one sensor (all sub-rays)."""

    cos_az: F32  # (C,) azimuth of each (sub-)column, positive to the left
    sin_az: F32
    t: F32  # (S,) horizontal sample distances
    theta0: float  # depression of the first (sub-)row, radians
    dtheta: float  # spacing of (sub-)rows, radians
    rows: int  # sub-rows
    tan_theta: F32  # (R,)
    cos_theta: F32


@lru_cache(maxsize=8)
def _rays(spec: SensorSpec) -> _Rays:
    ss = spec.supersample
    cols, rows = spec.cols * ss, spec.rows * ss
    dcol = math.radians(spec.h_fov) / cols
    az = math.radians(spec.h_fov) / 2 - (np.arange(cols) + 0.5) * dcol  # left first
    drow_pixel = math.radians(spec.bottom - spec.top) / max(spec.rows - 1, 1)
    dtheta = drow_pixel / ss
    theta0 = math.radians(spec.top) - drow_pixel / 2 + dtheta / 2
    theta = theta0 + dtheta * np.arange(rows)
    near = np.arange(spec.near_step, min(spec.near, spec.reach) + 1e-9, spec.near_step)
    far = np.arange(near[-1] + spec.far_step, spec.reach + 1e-9, spec.far_step)
    t = np.concatenate([near, far])
    return _Rays(
        cos_az=np.cos(az).astype(np.float32), sin_az=np.sin(az).astype(np.float32),
        t=t.astype(np.float32), theta0=theta0, dtheta=dtheta, rows=rows,
        tan_theta=np.tan(theta).astype(np.float32), cos_theta=np.cos(theta).astype(np.float32),
    )


def _march(world: World, rays: _Rays, fx: F32, fy: F32, heading: F64, z0: F32,
           pitch: F64, roll: F64) -> tuple[F32, npt.NDArray[np.bool_], F32, F32]:
    """First hits of every ray of one sensor for ``n`` sensor poses.

    Returns the horizontal hit distance ``(n, C, R)``, whether the ray hit within reach, and the
    tangent and cosine of each ray's depression in the world (after the vehicle's tilt).
    """
    n, c_cols, r_rows, s_steps = fx.size, rays.cos_az.size, rays.rows, rays.t.size
    ch, sh = np.cos(heading).astype(np.float32), np.sin(heading).astype(np.float32)
    ca = ch[:, None] * rays.cos_az - sh[:, None] * rays.sin_az  # (n, C) ray direction, world
    sa = sh[:, None] * rays.cos_az + ch[:, None] * rays.sin_az
    t = rays.t[:, None, None]  # (S, 1, 1)
    x = fx[:, None] + t * ca  # (S, n, C)
    y = fy[:, None] + t * sa
    h = np.take(world.padded_visual, world.padded_index(x, y))  # (S, n, C) visual elevation
    # tangent of the depression at which each sampled surface point is seen, running minimum
    m = (z0[:, None] - h) / t
    for step in range(1, s_steps):  # a Python loop over steps: each is a vectorised row
        np.minimum(m[step - 1], m[step], out=m[step])
    tilt = (pitch[:, None] * rays.cos_az + roll[:, None] * rays.sin_az).astype(np.float32)  # (n, C)
    # rows a sample still lets through: those with depression theta_r < atan(m) + tilt
    through = np.ceil((np.arctan(m) + tilt - np.float32(rays.theta0)) / np.float32(rays.dtheta))
    np.clip(through, 0, r_rows, out=through)
    block = (np.arange(n * c_cols, dtype=np.int64) * (r_rows + 1)).reshape(n, c_cols)
    counts = np.bincount((block + through.astype(np.int64)).ravel(),
                         minlength=n * c_cols * (r_rows + 1)).reshape(n, c_cols, r_rows + 1)
    # steps before row r's first hit = samples letting more than r rows through
    k_hit = s_steps - np.cumsum(counts, axis=2)[:, :, :r_rows]  # (n, C, R)
    hit = k_hit < s_steps

    # refine: the hit lies between samples k-1 (ray above the surface) and k (at or below it)
    k = np.minimum(k_hit, s_steps - 1)
    kp = np.maximum(k - 1, 0)
    cell = np.arange(n * c_cols).reshape(n, c_cols, 1)  # flat (n, C) position within one step
    flat_h = h.reshape(-1)
    depression = np.arctan(rays.tan_theta)[None, None, :] - tilt[:, :, None]  # (n, C, R)
    tan_w = np.tan(depression).astype(np.float32)
    cos_w = np.cos(depression).astype(np.float32)
    tk, tp = rays.t[k], rays.t[kp]
    zc = z0[:, None, None]
    f_k = zc - tk * tan_w - np.take(flat_h, k * (n * c_cols) + cell)
    f_p = zc - tp * tan_w - np.take(flat_h, kp * (n * c_cols) + cell)
    denom = f_p - f_k
    frac = np.clip(np.divide(f_p, denom, out=np.zeros_like(f_p), where=denom > 0), 0.0, 1.0)
    t_hit = np.where(k_hit == 0, rays.t[0], tp + frac * (tk - tp)).astype(np.float32)
    return t_hit, hit, tan_w, cos_w


def render(world: World, poses: Poses, vehicle: VehicleSpec = NAVLAB,
           rng: np.random.Generator | None = None, laser: SensorSpec = LASER,
           camera: SensorSpec = CAMERA, chunk: int = 32) -> F32:
    """Sensor images of ``poses`` in ``world``: float32 ``(n, 1924)`` in [0, 1].

    Layout as the module docstring says (range 16 x 64, then red, green, blue 15 x 20). ``rng``
    draws the sensor noise; ``None`` renders noise-free images. Deterministic given ``rng``'s
    state. Poses are processed ``chunk`` at a time to keep the working set in cache.
    """
    n = len(poses)
    out = np.empty((n, laser.rows * laser.cols + 3 * camera.rows * camera.cols), np.float32)
    lr, cr = _rays(laser), _rays(camera)
    longest = max(float(lr.t[-1]), float(cr.t[-1]))
    if longest > world.pad * world.resolution:
        raise SpecError(f"sensor reach {longest} m exceeds the world's {world.pad} cell margin")
    z0, pitch, roll = contact(poses, world, vehicle)
    fx, fy = front(poses, vehicle)
    fx32 = (fx % world.size).astype(np.float32)
    fy32 = (fy % world.size).astype(np.float32)
    n_range = laser.rows * laser.cols
    ss = camera.supersample
    sky = np.asarray(SKY, np.float32)
    for i in range(0, n, chunk):
        s = slice(i, min(i + chunk, n))
        m = s.stop - s.start
        args = (fx32[s], fy32[s], poses.heading[s], z0[s].astype(np.float32), pitch[s], roll[s])

        t_hit, hit, _, cos_w = _march(world, lr, *args)
        rng_img = np.where(hit, t_hit / cos_w / np.float32(laser.reach), np.float32(1.0))
        out[s, :n_range] = np.minimum(rng_img, 1.0).transpose(0, 2, 1).reshape(m, -1)

        t_hit, hit, tan_w, _ = _march(world, cr, *args)
        # a ray that still points down at the end of its reach sees distant ground, not sky
        far = ~hit & (tan_w > 0)
        t_hit = np.where(far, cr.t[-1], t_hit)
        hit = hit | far
        ch = np.cos(poses.heading[s]).astype(np.float32)[:, None]
        sh = np.sin(poses.heading[s]).astype(np.float32)[:, None]
        ca = (ch * cr.cos_az - sh * cr.sin_az)[:, :, None]
        sa = (sh * cr.cos_az + ch * cr.sin_az)[:, :, None]
        hx = args[0][:, None, None] + t_hit * ca
        hy = args[1][:, None, None] + t_hit * sa
        where = world.padded_index(hx, hy)  # (m, C, R) cells hit
        planes = out[s, n_range:].reshape(m, 3, camera.rows, camera.cols)
        for band in range(3):
            rays = np.where(hit, np.take(world.padded_colour[band], where), sky[band])
            # average the ss x ss rays of each pixel: sub-columns, then sub-rows
            pix = rays.reshape(m, camera.cols, ss, camera.rows, ss).sum(axis=2).sum(axis=3)
            planes[:, band] = pix.transpose(0, 2, 1) / np.float32(ss * ss)
        out[s, n_range:] = planes.reshape(m, -1)
    if rng is not None:
        if laser.noise > 0:
            out[:, :n_range] += rng.normal(0.0, laser.noise, (n, n_range)).astype(np.float32)
        if camera.noise > 0:
            out[:, n_range:] += rng.normal(0.0, camera.noise, (n, out.shape[1] - n_range)).astype(
                np.float32)
        np.clip(out, 0.0, 1.0, out=out)
    return out


def split_inputs(inputs: F32) -> tuple[F32, F32]:
    """Exemplar rows ``(n, 1924)`` as images: range ``(n, 16, 64)`` and colour ``(n, 15, 20, 3)``."""
    x = np.asarray(inputs, np.float32).reshape(-1, INPUTS)
    rng_img = x[:, :RANGE_INPUTS].reshape(-1, *RANGE_SHAPE)
    colour = x[:, RANGE_INPUTS:].reshape(-1, *COLOUR_SHAPE).transpose(0, 2, 3, 1)
    return rng_img, colour



def sensor_origin(world: World, x: float, y: float, heading: float,
                  vehicle: VehicleSpec = NAVLAB) -> tuple[float, float, float, float, float]:
    """Where one vehicle's sensors are: front-centre ``x``, ``y``, height, pitch and roll."""
    p = Poses(np.array([x]), np.array([y]), np.array([heading]))
    z0, pitch, roll = (float(v[0]) for v in contact(p, world, vehicle))
    fx, fy = (float(v[0]) for v in front(p, vehicle))
    return fx, fy, z0, pitch, roll


def trace_ray(world: World, origin: tuple[float, float, float, float, float], heading: float,
              row: int, col: int, spec: SensorSpec = LASER, step: float = 0.05) -> float:
    """The normalised range of one laser pixel (``row``, ``col``, its centre ray) from
    ``origin`` (:func:`sensor_origin`), marched in plain Python ``step`` metres at a time: the
    slow, obvious oracle :func:`render` is tested and benchmarked against. Same geometry and
    tilt rule as the module docstring; no noise."""
    fx, fy, z0, pitch, roll = origin
    dcol = math.radians(spec.h_fov) / spec.cols
    az = math.radians(spec.h_fov) / 2 - (col + 0.5) * dcol
    drow = math.radians(spec.bottom - spec.top) / max(spec.rows - 1, 1)
    depression = math.radians(spec.top) + row * drow - (pitch * math.cos(az) + roll * math.sin(az))
    dx, dy = math.cos(heading + az), math.sin(heading + az)
    slope = math.tan(depression)
    grid = world.visual
    n, res = world.cells, world.resolution
    t = step
    while t <= spec.reach:
        ix = int(math.floor((fx + t * dx) / res)) % n
        iy = int(math.floor((fy + t * dy) / res)) % n
        if z0 - t * slope <= grid[iy, ix]:
            return min(1.0, t / math.cos(depression) / spec.reach)
        t += step
    return 1.0
