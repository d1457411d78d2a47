"""Side effects of training, as Lightning callbacks: the exported planner and the resume point.

- :class:`ExportPlanner` writes the planner file (:func:`bflightning.planners.save` of the
  module's planner object: the EMA weights, the network's shape, the task space and the
  settings) into the run's log directory at the end of
  fit, on rank 0 (``planner.pt`` in 2D, ``franka-planner.pt`` on the arm), with the tasks the
  run held out (``info["validation"]``, :func:`validation_record`) so that evaluation can use
  the same in-distribution set.
- :class:`LastCheckpoint` writes ``<log dir>/checkpoints/last.ckpt`` every ``every_n_steps``
  optimiser steps and at the end of fit, independent of any top-k checkpointing; with it,
  ``bf fit --resume DIR`` (or ``--ckpt_path DIR/.../last.ckpt``) continues bit-identically
  (model, optimiser, schedule, EMA, the training generator of every rank and the batch
  sampler's position are all in the file).
- :class:`AtomicCheckpointIO` (installed by :class:`LastCheckpoint` for every checkpoint the
  run writes) writes each file next to its target and renames it into place: a process killed
  mid-write leaves the previous checkpoint intact and a ``.NAME.partial`` file in the same
  directory, which the next write replaces and the next run removes (never a file in $TMPDIR).
  Beside each checkpoint it writes ``NAME.sha256`` (JSON: the file's sha256 and its
  ``global_step``, atomically too): :func:`checkpoint_step` checks a checkpoint against it
  before a resume (a flipped byte is refused as damaged) and gives the step a resume picks the
  newest checkpoint by.
- :class:`PlanningMetricsCallback` plans a fixed set of 2D tasks with fixed noise at the end of
  each validation epoch and logs their :func:`bfref.metrics.evaluate` scores (a plug-in for any
  Trainer whose module exposes ``planner()``; the tables of the paper are
  :mod:`bflightning.evaluation`'s).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import torch
from lightning.pytorch import Callback
from lightning.pytorch.plugins.io import TorchCheckpointIO

from bflightning import planners
from bflightning.scenes.planar.data import load_dataset
from bfref import metrics

__all__ = ["ExportPlanner", "LastCheckpoint", "AtomicCheckpointIO", "PARTIAL_SUFFIX",
           "SIDECAR_SUFFIX", "checkpoint_step",
           "validation_record", "log_dir", "PlanningMetricsCallback"]

PARTIAL_SUFFIX = ".partial"
#: the checksum file beside a checkpoint: ``last.ckpt`` -> ``last.ckpt.sha256``
SIDECAR_SUFFIX = ".sha256"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _sidecar(path: Path) -> Path:
    return path.with_name(path.name + SIDECAR_SUFFIX)


def checkpoint_step(path) -> int | None:
    """The ``global_step`` recorded beside the checkpoint ``path`` (``NAME.sha256``), after
    checking the file's sha256 against it; None when there is no record (a checkpoint written
    before records existed). A one-line ValueError when the file differs from its record (a
    write killed between the two renames leaves the record's ``.partial``, which is accepted
    when it matches)."""
    path = Path(path)
    records = [p for p in (_sidecar(path), _partial(_sidecar(path))) if p.is_file()]
    if not records:
        return None
    digest = _sha256(path)
    for rec in records:
        try:
            d = json.loads(rec.read_text())
        except (OSError, ValueError, UnicodeDecodeError):
            continue
        if isinstance(d, dict) and d.get("sha256") == digest:
            step = d.get("global_step")
            return int(step) if isinstance(step, int) and not isinstance(step, bool) else None
    raise ValueError(f"{path} is damaged: its sha256 differs from the one recorded in "
                     f"{_sidecar(path).name} when it was written")


def log_dir(trainer) -> Path:
    """The run's directory: the logger's version directory, else ``default_root_dir``. Under DDP
    ``trainer.log_dir`` is a collective (rank 0 broadcasts it): call it on every rank."""
    return Path(trainer.log_dir or trainer.default_root_dir)


def _partial(path: Path) -> Path:
    return path.with_name(f".{path.name}{PARTIAL_SUFFIX}")


class AtomicCheckpointIO(TorchCheckpointIO):
    """:class:`TorchCheckpointIO` that writes ``.NAME.partial`` beside the target, fsyncs it and
    renames it over the target (one atomic step on POSIX file systems)."""

    def save_checkpoint(self, checkpoint, path, storage_options=None) -> None:
        if storage_options is not None:
            raise TypeError("AtomicCheckpointIO takes no storage_options")
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = _partial(path)
        side, side_tmp = _sidecar(path), _partial(_sidecar(path))
        try:
            with open(tmp, "wb") as fh:
                torch.save(checkpoint, fh)
                fh.flush()
                os.fsync(fh.fileno())
            step = checkpoint.get("global_step") if isinstance(checkpoint, dict) else None
            record = {"file": path.name, "sha256": _sha256(tmp),
                      "global_step": int(step) if isinstance(step, int) else None}
            with open(side_tmp, "w") as fh:
                fh.write(json.dumps(record) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)  # then the record: a kill between leaves its .partial
            os.replace(side_tmp, side)
        except BaseException:
            tmp.unlink(missing_ok=True)
            side_tmp.unlink(missing_ok=True)
            raise


class LastCheckpoint(Callback):
    """Keep ``<log dir>/checkpoints/last.ckpt`` at the latest step (see the module docstring).

    Parameters
    ----------
    every_n_steps : int >= 1, optimiser steps between writes, default 50
    """

    def __init__(self, every_n_steps: int = 50):
        if int(every_n_steps) < 1:
            raise ValueError(f"every_n_steps must be >= 1, got {every_n_steps}")
        self.every_n_steps = int(every_n_steps)
        self._written_at = -1

    def path(self, trainer) -> Path:
        return log_dir(trainer) / "checkpoints" / "last.ckpt"

    def setup(self, trainer, pl_module, stage: str) -> None:
        if type(trainer.strategy.checkpoint_io) is TorchCheckpointIO:
            trainer.strategy.checkpoint_io = AtomicCheckpointIO()
        folder = self.path(trainer).parent  # trainer.log_dir broadcasts: every rank asks
        if trainer.is_global_zero:  # what a killed write left behind
            if folder.is_dir():
                for stale in folder.glob(f".*{PARTIAL_SUFFIX}"):
                    stale.unlink(missing_ok=True)

    def _save(self, trainer) -> None:
        if trainer.global_step == self._written_at:
            return
        # a full checkpoint (optimiser, schedules, callbacks): what a resume needs; every rank
        # takes part (DDP)
        trainer.save_checkpoint(self.path(trainer), weights_only=False)
        self._written_at = trainer.global_step

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if trainer.global_step % self.every_n_steps == 0 and not trainer.sanity_checking:
            self._save(trainer)

    def on_train_end(self, trainer, pl_module) -> None:
        self._save(trainer)


class ExportPlanner(Callback):
    """Write the planner file of the trained module at the end of fit (rank 0).

    Parameters
    ----------
    filename : str or None, default the space's (``planner.pt`` / ``franka-planner.pt``)

    Attributes
    ----------
    path : Path or None, the file written at the end of fit (on rank 0; None before, and on the
        other ranks), for the launcher to report (``bf fit`` prints it)
    """

    def __init__(self, filename: str | None = None):
        self.filename = filename
        self.path = None

    def on_fit_end(self, trainer, pl_module) -> None:
        folder = log_dir(trainer)  # trainer.log_dir broadcasts: every rank asks
        if not trainer.is_global_zero:
            return
        name = self.filename or pl_module.space.planner_file
        info = {"global_step": int(trainer.global_step)}
        split = validation_record(getattr(trainer, "datamodule", None))
        if split:
            info["validation"] = split
        planners.save(pl_module.planner(), folder / name, info=info)
        self.path = folder / name


def validation_record(dm) -> dict:
    """Which tasks a DataModule held out and validated (plain types, for a planner file's
    ``info["validation"]``): the dataset path and its ``config_sha256``, the split seed,
    ``val_train_tasks``, the
    ``task_id`` of the held-out training-distribution tasks it validated and whether they are the
    dataset's own ``"heldout"`` tasks. Empty when ``dm`` is not a set-up PlannerDataModule."""
    data, idx = getattr(dm, "data", None), getattr(dm, "val_train_idx", None)
    if data is None or idx is None or not hasattr(data, "task_id"):
        return {}
    split = np.asarray(getattr(data, "split", []), dtype=str)
    manifest = getattr(data, "manifest", None) or {}
    return {"dataset": str(dm.path), "config_sha256": str(manifest.get("config_sha256", "")),
            "seed": int(dm.seed),
            "val_train_tasks": int(dm.val_train_tasks),
            "val_train_task_ids": [int(t) for t in np.asarray(data.task_id)[idx]],
            "dataset_heldout": bool(np.any(split == "heldout"))}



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
