"""LightningDataModule over the 2D dataset format
(:func:`bflightning.scenes.planar.data.load_dataset`).

Batch layout (what :class:`bflightning.module.BridgeFlowModule` expects from any DataModule)
-----------------------------------------------------------------------------------------
A training batch is a dict of ``B`` tasks with ``M`` expert trajectories each:

- ``x1_world`` : (B, M, N, 2) float64 tensor, expert trajectories, world frame
- ``start``, ``goal`` : (B, 2) float64 tensors, world frame
- ``map_canon`` : (B, C, H, W) float32 tensor, the task's canonical map (precomputed once per task)
- ``task_id`` : (B,) int64 tensor, unique per directed task (the OT context label)

A validation batch has ``start``, ``goal``, ``map_canon``, ``task_id`` as above plus
``scenes`` (list of B :class:`bfref.scene.Scene2D`) and ``split`` (list of B str, ``"train"``
for held-out tasks on training scenes, ``"unseen"`` for tasks on unseen scenes).

The batch sampler draws ``tasks_per_batch`` distinct tasks, then ``trajectories_per_task`` expert
trajectories of each (without replacement when the task has that many), so that every OT group
of the context-aware coupling has ``trajectories_per_task`` members.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from lightning.pytorch import LightningDataModule
from torch.utils.data import DataLoader, Dataset, Sampler

from bflightning.scene import MAP_CHANNELS

__all__ = ["PlannerDataModule", "TaskBatchSampler", "canonical_maps", "MAP_CHANNELS"]


def canonical_maps(scenes, scene_index, starts, goals, *, size: float = 3.0, resolution: int = 64,
                   channels=MAP_CHANNELS) -> np.ndarray:
    """Canonical maps of many tasks, computed once (a cache for training, never per step).

    Parameters
    ----------
    scenes : list of Scene2D
    scene_index : (T,) int array
    starts, goals : (T, 2) float64 arrays, world frame
    size, resolution : window side and cells per side
    channels : tuple of "occupancy" / "sdf"

    Returns
    -------
    (T, C, H, W) float32 array, canonical layout (:func:`bfref.scene.canonical_grid`)
    """
    from bflightning import scene as tscene

    maps = [tscene.canonical_map(scenes[int(s)], starts[i], goals[i], size=size, resolution=resolution,
                                 channels=tuple(channels))
            for i, s in enumerate(scene_index)]
    out = np.stack([m.detach().cpu().numpy() if isinstance(m, torch.Tensor) else np.asarray(m)
                    for m in maps]) if maps else np.zeros((0, len(channels), resolution, resolution))
    return out.astype(np.float32)


class TaskBatchSampler(Sampler):
    """Yields batches ``[(task, traj_indices), ...]``: ``tasks_per_batch`` distinct tasks, then
    ``trajectories_per_task`` of each task's ``K`` expert trajectories.

    Parameters
    ----------
    tasks : (T',) int array, the task indices to draw from
    n_trajectories : int, K (trajectories per task in the dataset)
    tasks_per_batch, trajectories_per_task : int
    batches : int, batches per epoch
    seed : int; epoch ``e`` uses ``torch.Generator().manual_seed(seed + e)`` (no global seeding)
    """

    def __init__(self, tasks, n_trajectories: int, tasks_per_batch: int, trajectories_per_task: int,
                 batches: int, seed: int = 0):
        self.tasks = np.asarray(tasks, dtype=np.int64)
        if self.tasks.size == 0:
            raise ValueError("no training tasks to sample from")
        self.K, self.B, self.M = int(n_trajectories), int(tasks_per_batch), int(trajectories_per_task)
        if self.B < 1 or self.M < 1:
            raise ValueError("tasks_per_batch and trajectories_per_task must be >= 1")
        self.batches, self.seed, self.epoch = int(batches), int(seed), 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.batches

    def __iter__(self):
        g = torch.Generator().manual_seed(self.seed + self.epoch)
        self.epoch += 1
        T = len(self.tasks)
        for _ in range(self.batches):
            if self.B <= T:
                pick = torch.randperm(T, generator=g)[: self.B]
            else:
                pick = torch.randint(T, (self.B,), generator=g)
            batch = []
            for i in pick.tolist():
                if self.M <= self.K:
                    idx = torch.randperm(self.K, generator=g)[: self.M]
                else:
                    idx = torch.randint(self.K, (self.M,), generator=g)
                batch.append((int(self.tasks[i]), tuple(idx.tolist())))
            yield batch


class _TrainTasks(Dataset):
    def __init__(self, data, maps):
        self.data, self.maps = data, maps

    def __len__(self):
        return len(self.data.starts)

    def __getitem__(self, item):
        task, idx = item
        d = self.data
        return {"x1_world": torch.from_numpy(np.asarray(d.trajectories[task, list(idx)], dtype=np.float64)),
                "start": torch.from_numpy(np.asarray(d.starts[task], dtype=np.float64)),
                "goal": torch.from_numpy(np.asarray(d.goals[task], dtype=np.float64)),
                "map_canon": torch.from_numpy(self.maps[task]),
                "task_id": torch.tensor(int(d.task_id[task]))}


class _ValTasks(Dataset):
    def __init__(self, data, tasks, maps, split):
        self.data, self.tasks, self.maps, self.split = data, np.asarray(tasks), maps, split

    def __len__(self):
        return len(self.tasks)

    def __getitem__(self, i):
        d, task = self.data, int(self.tasks[i])
        return {"start": torch.from_numpy(np.asarray(d.starts[task], dtype=np.float64)),
                "goal": torch.from_numpy(np.asarray(d.goals[task], dtype=np.float64)),
                "map_canon": torch.from_numpy(self.maps[i]),
                "task_id": torch.tensor(int(d.task_id[task])),
                "scene": d.scenes[int(d.scene_index[task])],
                "split": self.split[i]}


def _collate_val(items):
    out = {k: torch.stack([it[k] for it in items]) for k in ("start", "goal", "map_canon", "task_id")}
    out["scenes"] = [it["scene"] for it in items]
    out["split"] = [it["split"] for it in items]
    return out


class PlannerDataModule(LightningDataModule):
    """Training and validation batches over a 2D dataset (see the module docstring for the layout).

    Parameters
    ----------
    path : str, dataset directory (``manifest.json`` + shards), read by
        :func:`bflightning.scenes.planar.data.load_dataset` (sha256-verified)
    tasks_per_batch : int, B, default 16
    trajectories_per_task : int, M, default 16 (capped by the dataset's K)
    batches_per_epoch : int, default 500
    val_train_tasks : int, held-out tasks on training scenes for validation, default 16
    val_unseen_tasks : int, tasks on unseen scenes for validation, default 16
    map_size, map_resolution : canonical map window side and cells per side (3.0, 64)
    map_channels : list of "occupancy" / "sdf", default both
    seed : int, seeds the split and the batch sampler (explicit generators, no global seeding)
    num_workers : int, DataLoader workers, default 0 (the batches are views of arrays in memory)
    canonicalize : bool, default True; False builds world-frame maps (one per scene, the window
        of :mod:`bflightning.frames`) for ``BridgeFlowModule(canonicalize=False)``; ``bf fit``
        links this to the model's ``canonicalize``
    """

    def __init__(self, path: str = "fixtures/data/pointmass2d-tiny", tasks_per_batch: int = 16,
                 trajectories_per_task: int = 16, batches_per_epoch: int = 500,
                 val_train_tasks: int = 16, val_unseen_tasks: int = 16, map_size: float = 3.0,
                 map_resolution: int = 64, map_channels: list[str] | tuple[str, ...] = MAP_CHANNELS,
                 seed: int = 0, num_workers: int = 0, canonicalize: bool = True):
        super().__init__()
        bad = [c for c in map_channels if c not in MAP_CHANNELS]
        if bad or not map_channels:
            raise ValueError(f"map_channels must be a non-empty subset of {MAP_CHANNELS}, got {list(map_channels)}")
        self.path = path
        self.tasks_per_batch, self.trajectories_per_task = tasks_per_batch, trajectories_per_task
        self.batches_per_epoch = batches_per_epoch
        self.val_train_tasks, self.val_unseen_tasks = val_train_tasks, val_unseen_tasks
        self.map_size, self.map_resolution = float(map_size), int(map_resolution)
        self.map_channels = tuple(map_channels)
        self.seed, self.num_workers = seed, num_workers
        self.canonicalize = bool(canonicalize)
        self.data = None
        self._ready = False

    @classmethod
    def from_dataset(cls, dataset, **kwargs) -> PlannerDataModule:
        """A DataModule over an in-memory ``Dataset2D``-shaped object (tests, notebooks)."""
        dm = cls(path="<in memory>", **kwargs)
        dm.data = dataset
        return dm

    def _load(self):
        if self.data is None:
            from bflightning.scenes.planar.data import load_dataset

            if not Path(self.path).exists():
                raise ValueError(f"dataset not found: {self.path}")
            self.data = load_dataset(self.path)
        return self.data

    def setup(self, stage: str | None = None) -> None:
        if self._ready:
            return
        d = self._load()
        T = len(d.starts)
        split = np.asarray(d.scene_split)[np.asarray(d.scene_index)]
        rng = np.random.default_rng(self.seed)
        train_scene_tasks = np.flatnonzero(split == "train")
        unseen_tasks = np.flatnonzero(split == "unseen")
        if train_scene_tasks.size == 0:
            raise ValueError(f"dataset {self.path} has no tasks on training scenes")
        held = rng.permutation(train_scene_tasks)
        n_held = min(self.val_train_tasks, max(len(held) - 1, 0))
        self.val_train_idx = np.sort(held[:n_held])
        self.train_idx = np.sort(held[n_held:])
        self.val_unseen_idx = np.sort(rng.permutation(unseen_tasks)[: self.val_unseen_tasks])
        self.maps = np.zeros((T, len(self.map_channels), self.map_resolution, self.map_resolution),
                             np.float32)
        need = np.concatenate([self.train_idx, self.val_train_idx, self.val_unseen_idx]).astype(np.int64)
        opts = dict(size=self.map_size, resolution=self.map_resolution, channels=self.map_channels)
        scene_index = np.asarray(d.scene_index)
        if self.canonicalize:
            self.maps[need] = canonical_maps(d.scenes, scene_index[need], d.starts[need], d.goals[need],
                                             **opts)
        else:  # the world frame: one map per scene, the same for all its tasks
            from bflightning.frames import WORLD_GOAL, WORLD_START

            n = len(d.scenes)
            per_scene = canonical_maps(d.scenes, np.arange(n), np.tile(WORLD_START, (n, 1)),
                                       np.tile(WORLD_GOAL, (n, 1)), **opts)
            self.maps[need] = per_scene[scene_index[need]]
        self.n_waypoints = int(d.trajectories.shape[2])
        self._ready = True

    def train_dataloader(self):
        K = int(self.data.trajectories.shape[1])
        # one stream of batches per DDP rank (set the Trainer's use_distributed_sampler: false)
        rank = int(getattr(self.trainer, "global_rank", 0) or 0) if self.trainer is not None else 0
        sampler = TaskBatchSampler(self.train_idx, K, self.tasks_per_batch,
                                   min(self.trajectories_per_task, K), self.batches_per_epoch,
                                   self.seed + 1_000_003 * rank)
        return DataLoader(_TrainTasks(self.data, self.maps), batch_sampler=sampler,
                          num_workers=self.num_workers)

    def val_dataloader(self):
        tasks = np.concatenate([self.val_train_idx, self.val_unseen_idx]).astype(np.int64)
        split = ["train"] * len(self.val_train_idx) + ["unseen"] * len(self.val_unseen_idx)
        if tasks.size == 0:
            return []
        ds = _ValTasks(self.data, tasks, self.maps[tasks], split)
        return DataLoader(ds, batch_size=16, shuffle=False, collate_fn=_collate_val,
                          num_workers=self.num_workers)
