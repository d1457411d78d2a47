"""Training: one base LightningModule, the flow-matching and diffusion methods, one DataModule,
the task spaces that make them train the planar point mass or the arm, and the callbacks
(export, resume point, planning metrics). ``bf fit`` (``cli/commands/fit.py``) is the launcher."""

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
from bflightning.training.spaces import JointSpace, PlanarSpace, TaskSpace

__all__ = ["PlannerModule", "FlowMatchingModule", "DiffusionModule", "PlannerDataModule",
           "TaskBatchSampler", "TaskSpace", "PlanarSpace", "JointSpace", "ExportPlanner",
           "LastCheckpoint", "AtomicCheckpointIO", "PlanningMetricsCallback"]
