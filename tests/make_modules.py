"""Test helper: training modules and DataModules of :mod:`bflightning.training` from one flat
keyword list.

The tests size their networks with one small dict (``base_width=8, map_features=4, ...``) that
mixes settings of the task space (``map_features``, ``canonicalize``, ``reflect``,
``condition_on_limits``, ...) with settings of the module. ``build_planar(cls, **kw)`` and
``build_joint(cls, **kw)`` give each keyword to whichever of the two takes it (by signature)
and return ``cls(space=PlanarSpace(...) / JointSpace(...), ...)``; ``cls`` is
:class:`~bflightning.training.FlowMatchingModule`, :class:`~bflightning.training.DiffusionModule`
or :class:`~bflightning.training.PlannerDataModule`. Every default is the class's own: a test that
needs the arm's training settings (``configs/franka.yaml``) passes them.
"""

from __future__ import annotations

import inspect

from bflightning.training import JointSpace, PlanarSpace

__all__ = ["build_planar", "build_joint"]


def _build(space_cls, cls, kw: dict):
    space_keys = set(inspect.signature(space_cls).parameters)
    cls_keys = set(inspect.signature(cls).parameters)
    unknown = sorted(set(kw) - space_keys - cls_keys)
    if unknown:
        raise TypeError(f"{cls.__name__} on {space_cls.__name__} takes no {unknown}")
    space = space_cls(**{k: v for k, v in kw.items() if k in space_keys})
    return cls(space=space, **{k: v for k, v in kw.items() if k not in space_keys})


def build_planar(cls, **kw):
    """``cls(space=PlanarSpace(<its keywords>), <the rest>)``."""
    return _build(PlanarSpace, cls, kw)


def build_joint(cls, **kw):
    """``cls(space=JointSpace(<its keywords>), <the rest>)``."""
    return _build(JointSpace, cls, kw)
