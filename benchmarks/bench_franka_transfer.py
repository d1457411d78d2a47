"""How much do the joint limits break the quarter-turn symmetry? A model-free probe.

For every evaluation task (starts in B, C or D) of a Franka dataset, take the training task of
the same scene (starts in A) whose canonical goal is nearest, shift its experts into the
evaluation task's canonical frame (``bfref.joint``: the q1 shift), bend their ends linearly onto
the task's start and goal, and check them with the joint-space metrics
(:func:`bflightning.franka.metrics.evaluate`, joint-limit violations invalid). The same is done
for the training tasks themselves (leave-one-out among the other A-tasks) as the in-distribution
reference. No learning is involved: this measures what canonicalization alone transfers.

Run::

    .venv/bin/python benchmarks/bench_franka_transfer.py --data data/franka-small --experts 5

Prints one row per region pair and the totals (``--json`` for a dict).
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict

import numpy as np


def bend(x_canon, start_canon, goal_canon):
    """Experts ``(K, N, d)`` with their ends moved linearly onto ``start_canon``/``goal_canon``
    (hits both exactly)."""
    K, N, d = x_canon.shape
    t = np.linspace(0.0, 1.0, N)[None, :, None]
    x = x_canon + (1 - t) * (start_canon - x_canon[:, :1]) + t * (goal_canon - x_canon[:, -1:])
    x[:, 0], x[:, -1] = start_canon, goal_canon
    return x


def main():
    from bflightning.franka.collision import FrankaCollisionChecker
    from bflightning.franka.metrics import evaluate
    from bflightning.scenes.franka.data import load_dataset
    from bfref import joint

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="fixtures/data/franka-tiny")
    ap.add_argument("--experts", type=int, default=5, help="experts per task used (first K)")
    ap.add_argument("--margin", type=float, default=None, help="default: the dataset's margin")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    data = load_dataset(args.data)
    margin = data.manifest["config"]["margin"] if args.margin is None else args.margin
    K = min(args.experts, data.trajectories.shape[1])
    g_canon = joint.goal_canon(data.starts, data.goals)
    rows = defaultdict(list)
    for s, scene in enumerate(data.scenes):
        checker = FrankaCollisionChecker(scene, margin=margin)
        tasks = np.flatnonzero(data.scene_index == s)
        train = [t for t in tasks if data.split[t] == "train"]
        for t in tasks:
            pool = [u for u in train if u != t]
            if not pool:
                continue
            u = pool[int(np.argmin([np.linalg.norm(g_canon[u] - g_canon[t]) for u in pool]))]
            x_canon = joint.canonicalize(
                data.trajectories[u, :K].astype(np.float64), data.starts[u]
            )
            s_canon = joint.canonicalize(data.starts[t][None], data.starts[t])[0]
            x_world = joint.decanonicalize(bend(x_canon, s_canon, g_canon[t]), data.starts[t])
            m = evaluate(x_world, checker, start=data.starts[t], goal=data.goals[t])
            lo, hi = checker.robot.limits
            in_limits = float(np.mean(np.all((x_world >= lo) & (x_world <= hi), axis=(1, 2))))
            pair = data.start_region[t] + data.goal_region[t]
            rows[pair].append((data.split[t], m.valid_rate, m.success, in_limits))
    out = {}
    for pair in sorted(rows):
        r = rows[pair]
        out[pair] = {
            "split": r[0][0],
            "tasks": len(r),
            "valid_rate": float(np.mean([x[1] for x in r])),
            "success": float(np.mean([x[2] for x in r])),
            "within_limits": float(np.mean([x[3] for x in r])),
        }
    for split in ("train", "eval"):
        sel = [x for r in rows.values() for x in r if x[0] == split]
        if sel:
            out[f"total_{split}"] = {
                "tasks": len(sel),
                "valid_rate": float(np.mean([x[1] for x in sel])),
                "success": float(np.mean([x[2] for x in sel])),
                "within_limits": float(np.mean([x[3] for x in sel])),
            }
    if args.json:
        print(json.dumps(out, indent=1))
        return
    print(
        f"{'pair':12s} {'split':6s} {'tasks':>5s} {'valid':>7s} {'success':>8s} {'in limits':>9s}"
    )
    for k, v in out.items():
        print(
            f"{k:12s} {v.get('split', ''):6s} {v['tasks']:5d} {v['valid_rate']:7.3f} "
            f"{v['success']:8.3f} {v['within_limits']:9.3f}"
        )


if __name__ == "__main__":
    main()
