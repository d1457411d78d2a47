"""Panda sphere model: conservativeness against FCL on many random configurations, the distance
lower bound, and the time of the joint-space collision cost and its gradient.

Run (about a minute on one core)::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_franka_spheres.py            # 10,000
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_franka_spheres.py --configs 500 --json

Configurations are uniform within the URDF joint limits, split evenly over ``--scenes`` tabletop
scenes: the bundled ``default_scene()`` and ``random_scene(np.random.default_rng([seed, i]))``.
FCL checks the convex hulls against the table and obstacles (margin 0, no self-collision), the
spheres the same pairs. Numbers are printed, never asserted (tests/test_franka_spheres.py asserts
the 500-configuration version).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch

from bflightning.franka.collision import FrankaCollisionChecker
from bflightning.franka.robot import load_panda
from bflightning.franka.scene import default_scene, random_scene
from bflightning.franka.spheres import SphereCollision, check_conservative, scene_boxes


def _best_of(fn, repeats: int = 7) -> tuple:
    """Best wall-clock and best process-CPU seconds of ``repeats`` calls (on a shared machine
    the CPU time leaves out the time spent waiting for a core)."""
    wall = cpu = np.inf
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return wall, cpu


def bench(configs: int, n_scenes: int, seed: int, distance_configs: int) -> dict:
    torch.set_num_threads(1)
    robot = load_panda()
    scenes = [default_scene()] + [
        random_scene(np.random.default_rng([seed, i])) for i in range(n_scenes - 1)
    ]
    per = -(-configs // n_scenes)
    q = np.random.default_rng(seed).uniform(*robot.limits, (n_scenes, per, 7))
    collision = SphereCollision()
    out = {"configs": n_scenes * per, "scenes": n_scenes, "seed": seed,
           "spheres": len(collision.model), "spheres_counted": len(collision.links)}
    t0 = time.perf_counter()
    rep = check_conservative(collision, scenes, q)
    out["check_seconds"] = round(time.perf_counter() - t0, 2)
    out.update(rep._asdict())

    # distance lower bound on the free configurations of the first scenes
    nd = min(distance_configs, per)
    worst, gaps = -np.inf, []
    for s, qs in zip(scenes, q[:, :nd], strict=True):
        sd = collision.min_distance(torch.from_numpy(qs), scene_boxes(s)).numpy()
        d = FrankaCollisionChecker(s, self_collision=False).scene_distance(qs)
        clear = sd > 0
        worst = max(worst, float(np.max(sd[clear] - d[clear])))
        gaps.append(d[clear] - sd[clear])
    gaps = np.concatenate(gaps)
    out["distance_configs"] = int(nd * n_scenes)
    out["distance_bound_worst_m"] = worst  # <= 0: sphere distance never above FCL's
    out["distance_gap_median_m"] = float(np.median(gaps))
    out["distance_gap_p95_m"] = float(np.quantile(gaps, 0.95))

    # cost + gradient of K x N = 40 x 64 configurations, one thread
    for dtype in (torch.float32, torch.float64):
        col = SphereCollision(dtype=dtype)
        boxes = scene_boxes(scenes[0], dtype=dtype)
        qk = torch.from_numpy(
            np.random.default_rng(seed + 1).uniform(*robot.limits, (40, 64, 7))
        ).to(dtype)
        col.cost_and_grad(qk, boxes, margin=0.02)  # warm-up
        name = str(dtype).replace("torch.", "")
        wall, cpu = _best_of(lambda c=col, b=boxes, x=qk: c.cost_and_grad(x, b, margin=0.02))
        out[f"cost_grad_ms_40x64_{name}"] = round(1e3 * wall, 2)
        out[f"cost_grad_cpu_ms_40x64_{name}"] = round(1e3 * cpu, 2)
        with torch.no_grad():
            wall, cpu = _best_of(lambda c=col, b=boxes, x=qk: c.collision_cost(x, b, margin=0.02))
        out[f"cost_only_ms_40x64_{name}"] = round(1e3 * wall, 2)
        out[f"cost_only_cpu_ms_40x64_{name}"] = round(1e3 * cpu, 2)
    out["load_average_1min"] = round(os.getloadavg()[0], 2)  # other processes share the CPU
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", type=int, default=10_000)
    ap.add_argument("--scenes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--distance-configs", type=int, default=200,
                    help="configurations per scene for the distance lower-bound check")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.configs < 1 or args.scenes < 1:
        ap.error("--configs and --scenes must be >= 1")
    out = bench(args.configs, args.scenes, args.seed, args.distance_configs)
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        for k, v in out.items():
            print(f"{k:32s} {v}")


if __name__ == "__main__":
    main()
