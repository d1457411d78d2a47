"""bflightning: the torch twins of bfref, the planner networks, the planners, the Lightning
trainer and the evaluation.

The names a user starts from, imported lazily (``import bflightning`` loads no torch):

- :func:`load` (:func:`bflightning.planners.load`): a saved planner file as a :class:`Planner`;
- :class:`Planner`, :class:`FlowSettings`, :class:`DiffusionSettings` (:mod:`bflightning.planners`);
- :class:`PlanarSpace`, :class:`JointSpace` (:mod:`bflightning.spaces`), the task spaces.

>>> import bflightning
>>> planner = bflightning.load("fixtures/checkpoints/pointmass2d-small.pt")  # doctest: +SKIP
"""

from __future__ import annotations

import importlib

__all__ = ["load", "Planner", "FlowSettings", "DiffusionSettings", "PlanarSpace", "JointSpace"]

_FACE = {
    "load": "bflightning.planners",
    "Planner": "bflightning.planners",
    "FlowSettings": "bflightning.planners",
    "DiffusionSettings": "bflightning.planners",
    "PlanarSpace": "bflightning.spaces",
    "JointSpace": "bflightning.spaces",
}
#: old module names kept as aliases: ``bflightning.tasks`` is what tests/test_compat.py patches
#: (``tasks._needs_null``, b70044d's CFG-doubling rule), the module that holds that rule now
_ALIASES = {"tasks": "bflightning.twins.cfg"}


def __getattr__(name: str):
    if name in _FACE:
        return getattr(importlib.import_module(_FACE[name]), name)
    if name in _ALIASES:
        return importlib.import_module(_ALIASES[name])
    raise AttributeError(f"module 'bflightning' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
