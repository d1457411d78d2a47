"""Moved: the arm's flow training is :class:`bflightning.training.FlowMatchingModule` on a
:class:`~bflightning.training.JointSpace` (``FrankaModule(...)`` with the old arguments:
:func:`bflightning.training.legacy.FrankaModule`). Only a re-export for old callers."""

from bflightning.training.legacy import FrankaModule

__all__ = ["FrankaModule"]
