"""Laser and camera images: layout, what they see, and what the wheels feel."""

from __future__ import annotations

import numpy as np
import pytest

from mammoth_core.sim.sensors import INPUTS, LASER, render, split_inputs
from mammoth_core.sim.vehicle import NAVLAB, Poses, contact
from mammoth_core.sim.world import Mound, WorldSpec, build_world
from tests.mammoth_core.sim.helpers import ahead_of, pose


def test_layout_and_range(flat_spec):
    w = build_world(flat_spec)
    x = render(w, pose(50, 50), rng=np.random.default_rng(0))
    assert x.shape == (1, INPUTS) and x.dtype == np.float32
    assert 0.0 <= x.min() and x.max() <= 1.0
    rng_img, colour = split_inputs(render(w, pose(50, 50)))
    # flat ground: the top row is beyond reach (1.0), range falls towards the bottom row,
    # identical across columns; the colour image is the ground's colour everywhere
    assert rng_img[0, 0].min() == 1.0
    assert np.all(np.diff(rng_img[0].mean(axis=1)) <= 1e-6)
    assert rng_img[0, -1, 0] == pytest.approx(2.0 / np.sin(np.radians(33)) / LASER.reach, abs=0.01)
    assert np.ptp(rng_img[0], axis=1).max() < 1e-5
    np.testing.assert_allclose(colour[0], np.broadcast_to(w.spec.ground_colour, colour[0].shape),
                               atol=1e-6)


def test_sensors_see_vegetation_in_colour_and_range(two_mounds_spec):
    w = build_world(two_mounds_spec)
    flat = build_world(WorldSpec((), texture=0.0))
    rng_img, colour = split_inputs(render(w, pose(40, 50)))
    rng_flat, colour_flat = split_inputs(render(flat, pose(40, 50)))
    nearer = rng_flat[0] - rng_img[0]  # (16, 64): positive where something is nearer
    left, right = nearer[:, :32], nearer[:, 32:]
    # both mounds are nearer than the ground in the range image: dirt left, vegetation right
    assert left.max() > 0.2 and right.max() > 0.2
    # in colour only the vegetation shows (right half, green); dirt is ground-coloured
    greener = colour[0, :, :, 1] - colour_flat[0, :, :, 1]
    assert greener[:, 10:].max() > 0.05
    assert np.abs(colour[0, :, :10] - colour_flat[0, :, :10]).max() < 1e-6
    hue = colour[0][greener > 0.05]
    assert np.all(hue[:, 1] > hue[:, 0])  # green dominates where vegetation is seen


def test_the_wheels_do_not_feel_vegetation():
    veg = build_world(WorldSpec((Mound(50, 50, radius=3.0, kind="vegetation"),), texture=0.0))
    dirt = build_world(WorldSpec((Mound(50, 50, radius=3.0, kind="dirt"),), texture=0.0))
    p = pose(50 - 0.5 * NAVLAB.wheelbase, 50.0)  # the front wheels on the mound's top
    z_veg, pitch_veg, _ = contact(p, veg)
    z_dirt, pitch_dirt, _ = contact(p, dirt)
    assert z_veg[0] == pytest.approx(NAVLAB.sensor_height) and pitch_veg[0] == 0.0
    assert z_dirt[0] > NAVLAB.sensor_height + 0.3 and pitch_dirt[0] > 0.1  # nose up
    # ...yet the sensors see it: 6 m before it, the vegetation is as near as the dirt
    before = pose(50 - 3.0 - 6.0 - 0.5 * NAVLAB.length, 50.0)
    seen_veg, seen_dirt = (split_inputs(render(w, before))[0][0] for w in (veg, dirt))
    flat = split_inputs(render(build_world(WorldSpec((), texture=0.0)), before))[0][0]
    assert (flat - seen_veg)[:, 28:36].max() > 0.2
    np.testing.assert_allclose(seen_veg, seen_dirt, atol=1e-6)


def test_render_wraps_round_the_torus():
    # the same scene, once in the middle of the world and once across its corner
    def scene(ox: float, oy: float) -> WorldSpec:
        mx, my = ahead_of(ox, oy, 6.0, 1.0)
        return WorldSpec((Mound(mx % 100, my % 100, kind="dirt"),
                          Mound((mx + 4) % 100, (my + 3) % 100, kind="vegetation")),
                         texture=0.0)

    middle = render(build_world(scene(40.0, 50.0)), pose(40.0, 50.0))
    corner = render(build_world(scene(96.0, 99.0)), pose(96.0, 99.0))
    np.testing.assert_allclose(middle, corner, atol=1e-5)
    # a pose given off the map is the same place
    w = build_world(scene(96.0, 99.0))
    np.testing.assert_allclose(render(w, pose(96.0, 99.0)), render(w, pose(-4.0, -1.0)), atol=1e-5)


def test_batch_equals_one_by_one_and_noise_is_seeded(two_mounds_spec):
    w = build_world(two_mounds_spec)
    rng = np.random.default_rng(0)
    poses = Poses(rng.uniform(0, 100, 40), rng.uniform(0, 100, 40), rng.uniform(-3, 3, 40))
    batch = render(w, poses, chunk=16)
    one = np.concatenate([render(w, poses.take(slice(i, i + 1))) for i in range(40)])
    np.testing.assert_allclose(batch, one, atol=1e-6)
    a = render(w, poses, rng=np.random.default_rng(5))
    b = render(w, poses, rng=np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    assert 0.0 < np.abs(a - batch).mean() < 0.02


def test_vectorised_march_matches_the_per_ray_oracle():
    """Every ray of :func:`render` against :func:`trace_ray` marched 5 cm at a time, in a world
    of mounds, blocks and pits, from poses tilted by the terrain."""
    from mammoth_core.sim.scenarios import SCENARIOS
    from mammoth_core.sim.sensors import sensor_origin, trace_ray

    spec = SCENARIOS["road_obstacles"].world_spec(np.random.default_rng(0))
    w = build_world(WorldSpec(spec.features + tuple(
        Mound(50 + 6 * i, 40 + 5 * (i % 3), kind="vegetation" if i % 2 else "dirt")
        for i in range(6)), relief=0.1, texture=0.0))
    rng = np.random.default_rng(1)
    errors = []
    for _ in range(6):
        x, y, h = 45 + rng.uniform(-5, 5), 30 + rng.uniform(-5, 5), rng.uniform(0.2, 1.2)
        img = split_inputs(render(w, pose(x, y, h)))[0][0]
        origin = sensor_origin(w, x, y, h)
        for _ in range(40):
            r, c = int(rng.integers(16)), int(rng.integers(64))
            errors.append(abs(float(img[r, c]) - trace_ray(w, origin, h, r, c)))
    errors_m = np.asarray(errors) * LASER.reach
    # the renderer steps 25 cm and interpolates, the oracle steps 5 cm: they agree to within a
    # few centimetres, and to a renderer step where a ray grazes an edge
    assert np.median(errors_m) < 0.05
    assert errors_m.max() < 0.5
