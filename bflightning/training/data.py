"""One LightningDataModule and one task batch sampler for every task space.

Batch layout (what :class:`~bflightning.training.base.PlannerModule` expects)
---------------------------------------------------------------------------
A training batch is a dict of ``B`` tasks with ``M`` expert trajectories each:

- ``x1_world`` : (B, M, N, d) float64 tensor, expert trajectories, world frame
- ``start``, ``goal`` : (B, d) float64 tensors, world frame
- ``maps`` : (B, C, H, W) float32 tensor, the task's map in the network's frame (canonical, or
  the world map when the space's ``canonicalize`` is False), computed once per task
- ``task_id`` : (B,) int64 tensor, unique per directed task (the OT context label)
- ``scenes`` : list of B scene items of the space (:meth:`TaskSpace.scene_item`; what the
  refinement of a reflow teacher's plans needs, ``FlowMatchingModule(teacher_refine=)``)

A validation batch has ``start``, ``goal``, ``maps``, ``task_id``, ``scenes`` as above plus
``index`` (B,) int64 (the task's position in the validation set: it seeds the task's noise) and
``split`` (list of B str, ``"train"`` for held-out tasks of the training distribution,
``"unseen"`` for the others: unseen scenes in 2D, starts outside region A on the arm).

:class:`TaskBatchSampler` draws ``tasks_per_batch`` distinct tasks, then
``trajectories_per_task`` expert trajectories of each (without replacement when the task has
that many), so every OT group of the context-aware coupling has ``trajectories_per_task``
members. Under DDP each rank draws its own stream (``seed + 1_000_003 * rank``) and validates
its share of the validation tasks. The sampler's position is saved in every checkpoint
(:meth:`PlannerDataModule.state_dict`), so a resumed run continues the interrupted epoch with
the batches the uninterrupted run would have drawn.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import torch
from lightning.pytorch import LightningDataModule
from torch.utils.data import DataLoader, Dataset, Sampler

from bflightning.scenes.split import validation_split
from bflightning.spaces import SPLITS, PlanarSpace, TaskSpace

__all__ = ["PlannerDataModule", "TaskBatchSampler", "data_identity"]



class TaskBatchSampler(Sampler):
    """Yields batches ``[(task, traj_indices), ...]``: ``tasks_per_batch`` distinct tasks, then
    ``trajectories_per_task`` of each task's ``K`` expert trajectories.

    Parameters
    ----------
    tasks : (T',) int array, the task indices to draw from
    n_trajectories : int, K (trajectories per task in the dataset)
    tasks_per_batch, trajectories_per_task : int
    batches : int, batches per epoch
    seed : int; epoch ``e`` draws from ``torch.Generator().manual_seed(seed + e)`` (no global
        seeding)
    skip : int, batches of the first epoch iterated to skip (a resumed epoch): they are drawn
        and dropped, so the stream is the same as without the interruption
    """

    def __init__(self, tasks, n_trajectories: int, tasks_per_batch: int,
                 trajectories_per_task: int, batches: int, seed: int = 0, skip: int = 0):
        self.tasks = np.asarray(tasks, dtype=np.int64)
        if self.tasks.size == 0:
            raise ValueError("no training tasks to sample from")
        self.K, self.B = int(n_trajectories), int(tasks_per_batch)
        self.M = int(trajectories_per_task)
        if self.B < 1 or self.M < 1:
            raise ValueError("tasks_per_batch and trajectories_per_task must be >= 1")
        self.batches, self.seed, self.epoch, self.skip = int(batches), int(seed), 0, int(skip)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.batches

    def _draw(self, g):
        T = len(self.tasks)
        pick = (torch.randperm(T, generator=g)[: self.B] if self.B <= T
                else torch.randint(T, (self.B,), generator=g))
        batch = []
        for i in pick.tolist():
            idx = (torch.randperm(self.K, generator=g)[: self.M] if self.M <= self.K
                   else torch.randint(self.K, (self.M,), generator=g))
            batch.append((int(self.tasks[i]), tuple(idx.tolist())))
        return batch

    def __iter__(self):
        g = torch.Generator().manual_seed(self.seed + self.epoch)
        skip, self.skip = self.skip, 0
        self.epoch += 1
        for b in range(self.batches):
            batch = self._draw(g)
            if b >= skip:
                yield batch


class _TrainTasks(Dataset):
    def __init__(self, data, maps, space):
        self.data, self.maps, self.space = data, maps, space
        self._scenes: dict = {}  # scene items by scene index (the arm's are JSON, made once)

    def __len__(self):
        return len(self.data.starts)

    def __getitem__(self, item):
        task, idx = item
        d = self.data
        return {"x1_world": torch.from_numpy(np.asarray(d.trajectories[task, list(idx)],
                                                        dtype=np.float64)),
                "start": torch.from_numpy(np.asarray(d.starts[task], dtype=np.float64)),
                "goal": torch.from_numpy(np.asarray(d.goals[task], dtype=np.float64)),
                "maps": torch.from_numpy(self.maps[task]),
                "task_id": torch.tensor(int(d.task_id[task])),
                "scene": self._scene(task)}

    def _scene(self, task):
        s = int(self.data.scene_index[int(task)])
        if s not in self._scenes:
            self._scenes[s] = self.space.scene_item(self.data, task)
        return self._scenes[s]


def _collate_train(items):
    out = {k: torch.stack([it[k] for it in items])
           for k in ("x1_world", "start", "goal", "maps", "task_id")}
    out["scenes"] = [it["scene"] for it in items]
    return out


class _ValTasks(Dataset):
    def __init__(self, data, space, tasks, index, maps, split):
        self.data, self.space, self.tasks, self.index = data, space, tasks, index
        self.maps, self.split = maps, split

    def __len__(self):
        return len(self.tasks)

    def __getitem__(self, i):
        d, task = self.data, int(self.tasks[i])
        return {"start": torch.from_numpy(np.asarray(d.starts[task], dtype=np.float64)),
                "goal": torch.from_numpy(np.asarray(d.goals[task], dtype=np.float64)),
                "maps": torch.from_numpy(self.maps[task]),
                "task_id": torch.tensor(int(d.task_id[task])),
                "index": torch.tensor(int(self.index[i])),
                "scene": self.space.scene_item(d, task), "split": self.split[i]}


def _collate_val(items):
    out = {k: torch.stack([it[k] for it in items])
           for k in ("start", "goal", "maps", "task_id", "index")}
    out["scenes"] = [it["scene"] for it in items]
    out["split"] = [it["split"] for it in items]
    return out


def data_identity(path, tasks_per_batch: int, trajectories_per_task: int,
                  batches_per_epoch: int, seed: int) -> dict:
    """The settings that make a training stream: the dataset (SHA-256 of its ``manifest.json``,
    which lists every shard's checksum, so a moved copy is the same data and a regenerated one
    is not; ``None`` when there is no manifest) and the batch sampler's settings, in the order
    ``bf fit`` reports the first difference."""
    manifest = Path(path) / "manifest.json"
    try:
        digest = hashlib.sha256(manifest.read_bytes()).hexdigest()
    except OSError:
        digest = None
    return {"path": digest, "tasks_per_batch": int(tasks_per_batch),
            "trajectories_per_task": int(trajectories_per_task),
            "batches_per_epoch": int(batches_per_epoch), "seed": int(seed)}


class PlannerDataModule(LightningDataModule):
    """Training and validation batches over a dataset of the task space (layout above).

    Parameters
    ----------
    path : str, dataset directory (manifest + sha256-verified shards), read by the space
    tasks_per_batch : int, B, default 16
    trajectories_per_task : int, M, default 16 (capped by the dataset's K)
    batches_per_epoch : int, default 500
    val_train_tasks : int, held-out tasks of the training distribution validated, default 16
        (at most all but one of them)
    val_unseen_tasks : int, unseen tasks validated, default 16
    seed : int, seeds the split and the batch sampler (explicit generators, no global seeding)
    num_workers : int, DataLoader workers, default 0 (the batches are views of arrays in memory)
    space : TaskSpace, the robot, its maps and the frame; ``bf fit`` passes the model's
        (default :class:`PlanarSpace`)
    """

    def __init__(self, path: str = "fixtures/data/pointmass2d-tiny", tasks_per_batch: int = 16,
                 trajectories_per_task: int = 16, batches_per_epoch: int = 500,
                 val_train_tasks: int = 16, val_unseen_tasks: int = 16, seed: int = 0,
                 num_workers: int = 0, space: TaskSpace | None = None):
        super().__init__()
        if tasks_per_batch < 1 or trajectories_per_task < 1 or batches_per_epoch < 1:
            raise ValueError("tasks_per_batch, trajectories_per_task and batches_per_epoch "
                             "must be >= 1")
        if val_train_tasks < 0 or val_unseen_tasks < 0:
            raise ValueError("val_train_tasks and val_unseen_tasks must be >= 0")
        self.path = path
        self.tasks_per_batch, self.trajectories_per_task = tasks_per_batch, trajectories_per_task
        self.batches_per_epoch = batches_per_epoch
        self.val_train_tasks, self.val_unseen_tasks = val_train_tasks, val_unseen_tasks
        self.seed, self.num_workers = int(seed), num_workers
        self.space = PlanarSpace() if space is None else space
        self.data = None
        self._ready = False
        self._resume: dict = {}

    @classmethod
    def from_dataset(cls, dataset, **kwargs) -> PlannerDataModule:
        """A DataModule over an in-memory dataset object (tests, notebooks)."""
        dm = cls(path="<in memory>", **kwargs)
        dm.data = dataset
        return dm

    def _load(self):
        if self.data is None:
            if not Path(self.path).exists():
                raise ValueError(f"dataset not found: {self.path}")
            self.data = self.space.load_dataset(self.path)
        return self.data

    def setup(self, stage: str | None = None) -> None:
        if self._ready:
            return
        d = self._load()
        split = self.space.task_split(d)
        if not np.any(split == "train"):
            raise ValueError(f"dataset {self.path} has no training tasks")
        self.train_idx, self.val_train_idx, self.val_unseen_idx = validation_split(
            split, self.val_train_tasks, self.val_unseen_tasks, self.seed, unseen=SPLITS[1])
        need = np.concatenate([self.train_idx, self.val_train_idx,
                               self.val_unseen_idx]).astype(np.int64)
        maps = self.space.dataset_maps(d, need)
        self.maps = np.zeros((len(d.starts), *maps.shape[1:]), np.float32)
        self.maps[need] = maps
        self.n_waypoints = int(d.trajectories.shape[2])
        self._ready = True

    def _rank(self) -> tuple[int, int]:
        t = self.trainer
        if t is None:
            return 0, 1
        return int(t.global_rank), int(t.world_size)

    def train_dataloader(self):
        K = int(self.data.trajectories.shape[1])
        rank, _ = self._rank()
        sampler = TaskBatchSampler(self.train_idx, K, self.tasks_per_batch,
                                   min(self.trajectories_per_task, K), self.batches_per_epoch,
                                   self.seed + 1_000_003 * rank)
        if self._resume:  # continue the interrupted epoch (see state_dict)
            sampler.set_epoch(self._resume["epoch"])
            sampler.skip = self._resume["consumed"]
            self._resume = {}
        return DataLoader(_TrainTasks(self.data, self.maps, self.space), batch_sampler=sampler,
                          collate_fn=_collate_train, num_workers=self.num_workers)

    def val_dataloader(self):
        tasks = np.concatenate([self.val_train_idx, self.val_unseen_idx]).astype(np.int64)
        split = [SPLITS[0]] * len(self.val_train_idx) + [SPLITS[1]] * len(self.val_unseen_idx)
        rank, world = self._rank()
        index = np.arange(len(tasks))[rank::world]  # this rank's share of the tasks
        if index.size == 0:
            return []
        ds = _ValTasks(self.data, self.space, tasks[index], index, self.maps,
                       [split[i] for i in index])
        return DataLoader(ds, batch_size=16, shuffle=False, collate_fn=_collate_val,
                          num_workers=self.num_workers)

    # -- exact resume -------------------------------------------------------------------------
    def identity(self) -> dict:
        """What makes the training stream this one (:func:`data_identity` of this module's
        settings); stored in every checkpoint so that ``bf fit`` refuses to resume on other
        data."""
        return data_identity(self.path, self.tasks_per_batch, self.trajectories_per_task,
                             self.batches_per_epoch, self.seed)

    def state_dict(self) -> dict:
        """The sampler's position: the epoch and the batches of it already trained on (read from
        the trainer's progress when a checkpoint is written after a training batch)."""
        t = self.trainer
        if t is None:
            return {}
        progress = t.fit_loop.epoch_loop.batch_progress.current
        return {"epoch": int(t.fit_loop.epoch_progress.current.processed),
                "consumed": int(progress.processed), "data": self.identity()}

    def load_state_dict(self, state: dict) -> None:
        if not state:
            return
        epoch, consumed = int(state["epoch"]), int(state["consumed"])
        if consumed >= self.batches_per_epoch:  # saved at the end of an epoch
            epoch, consumed = epoch + 1, 0
        self._resume = {"epoch": epoch, "consumed": consumed}
