"""``PlanningMetricsCallback``: log planning metrics of the current planner at validation time.

A plug-in for any Lightning Trainer whose LightningModule exposes ``planner()`` (a
:class:`~bflightning.planners.Planner` of its planning weights and settings, as
:class:`~bflightning.training.FlowMatchingModule` does; 2D tasks). It plans a fixed set of tasks
with fixed
noise (so successive values are comparable), scores them with :func:`bfref.metrics.evaluate` and
logs ``<prefix>/success_rate``, ``<prefix>/valid_rate``, ``<prefix>/collision_intensity`` and
``<prefix>/path_length``; every result is also kept in ``callback.history``.
"""

from __future__ import annotations

import numpy as np
import torch
from lightning.pytorch.callbacks import Callback

from bflightning.scenes.planar.data import load_dataset
from bfref import metrics

__all__ = ["PlanningMetricsCallback"]


class PlanningMetricsCallback(Callback):
    """Plan validation tasks and log their metrics at the end of each validation epoch.

    Tasks come from, in this order: the explicit ``scenes``/``starts``/``goals``; the dataset at
    ``dataset`` (its tasks on ``split`` scenes, the first ``tasks`` of them); or the Trainer's
    DataModule, when it is a :class:`~bflightning.training.PlannerDataModule` (its unseen-scene
    validation tasks).

    Parameters
    ----------
    dataset : str, optional, a dataset directory
        (:func:`bflightning.scenes.planar.data.load_dataset`)
    split : "train" or "unseen", default "unseen"
    tasks : int, number of tasks, default 8
    candidates : int, K per task, default 40
    steps : int, optional, Euler steps (default: the module's planner setting)
    omega : float, optional, guidance weight (default: the module's planner setting)
    seed : int, seed of the fixed noise, default 0
    prefix : str, metric name prefix, default "plan"
    every_n_epochs : int, run on every n-th validation epoch, default 1
    scenes, starts, goals : explicit tasks (list of Scene2D, (T, 2), (T, 2) world frame)
    """

    def __init__(self, dataset: str | None = None, split: str = "unseen", tasks: int = 8,
                 candidates: int = 40, steps: int | None = None, omega: float | None = None,
                 seed: int = 0, prefix: str = "plan", every_n_epochs: int = 1,
                 scenes=None, starts=None, goals=None):
        super().__init__()
        if split not in ("train", "unseen"):
            raise ValueError(f"split must be 'train' or 'unseen', got {split!r}")
        if candidates < 1 or tasks < 1 or every_n_epochs < 1:
            raise ValueError("tasks, candidates and every_n_epochs must be >= 1")
        self.dataset, self.split, self.n_tasks = dataset, split, int(tasks)
        self.candidates, self.steps, self.omega = int(candidates), steps, omega
        self.seed, self.prefix, self.every_n_epochs = int(seed), prefix, int(every_n_epochs)
        self._tasks = None
        if scenes is not None:
            self._tasks = (list(scenes), np.asarray(starts, np.float64).reshape(-1, 2),
                           np.asarray(goals, np.float64).reshape(-1, 2))
            if not len(self._tasks[0]) == len(self._tasks[1]) == len(self._tasks[2]):
                raise ValueError("scenes, starts and goals must have the same length")
        self.history: list[dict] = []
        self._calls = 0

    def _resolve(self, trainer):
        if self._tasks is not None:
            return self._tasks
        if self.dataset is not None:
            d = load_dataset(self.dataset)
            split = np.asarray(d.scene_split)[np.asarray(d.scene_index)]
            idx = np.flatnonzero(split == self.split)[: self.n_tasks]
        else:
            dm = getattr(trainer, "datamodule", None)
            if dm is None or not hasattr(dm, "val_unseen_idx"):
                raise ValueError("PlanningMetricsCallback needs tasks: pass dataset=... or "
                                 "scenes/starts/goals, or use PlannerDataModule")
            d = dm.data
            held = dm.val_unseen_idx if self.split == "unseen" else dm.val_train_idx
            idx = np.asarray(held)[: self.n_tasks]
        if idx.size == 0:
            raise ValueError(f"no {self.split} tasks to plan")
        self._tasks = ([d.scenes[int(d.scene_index[i])] for i in idx],
                       np.asarray(d.starts[idx], np.float64),
                       np.asarray(d.goals[idx], np.float64))
        return self._tasks

    def compute(self, pl_module, trainer=None) -> dict:
        """Plan the tasks with ``pl_module``'s planner and return the summary as a dict."""
        scenes, starts, goals = self._resolve(trainer)
        planner = pl_module.planner()  # the module's planning weights and settings
        if self.omega is not None:
            planner = planner.with_settings(omega=self.omega)
        net = planner.net
        g = torch.Generator().manual_seed(self.seed)
        eps = torch.randn(len(scenes), self.candidates, planner.n_waypoints, planner.d, generator=g,
                          dtype=torch.float64)
        was_training = net.training
        net.eval()
        try:
            x = planner.plan(torch.as_tensor(starts), torch.as_tensor(goals), scenes, eps,
                             self.steps).cpu().numpy()
        finally:
            net.train(was_training)
        res = [metrics.evaluate(x[b], scenes[b], start=starts[b], goal=goals[b])
               for b in range(len(scenes))]
        s = metrics.summarize(res)
        return {"success_rate": s.success_rate, "valid_rate": s.valid_rate,
                "collision_intensity": s.collision_intensity, "path_length": s.path_length}

    def on_validation_epoch_end(self, trainer, pl_module):
        if trainer.sanity_checking:
            return
        self._calls += 1
        if (self._calls - 1) % self.every_n_epochs:
            return
        out = self.compute(pl_module, trainer)
        self.history.append({"step": int(trainer.global_step), **out})
        for k, v in out.items():
            if np.isfinite(v):
                pl_module.log(f"{self.prefix}/{k}", float(v), batch_size=1)
