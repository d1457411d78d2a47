"""Would a smooth output keep the 2D experts and plans valid? A probe without training.

The 2D twin of ``benchmarks/franka_modes_probe.py`` (docs/training.md, "The smooth output in
2D"). Takes the learning-curve instrument's tasks of a PointMass2D dataset
(:func:`bflightning.evaluation.make_tasks`, ``--tasks`` per split, ``--seed``) and, for each:

- its expert trajectories (every expert the dataset holds for the task);
- a planner's candidates (its own settings, the instrument's noise
  :func:`bflightning.evaluation.task_noise`, ``--steps`` Euler steps);

projects each trajectory's deviation from the straight line between its endpoints onto the first
M sine modes along the waypoints (:func:`bflightning.nets.blocks.sine_projection`, what
``output_modes: M`` does to the network's velocity; the endpoints stay where they are) and
scores the raw and projected trajectories with the evaluation's check
(:func:`bfref.metrics.evaluate`, margin 0.01, 5 checks per segment, the task's endpoints).
A second table gives the smooth prior's own variance beyond M modes (``prior_correlation:
smooth`` at ``--lengths``): the part of a prior sample that a smooth output can never remove
(``(I - P) x1 = (I - P) x0`` when every velocity lies in the modes). The rows "M + prior rest"
add that part to each projected trajectory (the smooth prior at ``--rest-length``, scale the
planner's sigma, from the instrument's noise of the task): what a planner with ``output_modes:
M`` could at best give with that prior.

    OMP_NUM_THREADS=1 python benchmarks/modes_probe2d.py \\
        --checkpoint fixtures/checkpoints/pointmass2d-long.pt --data data/pointmass2d-small \\
        --tasks 100 --steps 2 5 --modes 6 8 12 16 24
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from bflightning.evaluation import make_tasks, task_noise
from bflightning.nets.blocks import sine_projection
from bflightning.planners import load
from bflightning.scenes.planar.data import load_dataset
from bfref.metrics import evaluate, path_length, second_difference
from bfref.prior import bridge_noise_factor


def project(x, start, goal, P):
    """``line + P (x - line)`` along the waypoints: ``(K, N, 2) -> (K, N, 2)``, world frame."""
    N = x.shape[-2]
    gamma = np.linspace(0.0, 1.0, N)[:, None]
    line = (1.0 - gamma) * start[None] + gamma * goal[None]
    return line + np.einsum("nm,kmd->knd", P, x - line)


def score(x, scene, start, goal, expert_length):
    """(valid rate, success, second difference, length / expert) of one task's ``(K, N, 2)``."""
    m = evaluate(x, scene, start=start, goal=goal)
    v = x[m.valid]
    sd = float(second_difference(v).mean()) if len(v) else np.nan
    ratio = float(path_length(v).mean() / expert_length) if len(v) else np.nan
    return m.valid_rate, float(m.success), sd, ratio


def prior_rest(eps, P, F, sigma):
    """``sigma (I - P) F eps``: the smooth prior's part beyond the modes of ``P``,
    ``(K, N, 2) -> (K, N, 2)`` (the noise is isotropic, so its frame does not matter in law)."""
    Q = np.eye(P.shape[0]) - P
    return sigma * np.einsum("nm,kmd->knd", Q @ F, eps)


def expert_indices(data, tasks):
    """The dataset rows of ``tasks`` (matched by exact start and goal)."""
    out = []
    for s, g in zip(tasks.starts, tasks.goals, strict=True):
        hit = np.flatnonzero((data.starts == s).all(1) & (data.goals == g).all(1))
        out.append(int(hit[0]))
    return out


def table(title, rows, names):
    lines = [title, "| trajectories | valid rate | success | second difference | length / expert |",
             "|---|---|---|---|---|"]
    for name in names:
        v = np.nanmean(np.array(rows[name], dtype=np.float64), axis=0)
        label = name if isinstance(name, str) else f"projected, M = {name}"
        lines.append(f"| {label} | {100 * v[0]:.1f}% | {100 * v[1]:.0f}% | {v[2]:.4f} | "
                     f"{v[3]:.3f} |")
    return "\n".join(lines)


