"""The states the paper's Fig. 3 shows: a flow's candidates after each Euler step, in the world
frame and in the task's canonical frame, with the obstacle maps to draw them on.

The library only computes them; :func:`cli.plotting.draw_flow_steps` draws them.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from bflightning.evaluation.tasks import task_noise
from bflightning.planners import FlowPlanner
from bflightning.spaces import PlanarSpace
from bflightning.twins.scene import canonical_signed_distance
from bfref import metrics
from bfref.scene import Scene2D

__all__ = ["FlowSteps", "flow_steps"]


class FlowSteps(NamedTuple):
    """Every state of one task's flow, ready to draw.

    Fields
    ------
    world : (S+1, K, N, 2) float64 array, world frame
    canon : (S+1, K, N, 2) float64 array, canonical frame
    valid : (K,) bool array, the final candidates' validity
    sdf_world, sdf_canon : (256, 256) float arrays, signed distance on a grid of each frame
    extent_world, extent_canon : [x_min, x_max, y_min, y_max] of each grid
    ends_world, ends_canon : ((2,), (2,)) start and goal in each frame
    name : str, the planner's name
    """

    world: np.ndarray
    canon: np.ndarray
    valid: np.ndarray
    sdf_world: np.ndarray
    sdf_canon: np.ndarray
    extent_world: list
    extent_canon: list
    ends_world: tuple
    ends_canon: tuple
    name: str


def flow_steps(
    planner: FlowPlanner,
    scene: Scene2D,
    start,
    goal,
    *,
    steps: int = 5,
    candidates: int = 40,
    seed: int = 0,
    margin: float = metrics.DEFAULT_MARGIN,
    resolution: int = 256,
) -> FlowSteps:
    """The flow's state after each Euler step for one task (the paper's Fig. 3).

    Parameters
    ----------
    planner : FlowPlanner of a canonicalized 2D bridge-prior checkpoint
    scene : Scene2D; start, goal : (2,) float arrays, world frame
    steps, candidates, seed : Euler steps S, K, seed of the noise (:func:`task_noise`, task 0)
    margin : float, the point mass's radius (validity of the final candidates)
    resolution : int, side of the signed-distance grids

    Returns
    -------
    FlowSteps
    """
    if (not isinstance(planner, FlowPlanner) or planner.settings.prior != "bridge"
            or not getattr(planner.space, "canonicalize", False)
            or not isinstance(planner.space, PlanarSpace)):
        raise ValueError(
            "--figure needs a canonicalized 2D bridge-prior checkpoint "
            "(it draws the canonical frame)"
        )
    size = planner.space.map_size
    st = torch.as_tensor(np.asarray(start, dtype=np.float64))[None]
    gl = torch.as_tensor(np.asarray(goal, dtype=np.float64))[None]
    eps = task_noise(seed, 0, candidates, planner.n_waypoints)
    world = planner.path(st, gl, [scene], eps, int(steps))[:, 0].numpy()  # (S+1, K, N, 2)
    canon_path = planner.path(st, gl, [scene], eps, int(steps), frame="net")[:, 0].numpy()
    valid = metrics.evaluate(world[-1], scene, margin=margin, start=start, goal=goal).valid
    sdf_c = canonical_signed_distance(
        scene, st[0], gl[0], size=size, resolution=int(resolution)
    ).numpy()
    d = float(np.hypot(*(np.asarray(goal) - np.asarray(start))))
    ext_c = [d / 2 - size / 2, d / 2 + size / 2, -size / 2, size / 2]
    cx, cy, hw, hh, _ = scene.workspace
    r = float(np.hypot(hw, hh)) * 1.02
    xs = np.linspace(cx - r, cx + r, int(resolution))
    ys = np.linspace(cy - r, cy + r, int(resolution))
    X, Y = np.meshgrid(xs, ys)
    sdf_w = scene.signed_distance(np.stack([X, Y], -1))
    ext_w = [cx - r, cx + r, cy - r, cy + r]
    return FlowSteps(
        world=world,
        canon=canon_path,
        valid=np.asarray(valid, dtype=bool),
        sdf_world=sdf_w,
        sdf_canon=sdf_c,
        extent_world=ext_w,
        extent_canon=ext_c,
        ends_world=(np.asarray(start, dtype=np.float64), np.asarray(goal, dtype=np.float64)),
        ends_canon=((0.0, 0.0), (d, 0.0)),
        name=str(planner.name),
    )
