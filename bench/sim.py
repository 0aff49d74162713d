"""Malsim-lite benchmark: data generation and closed-loop driving, each against a baseline
measured in the same run.

    python bench/sim.py                    # conflicting_site2, 1000 + 1000 exemplars
    python bench/sim.py --scenario conflicting_random --repeats 5

1. **Data generation** — ``make_dataset(scenario, 1000)`` (1000 training + 1000 test exemplars:
   IODA driving, balancing, rendering). Baseline: laser rays marched one at a time in plain
   Python (:func:`mammoth_core.sim.sensors.trace_ray`, at the renderer's own 25 cm step, sensor
   pose precomputed), timed over a few hundred rays and scaled to every ray the data set renders
   (1024 laser rays plus 2700 camera sub-rays per exemplar). Ratio = baseline / vectorised
   render time (the baseline stops at the first hit; the vectorised march samples every step).
2. **Closed loop** — ``drive(mlp_policy(1924-6-11), scenario)`` with 16 vehicles in parallel
   against the unbatched single-vehicle loop (``vehicles=1``), cycles per second.

Timings are the best of ``--repeats`` runs (this machine is shared: the best is the least
disturbed). Nothing here asserts a speed. Prints a table, then the figures as JSON.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import numpy as np
import torch

import mammoth_core._numerics  # noqa: F401  (flush denormals before torch starts its threads)
from mammoth_core.sim.data import make_dataset
from mammoth_core.sim.driving import drive, mlp_policy
from mammoth_core.sim.fleet import world_of
from mammoth_core.sim.scenarios import scenario, start_poses
from mammoth_core.sim.sensors import CAMERA, LASER, render, sensor_origin, trace_ray


def best_of(repeats: int, fn: Callable[[], object]) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="conflicting_site2")
    ap.add_argument("--exemplars", type=int, default=1000)
    ap.add_argument("--rays", type=int, default=300, help="rays the per-ray baseline marches")
    ap.add_argument("--cycles", type=int, default=4000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    n = args.exemplars
    make_dataset(args.scenario, 20, seed=99)  # warm imports and caches

    # 1. data generation, and rendering alone (as many poses as the data set renders)
    generate = best_of(args.repeats, lambda: make_dataset(args.scenario, n, seed=1))
    rays_per_exemplar = LASER.rows * LASER.cols + CAMERA.rows * CAMERA.cols * CAMERA.supersample**2
    rays_total = 2 * n * rays_per_exemplar

    sc = scenario(args.scenario)
    spec = sc.world_spec(np.random.default_rng(0))
    world = world_of(spec)
    rng = np.random.default_rng(0)
    poses = start_poses(sc, spec, rng, 2 * n)
    render_s = best_of(args.repeats, lambda: render(world, poses, rng=rng))
    probes = []
    for _ in range(args.rays):  # sensor poses are set up outside the timing: only marching counts
        x, y, h = rng.uniform(0, 100), rng.uniform(0, 100), rng.uniform(-np.pi, np.pi)
        probes.append((sensor_origin(world, x, y, h), h, int(rng.integers(LASER.rows)),
                       int(rng.integers(LASER.cols))))
    naive = best_of(args.repeats, lambda: [trace_ray(world, *p, step=LASER.near_step)
                                           for p in probes])
    naive_per_ray = naive / args.rays
    naive_total = naive_per_ray * rays_total

    # 2. closed loop with a small net
    torch.manual_seed(0)
    w = [torch.randn(6, 1924) * 0.02, torch.randn(11, 6) * 0.5]
    b = [torch.zeros(6), torch.zeros(11)]
    policy = mlp_policy(w, b, ["sigmoid", "sigmoid"])
    batched = best_of(args.repeats, lambda: drive(policy, args.scenario, args.cycles, seed=1,
                                                  vehicles=16))
    single_cycles = max(200, args.cycles // 10)
    single = best_of(args.repeats, lambda: drive(policy, args.scenario, single_cycles, seed=1,
                                                 vehicles=1))
    fig = {
        "scenario": args.scenario,
        "exemplars": f"{n} + {n}",
        "generate_s": generate,
        "render_s": render_s,
        "rays_rendered": rays_total,
        "vectorised_ns_per_ray": 1e9 * render_s / rays_total,
        "naive_ns_per_ray": 1e9 * naive_per_ray,
        "naive_render_estimate_s": naive_total,
        "render_speedup": naive_total / render_s,
        "drive_cycles_per_s_16_vehicles": args.cycles / batched,
        "drive_cycles_per_s_1_vehicle": single_cycles / single,
        "drive_speedup": (args.cycles / batched) / (single_cycles / single),
    }
    print(f"Malsim-lite on {args.scenario} (best of {args.repeats})")
    print(f"  data generation {n} + {n} exemplars: {fig['generate_s']:.2f} s "
          f"(rendering {2 * n} poses alone: {fig['render_s']:.2f} s, {rays_total:,} rays)")
    print(f"    vectorised march  {fig['vectorised_ns_per_ray']:9.0f} ns/ray")
    print(f"    per-ray Python    {fig['naive_ns_per_ray']:9.0f} ns/ray over {args.rays} rays "
          f"-> {naive_total:.0f} s for the data set")
    print(f"    ratio             {fig['render_speedup']:9.0f} x")
    print(f"  closed loop, 1924-6-11 net: {fig['drive_cycles_per_s_16_vehicles']:.0f} cycles/s "
          f"with 16 vehicles, {fig['drive_cycles_per_s_1_vehicle']:.0f} cycles/s with one "
          f"(ratio {fig['drive_speedup']:.1f} x)")
    print(json.dumps(fig, indent=2))


if __name__ == "__main__":
    main()
