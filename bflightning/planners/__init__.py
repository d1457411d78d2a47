"""Planners: one object for every method and robot.

``load(path) -> Planner``; ``planner.plan(start, goal, scenes, eps, steps)`` is what every
consumer calls. See :mod:`bflightning.planners.base` (the Planner), :mod:`.settings` (typed
settings), :mod:`.flow`, :mod:`.diffusion` and :mod:`.checkpoint` (the one file format).
"""

from bflightning.planners.base import DISPLAY_NAMES, Planner, default_name
from bflightning.planners.checkpoint import (
    export,
    load,
    make_planner,
    planner_from_hparams,
    save,
    spec,
)
from bflightning.planners.diffusion import DiffusionPlanner
from bflightning.planners.flow import FlowPlanner
from bflightning.planners.settings import (
    FLOW_GUIDANCE,
    DiffusionSettings,
    FlowSettings,
    GuidanceSettings,
)

__all__ = [
    "Planner",
    "FlowPlanner",
    "DiffusionPlanner",
    "FlowSettings",
    "DiffusionSettings",
    "GuidanceSettings",
    "FLOW_GUIDANCE",
    "DISPLAY_NAMES",
    "default_name",
    "load",
    "save",
    "export",
    "spec",
    "make_planner",
    "planner_from_hparams",
]
