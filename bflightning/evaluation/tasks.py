"""Evaluation tasks of the PointMass2D benchmark: the three splits and each task's seeded noise
(see :mod:`bflightning.evaluation`)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from bflightning.twins.scene import transform_scene
from bfref.testing import random_se2

__all__ = ["SPLITS", "EvalTasks", "make_tasks", "task_noise"]

SPLITS = ("train", "unseen", "se2")


class EvalTasks(NamedTuple):
    """A set of evaluation tasks.

    Fields
    ------
    scenes : list of T Scene2D, world frame (one per task; moved scenes for ``"se2"``)
    starts, goals : (T, 2) float64 arrays, world frame
    scene_index : (T,) int array, the dataset scene each task comes from
    split : str, one of :data:`SPLITS`
    """

    scenes: list
    starts: np.ndarray
    goals: np.ndarray
    scene_index: np.ndarray
    split: str


def make_tasks(
    data, split: str, *, tasks: int | None = None, seed: int = 0, max_translation: float = 1.0
) -> EvalTasks:
    """Evaluation tasks of one split.

    Parameters
    ----------
    data : Dataset2D
    split : "train", "unseen" or "se2"
    tasks : int or None; at most this many tasks (default: every task of the split). A smaller
        number takes a seeded random subset. ``"se2"`` takes exactly the tasks (and order) of
        ``"train"`` with the same ``tasks`` and ``seed``, each moved by its own random motion, so
        with the same noise (:func:`task_noise` is keyed by position) an equivariant planner gives
        the same metrics on both splits up to rounding; more tasks than the training scenes hold
        repeat them under fresh motions.
    seed : int, seeds the subset (``np.random.default_rng([seed, 5])``) and the motions
        (``np.random.default_rng([seed, 6])``)
    max_translation : float >= 0, half-side of the translation square of ``"se2"`` (default 1.0)

    Returns
    -------
    EvalTasks
    """
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    if tasks is not None and int(tasks) < 1:
        raise ValueError(f"tasks must be >= 1, got {tasks}")
    scene_split = np.asarray(data.scene_split)[np.asarray(data.scene_index)]
    pool = np.flatnonzero(scene_split == ("unseen" if split == "unseen" else "train"))
    if pool.size == 0:
        raise ValueError(
            f"the dataset has no tasks on {'unseen' if split == 'unseen' else 'training'} scenes"
        )
    n = pool.size if tasks is None else int(tasks)
    rng = np.random.default_rng([int(seed), 5])
    idx = pool if n >= pool.size else np.sort(rng.permutation(pool)[:n])
    if split == "se2":
        idx = np.resize(idx, n)  # repeats the training tasks when more are asked for
        motions = np.random.default_rng([int(seed), 6])
        scenes, starts, goals = [], [], []
        for i in idx:
            T = random_se2(motions, max_translation=float(max_translation))
            scenes.append(transform_scene(data.scenes[int(data.scene_index[i])], T))
            starts.append(T.apply(data.starts[i]))
            goals.append(T.apply(data.goals[i]))
        return EvalTasks(
            scenes, np.array(starts), np.array(goals), np.asarray(data.scene_index)[idx], split
        )
    scenes = [data.scenes[int(data.scene_index[i])] for i in idx]
    return EvalTasks(
        scenes,
        np.asarray(data.starts[idx], dtype=np.float64),
        np.asarray(data.goals[idx], dtype=np.float64),
        np.asarray(data.scene_index)[idx],
        split,
    )


def task_noise(seed: int, task: int, K: int, N: int, d: int = 2):
    """The standard normal noise of task ``task``: ``(1, K, N, d)`` float64 tensor, canonical frame
    (``d`` 2 for the point mass, 7 for the arm).

    A pure function of ``(seed, task)``: every method and step count plans a task from the same
    draw.
    """
    g = torch.Generator().manual_seed(int(seed) * 1_000_003 + int(task))
    return torch.randn(1, int(K), int(N), int(d), generator=g, dtype=torch.float64)
