"""Map and split helpers of the Franka joint-space dataset.

The DataModule moved to :class:`bflightning.training.data.PlannerDataModule` (one for both
robots, with :class:`bflightning.training.spaces.JointSpace`).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "franka_canonical_maps",
    "franka_world_maps",
    "validation_split",
    "DEFAULT_HEIGHTS",
]

MAP_FRAMES = ("canon", "world")

DEFAULT_HEIGHTS = (0.05, 0.15, 0.3, 0.5)


def franka_canonical_maps(
    scenes, scene_index, starts, *, size=1.6, resolution=32, heights=DEFAULT_HEIGHTS
):
    """Canonical maps of many tasks, computed once.

    Parameters
    ----------
    scenes : list of TabletopScene
    scene_index : (T,) int array
    starts : (T, 7) float64 array (radians)
    size, resolution, heights : see :func:`bflightning.franka.scene.canonical_map`

    Returns
    -------
    (T, C, H, W) float32 array, canonical layout
    """
    from bflightning.franka.scene import canonical_map

    maps = [
        canonical_map(scenes[int(s)], starts[i], size=size, resolution=resolution, heights=heights)
        for i, s in enumerate(scene_index)
    ]
    if not maps:
        return np.zeros((0, len(heights), resolution, resolution), np.float32)
    return np.stack(maps).astype(np.float32)


def franka_world_maps(
    scenes, scene_index, starts, *, size=1.6, resolution=32, heights=DEFAULT_HEIGHTS
):
    """World-frame maps of many tasks: the top-down map of :func:`franka_canonical_maps` in the
    fixed robot-base frame, i.e. the canonical map of rotation 0 (``q1_start`` taken as 0).

    Same parameters as :func:`franka_canonical_maps` (``starts`` only fixes the number of tasks:
    the world map of a task depends on its scene alone). Returns (T, C, H, W) float32 array.
    """
    starts = np.asarray(starts, dtype=np.float64)
    return franka_canonical_maps(
        scenes,
        scene_index,
        np.zeros_like(starts),
        size=size,
        resolution=resolution,
        heights=heights,
    )


def validation_split(split, val_train_tasks: int, val_eval_tasks: int, seed: int):
    """The DataModule's task split: training tasks, held-out training tasks, validated eval tasks.

    Parameters
    ----------
    split : (T,) str array of the dataset ("train": start in A, "eval": start in B, C, D)
    val_train_tasks : int, training tasks held out (at most all but one)
    val_eval_tasks : int, evaluation tasks validated
    seed : int, seeds ``np.random.default_rng`` (the DataModule's ``seed``)

    Returns
    -------
    train_idx, val_train_idx, val_eval_idx : sorted int arrays of dataset task indices
    """
    split = np.asarray(split)
    rng = np.random.default_rng(int(seed))
    held = rng.permutation(np.flatnonzero(split == "train"))
    n_held = min(int(val_train_tasks), max(len(held) - 1, 0))
    ev = np.flatnonzero(split == "eval")
    val_eval = np.sort(rng.permutation(ev)[: int(val_eval_tasks)])
    return np.sort(held[n_held:]), np.sort(held[:n_held]), val_eval
