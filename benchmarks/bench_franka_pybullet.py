"""The arm's validity check against pybullet's own Panda, and the cost of its check spacing.

For each task: K plans of a planner file (fixed noise, ``torch.Generator`` seeded with
``--seed`` drawn task after task) and the task's experts, each candidate judged three ways:

- the project's check with the fixed count used before (waypoints + 5 configurations per
  segment, ``bfref.metrics.dense_points``),
- the project's check with the max-joint-step spacing (``bflightning.franka.metrics``, 0.02 rad),
- pybullet's own model (``bflightning.franka.pybullet_check``, >= 10 per segment, <= 0.01 rad);

prints both confusion matrices, the disagreements, and the configurations and seconds each
project check costs. Reads a dataset directory, or ``--shards`` of a dataset still being
generated (no manifest yet).

    .venv/bin/python benchmarks/bench_franka_pybullet.py --data fixtures/data/franka-tiny
    .venv/bin/python benchmarks/bench_franka_pybullet.py \
        --shards data/franka-medium/shard-0000[0-5].npz --splits heldout,eval
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from bflightning.franka.collision import FrankaCollisionChecker
from bflightning.franka.metrics import check_configurations, evaluate, failing_points
from bflightning.franka.pybullet_check import PybulletChecker, confusion
from bflightning.franka.scene import TabletopScene
from bflightning.planners import load
from bflightning.scenes.franka.data import load_dataset
from bfref.metrics import dense_points


def _tasks(args):
    """(scene, start, goal, experts, split) per task."""
    if args.shards:
        for f in args.shards:
            z = np.load(f)
            scene = TabletopScene.from_dict(json.loads(str(z["scene_json"])))
            for i in range(len(z["task_id"])):
                yield scene, z["starts"][i], z["goals"][i], z["trajectories"][i], str(z["split"][i])
    else:
        d = load_dataset(args.data)
        for i in range(len(d.task_id)):
            yield (d.scenes[int(d.scene_index[i])], d.starts[i], d.goals[i], d.trajectories[i],
                   str(d.split[i]))


def _old_valid(x, checker):
    pts = dense_points(x, 5)
    return ~failing_points(checker, pts).any(axis=1), pts.shape[0] * pts.shape[1]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default="fixtures/data/franka-tiny")
    ap.add_argument("--shards", nargs="*", default=None)
    ap.add_argument("--checkpoint", default="fixtures/checkpoints/franka-small.pt")
    ap.add_argument("--splits", default="train,heldout,eval")
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--candidates", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-tasks", type=int, default=None)
    args = ap.parse_args()
    splits = set(args.splits.split(","))
    planner = load(args.checkpoint)
    g = torch.Generator().manual_seed(args.seed)
    res = {k: {"old": [], "new": [], "pyb": [], "dis": []} for k in ("plans", "experts")}
    cost = {(kind, s): [0, 0.0] for kind in ("plans", "experts") for s in ("old", "new")}
    fcl, pyb, n = {}, {}, 0
    for scene, start, goal, experts, split in _tasks(args):
        if split not in splits or (args.max_tasks and n >= args.max_tasks):
            continue
        key = json.dumps(scene.to_dict(), sort_keys=True)
        if key not in fcl:
            fcl[key] = FrankaCollisionChecker(scene, margin=0.0)
            pyb[key] = PybulletChecker(scene)
        eps = torch.randn(1, args.candidates, planner.n_waypoints, 7, generator=g,
                          dtype=torch.float64)
        x = planner.plan(torch.from_numpy(start[None]), torch.from_numpy(goal[None]), None, eps,
                         args.steps, maps=planner.space.maps([scene], start[None]))[0].numpy()
        for kind, xx in (("plans", x), ("experts", np.asarray(experts, np.float64))):
            t0 = time.perf_counter()
            old, n_old = _old_valid(xx, fcl[key])
            t1 = time.perf_counter()
            new = evaluate(xx, fcl[key]).valid
            t2 = time.perf_counter()
            n_new = check_configurations(xx)[0].shape[0]
            cost[kind, "old"][0] += n_old
            cost[kind, "old"][1] += t1 - t0
            cost[kind, "new"][0] += n_new
            cost[kind, "new"][1] += t2 - t1
            v = pyb[key].verdicts(xx)
            r = res[kind]
            r["old"].append(old)
            r["new"].append(new)
            r["pyb"].append(v.valid)
            for k in np.flatnonzero((new != v.valid) | (old != v.valid)):
                step = np.abs(np.diff(xx[k], axis=0)).max()
                r["dis"].append({"task": n, "split": split, "candidate": int(k),
                                 "old": bool(old[k]), "new": bool(new[k]),
                                 "pybullet": bool(v.valid[k]),
                                 "pybullet_min_mm": round(1e3 * float(v.min_distance[k]), 3),
                                 "max_joint_step": round(float(step), 3)})
        n += 1
    out = {"tasks": n, "cost": {f"{k[0]} {k[1]}": {
        "configurations": c[0], "seconds": round(c[1], 3),
        "us_per_configuration": round(1e6 * c[1] / max(c[0], 1), 1)} for k, c in cost.items()}}
    for kind, r in res.items():
        pv = np.concatenate(r["pyb"])
        out[kind] = {s: confusion(np.concatenate(r[s]), pv)._asdict() for s in ("old", "new")}
        out[kind]["disagreements"] = r["dis"]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
