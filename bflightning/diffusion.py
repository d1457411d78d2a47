"""Moved: the 2D MPD training module is :class:`bflightning.training.DiffusionModule` on a
:class:`~bflightning.training.PlanarSpace`; its sampler is :mod:`bflightning.planners.diffusion`.

``DiffusionModule(...)`` with the old flat arguments is
:func:`bflightning.training.legacy.DiffusionModule2D`. Only a re-export for old callers.
"""

from bflightning.training.legacy import DiffusionModule2D as DiffusionModule

__all__ = ["DiffusionModule"]