def prior_table(N, modes, lengths, sigma):
    """The smooth prior's variance beyond the first M modes, as a fraction of its total, and its
    rms size per interior waypoint at ``sigma`` (world units: the canonical frame is SE(2))."""
    lines = [f"smooth prior (sigma {sigma:g}, N = {N}): power beyond M modes, fraction "
             "[rms per waypoint, largest per waypoint]",
             "| length | " + " | ".join(f"M = {m}" for m in modes) + " |",
             "|---|" + "---|" * len(modes)]
    for L in lengths:
        F = bridge_noise_factor(N, "smooth", L)
        C = F @ F.T
        cells = []
        for m in modes:
            Q = np.eye(N) - sine_projection(N, m).numpy()
            var = np.diag(Q @ C @ Q)  # per waypoint, of one coordinate
            rms, top = sigma * np.sqrt(var.sum() / (N - 2)), sigma * np.sqrt(var.max())
            cells.append(f"{var.sum() / np.trace(C):.1e} [{rms:.4f}, {top:.4f}]")
        lines.append(f"| {L:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--splits", nargs="+", default=["train", "unseen"])
    ap.add_argument("--tasks", type=int, default=100, help="tasks per split (make_tasks)")
    ap.add_argument("--candidates", type=int, default=40)
    ap.add_argument("--steps", type=int, nargs="+", default=[2, 5])
    ap.add_argument("--modes", type=int, nargs="+", default=[6, 8, 12, 16, 24])
    ap.add_argument("--lengths", type=float, nargs="+", default=[0.05, 0.1, 0.2])
    ap.add_argument("--rest-length", type=float, default=0.2,
                    help="the smooth prior's length of the 'M + prior rest' rows (default 0.2)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.process_time()
    planner = load(a.checkpoint)
    data = load_dataset(a.data)
    N = planner.n_waypoints
    proj = {m: sine_projection(N, m).numpy() for m in a.modes}
    sigma = float(planner.settings.sigma)
    F = bridge_noise_factor(N, "smooth", a.rest_length)
    names = ["raw", *a.modes, *[f"M = {m} + prior rest" for m in a.modes]]
    print(f"{a.checkpoint} on {a.data}: {a.tasks} tasks per split (seed {a.seed}), "
          f"K = {a.candidates}, the file's settings")
    for split in a.splits:
        tasks = make_tasks(data, split, tasks=a.tasks, seed=a.seed)
        rows = {(kind, n): [] for kind in ["experts", *a.steps] for n in names}
        for i, j in enumerate(expert_indices(data, tasks)):
            start, goal, scene = tasks.starts[i], tasks.goals[i], tasks.scenes[i]
            experts = np.asarray(data.trajectories[j], np.float64)
            expert_length = float(path_length(experts).mean())
            eps = task_noise(a.seed, i, max(a.candidates, len(experts)), N)
            plans = {"experts": experts}
            for s in a.steps:
                plans[s] = planner.plan(torch.from_numpy(start[None]), torch.from_numpy(goal[None]),
                                        [scene], eps[:, : a.candidates], s)[0].double().numpy()
            for kind, x in plans.items():
                for n in names:
                    if n == "raw":
                        y = x
                    elif isinstance(n, int):
                        y = project(x, start, goal, proj[n])
                    else:
                        m = int(n.split()[2])
                        y = project(x, start, goal, proj[m]) + prior_rest(
                            eps[0, : len(x)].numpy(), proj[m], F, sigma)
                    rows[(kind, n)].append(score(y, scene, start, goal, expert_length))
        for kind in ["experts", *a.steps]:
            title = (f"\n{split} scenes, {len(tasks.starts)} tasks: "
                     + ("the experts (all of each task's)" if kind == "experts"
                        else f"the planner at {kind} steps"))
            print(table(title, {n: rows[(kind, n)] for n in names}, names))
    print()
    print(prior_table(N, a.modes, a.lengths, sigma))
    print(f"\n{time.process_time() - t0:.0f} CPU s")


if __name__ == "__main__":
    main()
