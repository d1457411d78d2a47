"""Training: one base LightningModule, the flow-matching and diffusion methods, one DataModule,
the task spaces that make them train the planar point mass or the arm (the robots' one
classes of :mod:`bflightning.spaces`, re-exported under the names configs use), and the callbacks
(export, resume point, planning metrics). ``bf fit`` (``cli/commands/fit.py``) is the launcher."""

from bflightning.spaces import JointSpace, PlanarSpace, TaskSpace
from bflightning.training.base import PlannerModule
from bflightning.training.callbacks import (
    AtomicCheckpointIO,
    ExportPlanner,
    LastCheckpoint,
    PlanningMetricsCallback,
)
from bflightning.training.data import PlannerDataModule, TaskBatchSampler
from bflightning.training.diffusion import DiffusionModule
from bflightning.training.flow import FlowMatchingModule

__all__ = ["PlannerModule", "FlowMatchingModule", "DiffusionModule", "PlannerDataModule",
           "TaskBatchSampler", "TaskSpace", "PlanarSpace", "JointSpace", "ExportPlanner",
           "LastCheckpoint", "AtomicCheckpointIO", "PlanningMetricsCallback"]
