"""Test helper: training modules and DataModules of :mod:`bflightning.training` from one flat
keyword list.

The tests size their networks with one small dict (``base_width=8, map_features=4, ...``) that
mixes settings of the task space (``map_features``, ``canonicalize``, ``reflect``,
``condition_on_limits``, ...) with settings of the module. ``build_planar(cls, **kw)`` and
``build_joint(cls, **kw)`` give each keyword to whichever of the two takes it (by signature)
and return ``cls(space=PlanarSpace(...) / JointSpace(...), ...)``; ``cls`` is
:class:`~bflightning.training.FlowMatchingModule`, :class:`~bflightning.training.DiffusionModule`
or :class:`~bflightning.training.PlannerDataModule`. Every default is the class's own: a test that
needs the arm's training settings (``configs/franka-small.yaml``) passes them.

``tiny_planar_data(**kw)`` is the DataModule of the tiny 2D fixture (``TINY_2D``, committed with the
repository): a test that needs it fails when it is missing, it is never skipped.
"""

from __future__ import annotations

import inspect
from pathlib import Path

from bflightning.training import JointSpace, PlanarSpace, PlannerDataModule

__all__ = ["build_planar", "build_joint", "tiny_planar_data", "TINY_2D"]

#: the tiny 2D dataset fixture (fixtures/data/make_pointmass2d_tiny.py)
TINY_2D = Path(__file__).resolve().parents[1] / "fixtures" / "data" / "pointmass2d-tiny"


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


def tiny_planar_data(*, setup: bool = True, **kw) -> PlannerDataModule:
    """``PlannerDataModule(TINY_2D, **kw)``, set up for ``fit`` unless ``setup`` is False.
    Raises FileNotFoundError when the fixture is missing (it is part of the repository)."""
    if not (TINY_2D / "manifest.json").is_file():
        raise FileNotFoundError(f"the tiny 2D fixture is missing: {TINY_2D}/manifest.json")
    dm = PlannerDataModule(str(TINY_2D), **kw)
    if setup:
        dm.setup("fit")
    return dm
