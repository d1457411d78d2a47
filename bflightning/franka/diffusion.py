"""Moved: the arm's MPD training is :class:`bflightning.training.DiffusionModule` on a
:class:`~bflightning.training.JointSpace` (``FrankaDiffusionModule(...)`` with the old arguments:
:func:`bflightning.training.legacy.FrankaDiffusionModule`); its sampler is
:mod:`bflightning.planners.diffusion`. Only a re-export for old callers."""

from bflightning.training.legacy import FrankaDiffusionModule

__all__ = ["FrankaDiffusionModule"]
