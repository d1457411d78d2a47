"""The robots' stages of any-time planning (:func:`bflightning.planners.anytime.plan_first_valid`):
a ``check`` and a ``refine`` callable per robot, the same ones ``bf plan``, ``bf bench`` and the
MoveIt benchmark use.

- 2D: :func:`planar_stages`: :func:`bfref.metrics.evaluate` (exact analytic check, ends within
  1e-3) and :func:`bfref.refine.refine` (NumPy, as ``bf plan``);
- the arm: :func:`arm_stages`: :func:`bflightning.franka.metrics.evaluate` (limits, table,
  obstacles, self-collision; FCL) and :func:`bflightning.franka.refine.refine_joint`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from bflightning.planners.anytime import plan_first_valid
from bfref import metrics
from bfref.refine import refine as refine_2d

__all__ = ["Stages", "planar_stages", "arm_stages", "first_valid"]


class Stages(NamedTuple):
    """``check(x (k, N, d)) -> (k,) bool`` and ``refine(x (k, N, d)) -> (k, N, d)`` (None: no
    refinement), world frame, float64 arrays."""

    check: object
    refine: object


def planar_stages(scene, start, goal, *, margin: float = metrics.DEFAULT_MARGIN,
                  iterations: int = 30) -> Stages:
    """The point mass's stages on ``scene`` (``iterations`` 0: no refinement)."""

    def check(x):
        return metrics.evaluate(x, scene, margin=margin, start=start, goal=goal).valid

    def refine(x):
        return refine_2d(x, scene, iterations=int(iterations), margin=margin).trajectories

    return Stages(check, refine if iterations else None)


def arm_stages(scene, checker, start, goal, *, iterations: int = 30) -> Stages:
    """The Panda's stages: ``checker`` (a FrankaCollisionChecker of ``scene``, built once by the
    caller) and joint-space refinement on ``scene`` (``iterations`` 0: none)."""
    # FCL and the sphere model: loaded only when the arm plans
    from bflightning.franka.metrics import evaluate
    from bflightning.franka.refine import refine_joint

    def check(x):
        return evaluate(x, checker, start=start, goal=goal).valid

    def refine(x):
        r = refine_joint(torch.from_numpy(np.ascontiguousarray(x))[None], [scene],
                         iterations=int(iterations), robot=checker.robot)
        return np.asarray(r.trajectories[0].numpy(), np.float64)

    return Stages(check, refine if iterations else None)


def first_valid(planner, start, goal, scene, eps, stages: Stages, **kwargs):
    """:func:`~bflightning.planners.anytime.plan_first_valid` with a robot's ``stages``."""
    return plan_first_valid(planner, start, goal, scene, eps, stages.check, stages.refine,
                            **kwargs)
