"""Cheap repair of near-valid 2D candidates by clipped gradient steps on the collision hinge."""

from __future__ import annotations

import torch

from bflightning.planners.diffusion import guide
from bflightning.spaces import collision_cost
from bflightning.twins import canon
from bfref import metrics

__all__ = ["repair"]


def repair(
    x_world,
    start,
    goal,
    scenes,
    *,
    steps: int = 5,
    max_step: float = 0.01,
    margin: float = metrics.DEFAULT_MARGIN,
    clearance: float = 0.02,
):
    """Cheap repair of near-valid candidates: ``steps`` projected gradient steps on the scene's
    signed-distance hinge (:func:`bflightning.planners.diffusion.guide` on
    :func:`bflightning.spaces.collision_cost`), each
    waypoint moving at most ``max_step`` per step, end waypoints fixed.

    Parameters
    ----------
    x_world : (B, K, N, 2) tensor, world frame
    start, goal : (B, 2) float64 tensors, world frame
    scenes : list of B Scene2D

    Returns
    -------
    (B, K, N, 2) float64 tensor, world frame
    """
    x_canon = canon.canonicalize(x_world.double(), start, goal)
    with torch.inference_mode(False):
        fs, fg = start.detach().clone().double(), goal.detach().clone().double()
    scenes = list(scenes)

    def cost(x):
        xw = canon.decanonicalize(x, fs, fg)
        return 1.0 * collision_cost(xw, scenes, margin=margin, clearance=clearance)

    y = guide(x_canon, cost, guide_steps=int(steps), lr=1.0, max_step=float(max_step))
    out = canon.decanonicalize(y, start, goal)
    out[..., 0, :], out[..., -1, :] = x_world[..., 0, :].double(), x_world[..., -1, :].double()
    return out
