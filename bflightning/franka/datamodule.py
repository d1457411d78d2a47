"""LightningDataModule over the Franka joint-space dataset.

Read by :func:`bflightning.scenes.franka.data.load_dataset`.

Batch layout (what :class:`bflightning.franka.module.FrankaModule` expects)
-------------------------------------------------------------------------
A training batch is a dict of ``B`` tasks with ``M`` expert trajectories each:

- ``x1_world`` : (B, M, N, 7) float64 tensor, expert trajectories (radians)
- ``start``, ``goal`` : (B, 7) float64 tensors
- ``map_canon`` : (B, C, H, W) float32 tensor, the task's canonical map (computed once per task
  with :func:`bflightning.franka.scene.canonical_map`); with ``map_frame="world"`` the key is
  ``map_world`` instead: the top-down map in the fixed robot-base frame (rotation 0,
  :func:`franka_world_maps`), for the world-frame baselines (``FrankaModule(canonicalize=False)``)
- ``task_id`` : (B,) int64 tensor (the OT context label)

A validation batch has ``start``, ``goal``, ``map_canon``, ``task_id`` plus ``scene_json`` (list
of B str, ``json.dumps(TabletopScene.to_dict(), sort_keys=True)``: a frozen dataclass cannot cross
Lightning's batch transfer) and ``split`` (list of B str: ``"train"`` for held-out tasks starting
in region A,
``"eval"`` for tasks starting in B, C or D, the zero-shot transfer).

Batches are drawn by :class:`bflightning.datamodule.TaskBatchSampler` (``tasks_per_batch``
distinct tasks, ``trajectories_per_task`` experts each).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from lightning.pytorch import LightningDataModule
from torch.utils.data import DataLoader, Dataset

from bflightning.datamodule import TaskBatchSampler

__all__ = [
    "FrankaDataModule",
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


class _TrainTasks(Dataset):
    def __init__(self, data, maps, map_key="map_canon"):
        self.data, self.maps, self.map_key = data, maps, map_key

    def __len__(self):
        return len(self.data.starts)

    def __getitem__(self, item):
        task, idx = item
        d = self.data
        return {
            "x1_world": torch.from_numpy(np.asarray(d.trajectories[task, list(idx)], np.float64)),
            "start": torch.from_numpy(np.asarray(d.starts[task], np.float64)),
            "goal": torch.from_numpy(np.asarray(d.goals[task], np.float64)),
            self.map_key: torch.from_numpy(self.maps[task]),
            "task_id": torch.tensor(int(d.task_id[task])),
        }


class _ValTasks(Dataset):
    def __init__(self, data, tasks, maps, split, map_key="map_canon"):
        import json

        self.data, self.tasks, self.maps, self.split = data, np.asarray(tasks), maps, split
        self.map_key = map_key
        self.scene_json = [json.dumps(sc.to_dict(), sort_keys=True) for sc in data.scenes]

    def __len__(self):
        return len(self.tasks)

    def __getitem__(self, i):
        d, task = self.data, int(self.tasks[i])
        return {
            "start": torch.from_numpy(np.asarray(d.starts[task], np.float64)),
            "goal": torch.from_numpy(np.asarray(d.goals[task], np.float64)),
            self.map_key: torch.from_numpy(self.maps[task]),
            "task_id": torch.tensor(int(d.task_id[task])),
            "scene_json": self.scene_json[int(d.scene_index[task])],
            "split": self.split[i],
        }


def _collate_val(items):
    keys = [k for k in ("start", "goal", "map_canon", "map_world", "task_id") if k in items[0]]
    out = {k: torch.stack([it[k] for it in items]) for k in keys}
    out["scene_json"] = [it["scene_json"] for it in items]
    out["split"] = [it["split"] for it in items]
    return out


class FrankaDataModule(LightningDataModule):
    """Training and validation batches over a Franka dataset (layout in the module docstring).

    Parameters
    ----------
    path : str, dataset directory, read by :func:`bflightning.scenes.franka.data.load_dataset`
    tasks_per_batch : int, B, default 8
    trajectories_per_task : int, M, default 8 (capped by the dataset's K)
    batches_per_epoch : int, default 200
    val_train_tasks : int, training-split tasks (start in A) held out for validation, default 6
        (at most all but one of them)
    val_eval_tasks : int, evaluation-split tasks (start in B, C, D) validated, default 12
    map_size, map_resolution, map_heights : canonical map window side (m), cells per side and
        height slices (1.6, 32, (0.05, 0.15, 0.3, 0.5)); must match the module's
    map_frame : "canon" (default, batches carry ``map_canon``) or "world" (``map_world``, the
        robot-base frame, for ``FrankaModule(canonicalize=False)``)
    seed : int, seeds the split and the batch sampler (explicit generators only)
    num_workers : int, DataLoader workers, default 0
    """

    def __init__(
        self,
        path: str = "fixtures/data/franka-tiny",
        tasks_per_batch: int = 8,
        trajectories_per_task: int = 8,
        batches_per_epoch: int = 200,
        val_train_tasks: int = 6,
        val_eval_tasks: int = 12,
        map_size: float = 1.6,
        map_resolution: int = 32,
        map_heights: tuple[float, ...] = DEFAULT_HEIGHTS,
        map_frame: str = "canon",
        seed: int = 0,
        num_workers: int = 0,
    ):
        super().__init__()
        if map_frame not in MAP_FRAMES:
            raise ValueError(f"map_frame must be one of {MAP_FRAMES}, got {map_frame!r}")
        self.map_frame = map_frame
        self.map_key = "map_canon" if map_frame == "canon" else "map_world"
        if tasks_per_batch < 1 or trajectories_per_task < 1:
            raise ValueError("tasks_per_batch and trajectories_per_task must be >= 1")
        if val_train_tasks < 0 or val_eval_tasks < 0:
            raise ValueError("val_train_tasks and val_eval_tasks must be >= 0")
        if not map_heights:
            raise ValueError("map_heights must name at least one slice")
        self.path = path
        self.tasks_per_batch, self.trajectories_per_task = tasks_per_batch, trajectories_per_task
        self.batches_per_epoch = batches_per_epoch
        self.val_train_tasks, self.val_eval_tasks = val_train_tasks, val_eval_tasks
        self.map_size, self.map_resolution = float(map_size), int(map_resolution)
        self.map_heights = tuple(float(h) for h in map_heights)
        self.seed, self.num_workers = int(seed), num_workers
        self.data = None
        self._ready = False

    def _load(self):
        if self.data is None:
            from bflightning.scenes.franka.data import load_dataset

            if not Path(self.path).exists():
                raise ValueError(f"dataset not found: {self.path}")
            self.data = load_dataset(self.path)
        return self.data

    def setup(self, stage: str | None = None) -> None:
        if self._ready:
            return
        d = self._load()
        if not np.any(d.split == "train"):
            raise ValueError(f"dataset {self.path} has no training tasks (starts in region A)")
        self.train_idx, self.val_train_idx, self.val_eval_idx = validation_split(
            d.split, self.val_train_tasks, self.val_eval_tasks, self.seed
        )
        T = len(d.starts)
        self.maps = np.zeros(
            (T, len(self.map_heights), self.map_resolution, self.map_resolution), np.float32
        )
        need = np.concatenate([self.train_idx, self.val_train_idx, self.val_eval_idx]).astype(int)
        map_fn = franka_canonical_maps if self.map_frame == "canon" else franka_world_maps
        self.maps[need] = map_fn(
            d.scenes,
            d.scene_index[need],
            d.starts[need],
            size=self.map_size,
            resolution=self.map_resolution,
            heights=self.map_heights,
        )
        self.n_waypoints = int(d.trajectories.shape[2])
        self._ready = True

    def train_dataloader(self):
        K = int(self.data.trajectories.shape[1])
        rank = int(getattr(self.trainer, "global_rank", 0) or 0) if self.trainer is not None else 0
        sampler = TaskBatchSampler(
            self.train_idx,
            K,
            self.tasks_per_batch,
            min(self.trajectories_per_task, K),
            self.batches_per_epoch,
            self.seed + 1_000_003 * rank,
        )
        return DataLoader(
            _TrainTasks(self.data, self.maps, self.map_key),
            batch_sampler=sampler,
            num_workers=self.num_workers,
        )

    def val_dataloader(self):
        tasks = np.concatenate([self.val_train_idx, self.val_eval_idx]).astype(np.int64)
        split = ["train"] * len(self.val_train_idx) + ["eval"] * len(self.val_eval_idx)
        if tasks.size == 0:
            return []
        ds = _ValTasks(self.data, tasks, self.maps, split, self.map_key)
        return DataLoader(
            ds, batch_size=8, shuffle=False, collate_fn=_collate_val, num_workers=self.num_workers
        )
