"""Evaluation of a saved Panda planner on dataset tasks (joint-space metrics), per task."""

from __future__ import annotations

import time

import numpy as np
import torch

from bflightning.franka.collision import FrankaCollisionChecker
from bflightning.franka.metrics import evaluate
from bflightning.planners import load
from bflightning.scenes.franka.data import load_dataset

__all__ = ["evaluate_planner"]


def evaluate_planner(
    checkpoint,
    data,
    *,
    tasks_per_pair: int = 2,
    candidates: int = 16,
    seed: int = 0,
    margin: float = 0.0,
    pairs=None,
    steps: int | None = None,
    task_indices=None,
) -> list[dict]:
    """Plan and score dataset tasks with a saved planner, per task (joint-space metrics).

    Parameters
    ----------
    checkpoint : path of any Panda planner file :func:`bflightning.planners.load` reads, or a
        loaded :class:`~bflightning.planners.Planner`
    data : path of a Franka dataset (:func:`bflightning.scenes.franka.data.load_dataset`)
    tasks_per_pair : int, the first tasks of each region pair (in dataset order)
    candidates : int, K; seed : int, seeds the noise (``torch.Generator``)
    margin : float, clearance of the collision checker (metres), default 0
    pairs : list of str like "AB", default every pair of the dataset
    steps : int or None, Euler (flow) or DDIM (diffusion) steps; None: the planner's stored steps
    task_indices : sequence of int or None, dataset task indices to plan (in this order) instead
        of ``tasks_per_pair`` / ``pairs``

    Returns
    -------
    list of dict (``pair``, ``split``, ``task_id``, ``index``, ``valid_rate``, ``success``,
    ``collision_intensity``, ``time_s``: wall time of planning the K candidates), one per task.
    """
    planner = checkpoint if hasattr(checkpoint, "plan") else load(checkpoint)
    if planner.space.kind != "joint":
        raise ValueError(f"{checkpoint} is a {planner.space.kind} planner, not a Panda planner")
    d = load_dataset(data)
    pair = np.char.add(d.start_region.astype(str), d.goal_region.astype(str))
    if task_indices is not None:
        idx = np.asarray(task_indices, dtype=int).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= len(pair)):
            raise ValueError(f"task_indices must lie in [0, {len(pair)}), got {idx.tolist()}")
    else:
        want = sorted(set(pair.tolist())) if pairs is None else list(pairs)
        idx = np.concatenate(
            [np.flatnonzero(pair == p)[: int(tasks_per_pair)] for p in want]
        ).astype(int)
    maps = planner.space.maps([d.scenes[int(s)] for s in d.scene_index[idx]], d.starts[idx])
    checkers = {}
    g = torch.Generator().manual_seed(int(seed))
    rows = []
    for j, i in enumerate(idx):
        eps = torch.randn(
            1, int(candidates), planner.n_waypoints, planner.d, generator=g, dtype=torch.float64
        )
        t0 = time.perf_counter()
        x = planner.plan(
            torch.from_numpy(d.starts[i][None]),
            torch.from_numpy(d.goals[i][None]),
            None,
            eps,
            steps,
            maps=maps[j : j + 1],
        )[0].numpy()
        elapsed = time.perf_counter() - t0
        s = int(d.scene_index[i])
        if s not in checkers:
            checkers[s] = FrankaCollisionChecker(d.scenes[s], margin=float(margin))
        m = evaluate(x, checkers[s], start=d.starts[i], goal=d.goals[i])
        rows.append(
            {
                "pair": str(pair[i]),
                "split": str(d.split[i]),
                "task_id": int(d.task_id[i]),
                "index": int(i),
                "valid_rate": m.valid_rate,
                "success": float(m.success),
                "collision_intensity": m.collision_intensity,
                "time_s": float(elapsed),
            }
        )
    return rows
