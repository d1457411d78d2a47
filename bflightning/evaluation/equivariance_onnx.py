"""The SE(2)-equivariance check of an exported planner (``bf check-equivariance --onnx F.onnx``),
and its plans against the torch planner it was exported from.

For random tasks on scenes and random rigid motions ``T`` (angle uniform, translation up to
``max_translation``), with the same canonical noise on both sides:

- ``onnx_plan``: ``plan(T task) - T plan(task)`` of the exported planner
  (:class:`bflightning.runtime.onnx_planner.OnnxPlanner`: onnxruntime field, bfref frames,
  prior and Euler steps), float32 field in a float64 plan;
- ``onnx_vs_torch`` (when the torch planner is given): the exported planner's plans against
  :meth:`bflightning.planners.Planner.plan` of the same tasks and noise.

Tolerances (:data:`ONNX_TOLERANCES`) carry their reasons.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from bflightning.evaluation.equivariance import Check, random_tasks
from bflightning.planners import Planner
from bflightning.runtime.onnx_planner import OnnxPlanner
from bfref.scene import Scene2D
from bfref.testing import random_se2

__all__ = ["ONNX_TOLERANCES", "check_onnx"]

#: (check name, dtype) -> tolerance on the max absolute error (world units)
ONNX_TOLERANCES: dict[tuple[str, str], float] = {
    # as the torch planner's float32 plan_guided (bflightning.evaluation.equivariance.TOLERANCES):
    # a canonical input that differs by ~1e-15 may round to the neighbouring float32 (relative
    # 6e-8); the network amplifies it, omega doubles it, the Euler steps accumulate it
    ("onnx_plan", "float32"): 1e-4,
    # the same float32 inputs on both sides, different kernels (onnxruntime's MLAS against
    # torch's oneDNN convolutions and their summation orders: a few ulp of |v| <= ~3 per call),
    # times omega and accumulated over the steps; measured 1.3e-6 on the shipped 2D planner
    ("onnx_vs_torch", "float32"): 1e-4,
}


def check_onnx(exported: OnnxPlanner, scenes: Sequence[Scene2D], *, transforms: int = 16,
               candidates: int = 4, steps: int = 2, max_translation: float = 10.0,
               seed: int = 0, planner: Planner | None = None) -> list[Check]:
    """The rows of the module docstring.

    Parameters
    ----------
    exported : OnnxPlanner (:func:`bflightning.runtime.onnx_planner.load`)
    scenes : Scene2D list, the tasks are drawn on them (:func:`random_tasks`)
    transforms : int >= 1, tasks, each under its own random rigid motion
    candidates : int >= 1, K per task; steps : int >= 1, Euler steps
    max_translation : float >= 0, half-side of the translations (world units)
    seed : int, seeds the tasks, the motions and the noise
    planner : Planner, optional: the torch planner the file was exported from (adds
        ``onnx_vs_torch``)

    Returns
    -------
    list of Check
    """
    rng = np.random.default_rng(seed)
    task_scenes, s, g = random_tasks(scenes, transforms, rng)
    Ts = [random_se2(rng, max_translation=max_translation) for _ in range(transforms)]
    eps = rng.standard_normal((transforms, candidates, exported.n_waypoints, exported.d))
    moved = [sc.transformed(T.theta, T.translation) for sc, T in zip(task_scenes, Ts, strict=True)]
    Ms = np.array([T.apply(p) for T, p in zip(Ts, s, strict=True)])
    Mg = np.array([T.apply(p) for T, p in zip(Ts, g, strict=True)])
    x = exported.plan(s, g, task_scenes, eps, steps)
    xm = exported.plan(Ms, Mg, moved, eps, steps)
    err = max(float(np.abs(xm[i] - T.apply(x[i])).max()) for i, T in enumerate(Ts))
    rows = [Check("onnx_plan", "float32", err, ONNX_TOLERANCES[("onnx_plan", "float32")])]
    if planner is not None:
        with torch.no_grad():
            xt = planner.plan(torch.from_numpy(s), torch.from_numpy(g), task_scenes,
                              torch.from_numpy(eps), steps).numpy()
        rows.append(Check("onnx_vs_torch", "float32", float(np.abs(xt - x).max()),
                          ONNX_TOLERANCES[("onnx_vs_torch", "float32")]))
    return rows
