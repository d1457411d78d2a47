"""Would a smooth output keep the arm's plans valid? A probe without training.

Plans tasks of a Franka dataset with a planner file (or a Lightning ``last.ckpt``) and fixed noise,
then projects each plan's deviation from the straight joint-space line between its endpoints
onto the first M sine modes along the waypoints (:func:`bflightning.nets.blocks.sine_projection`,
the endpoints stay where they are) and scores the raw and the projected plans with the
evaluation's FCL check and smoothness metrics (docs/franka.md, "A smooth output").

    OMP_NUM_THREADS=1 python benchmarks/franka_modes_probe.py \
        --checkpoint runs/franka-long/csv/version_0/checkpoints/last.ckpt \
        --data data/franka-medium --split eval --tasks 24 --steps 2 --modes 10 8 6 4
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from bflightning.franka.collision import FrankaCollisionChecker
from bflightning.franka.metrics import evaluate, smoothness
from bflightning.franka.robot import load_panda
from bflightning.nets.blocks import sine_projection
from bflightning.planners import load
from bflightning.scenes.franka.data import load_dataset
from bfref.metrics import path_length


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="eval", help="dataset split: train, heldout or eval")
    ap.add_argument("--tasks", type=int, default=24, help="tasks, spread evenly over the split")
    ap.add_argument("--candidates", type=int, default=16)
    ap.add_argument("--steps", type=int, default=2)
    ap.add_argument("--modes", type=int, nargs="+", default=[10, 8, 6, 4])
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    planner = load(a.checkpoint)
    d = load_dataset(a.data)
    idx = np.flatnonzero(d.split == a.split)
    if not len(idx):
        ap.error(f"--split {a.split}: the dataset has no such tasks")
    idx = idx[:: max(1, len(idx) // a.tasks)][: a.tasks]
    N = planner.n_waypoints
    gamma = np.linspace(0.0, 1.0, N)
    proj = {m: sine_projection(N, m).numpy() for m in a.modes}
    robot = load_panda()
    names = ["raw", *a.modes]
    rows = {name: [] for name in [*names, "expert"]}
    g = torch.Generator().manual_seed(a.seed)
    scenes = bool(getattr(planner.net, "waypoint_features", 0))
    for i in idx:
        eps = torch.randn(1, a.candidates, N, planner.d, generator=g, dtype=torch.float64)
        s = int(d.scene_index[i])
        x = planner.plan(torch.from_numpy(d.starts[i][None]), torch.from_numpy(d.goals[i][None]),
                         [d.scenes[s]] if scenes else None, eps, a.steps)[0].double().numpy()
        checker = FrankaCollisionChecker(d.scenes[s])
        expert = float(path_length(np.asarray(d.trajectories[i], np.float64)).mean())
        line = d.starts[i][None] + gamma[:, None] * (d.goals[i] - d.starts[i])[None]
        for name in names:
            y = x if name == "raw" else line + np.einsum("nm,kmd->knd", proj[name], x - line)
            m = evaluate(y, checker, start=d.starts[i], goal=d.goals[i])
            sm = smoothness(y[m.valid], robot, expert_length=expert)
            rows[name].append((m.valid_rate, float(m.success), sm.second_difference, sm.jerk,
                               sm.length_ratio))
        rows["expert"].append(
            (1.0, 1.0, *[getattr(smoothness(np.asarray(d.trajectories[i], np.float64), robot,
                                            expert_length=expert), k)
                         for k in ("second_difference", "jerk", "length_ratio")]))
    print(f"{a.checkpoint}: {len(idx)} {a.split} tasks x K = {a.candidates}, {a.steps} steps")
    print("| plans | valid rate | success | second difference (rad) | jerk (rad) "
          "| length / expert |")
    print("|---|---|---|---|---|---|")
    for name, r in rows.items():
        v = np.nanmean(np.array(r, dtype=np.float64), axis=0)
        label = name if isinstance(name, str) else f"projected, M = {name}"
        print(f"| {label} | {100 * v[0]:.1f}% | {100 * v[1]:.0f}% | {v[2]:.4f} | {v[3]:.5f} | "
              f"{v[4]:.2f} |")


if __name__ == "__main__":
    main()
