"""Moved: the one DataModule and task batch sampler of both robots are
:class:`bflightning.training.PlannerDataModule` and :class:`bflightning.training.TaskBatchSampler`
(``PlannerDataModule(...)`` with the old 2D arguments:
:func:`bflightning.training.legacy.PlannerDataModule2D`). Only a re-export for old callers."""

from bflightning.training.data import TaskBatchSampler
from bflightning.training.legacy import PlannerDataModule2D as PlannerDataModule

__all__ = ["PlannerDataModule", "TaskBatchSampler"]
