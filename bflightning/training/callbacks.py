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
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from lightning.pytorch import Callback
from lightning.pytorch.plugins.io import TorchCheckpointIO

from bflightning import planners

__all__ = ["ExportPlanner", "LastCheckpoint", "AtomicCheckpointIO", "PARTIAL_SUFFIX",
           "validation_record", "log_dir"]

PARTIAL_SUFFIX = ".partial"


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
        try:
            with open(tmp, "wb") as fh:
                torch.save(checkpoint, fh)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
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
        trainer.save_checkpoint(self.path(trainer))  # every rank takes part (DDP)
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
