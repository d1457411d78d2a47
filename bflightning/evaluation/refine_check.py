"""SE(2) equivariance of plan + refine: the ``refine`` rows of ``bf check-equivariance``.

Refinement's cost, constraints and step commute with rigid motions (Sec. 8 of docs/method.md),
so ``refine(plan(T task)) == T refine(plan(task))`` up to rounding, for the planner's candidates
with the same noise. :func:`refine_checks` measures the largest world-frame error of that, with
the network and the refinement in float64 and in float32, on random tasks each under its own
random SE(2) motion, as :class:`bflightning.evaluation.equivariance.Check` rows named ``"refine"``.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence

import numpy as np
import torch

from bflightning.evaluation.equivariance import Check, random_tasks
from bflightning.planners import Planner
from bflightning.twins.refine import refine
from bfref.scene import Scene2D
from bfref.testing import random_se2

__all__ = ["REFINE_TOLERANCES", "refine_checks"]

#: dtype -> tolerance on the max absolute error (world units) of the ``refine`` rows. float64:
#: the plan agrees to ~1e-12 after a motion of size <= 10 and refinement's steps are Lipschitz, so
#: 1e-9 as for the plan rows. float32: the plans agree to ~1e-5 (plan rows' 1e-4); refinement
#: makes the same decisions (valid, stopped) on both copies except near a threshold, and then a
#: candidate takes one step more or less (<= max_step = 0.03), so 0.05 -- a missing rotation of
#: the scene or the gradient moves candidates by 0.1-1.
REFINE_TOLERANCES = {"float64": 1e-9, "float32": 0.05}


def refine_checks(
    planner: Planner,
    scenes: Sequence[Scene2D],
    *,
    transforms: int = 16,
    candidates: int = 4,
    steps: int = 2,
    iterations: int = 30,
    max_translation: float = 10.0,
    seed: int = 0,
    dtypes: Sequence[str] = ("float64", "float32"),
) -> list[Check]:
    """``refine`` rows: the largest error of ``refine(plan(T task)) - T refine(plan(task))``.

    Parameters
    ----------
    planner : a 2D flow Planner (canonicalized), e.g. from :func:`bflightning.planners.load`
    scenes : Scene2D list, world frame; task ``j`` uses ``scenes[j % len(scenes)]``
    transforms : int >= 1, random tasks, each under its own random SE(2) motion
    candidates : int >= 1, K per task; steps : Euler steps
    iterations : int >= 1, refinement iterations
    max_translation : float >= 0, largest translation of a motion (world units)
    seed : int, seeds tasks, motions and noise (its own generator; no global state)
    dtypes : subset of ("float64", "float32"), the dtypes of the network and the refinement

    Returns
    -------
    list of Check, one per dtype, named ``"refine"``, error in world units
    """
    rng = np.random.default_rng([int(seed), 12])
    B, K = int(transforms), int(candidates)
    task_scenes, s, g = random_tasks(scenes, B, rng)
    Ts = [random_se2(rng, max_translation=max_translation) for _ in range(B)]
    moved = [sc.transformed(T.theta, T.translation) for sc, T in zip(task_scenes, Ts, strict=True)]
    ms = np.array([T.apply(p) for T, p in zip(Ts, s, strict=True)])
    mg = np.array([T.apply(p) for T, p in zip(Ts, g, strict=True)])
    eps = torch.as_tensor(rng.standard_normal((B, K, planner.n_waypoints, 2)))
    rows = []
    for dt in dtypes:
        dtype = {"float64": torch.float64, "float32": torch.float32}[dt]
        p = dataclasses.replace(planner, net=copy.deepcopy(planner.net).to(dtype).eval())
        a = p.plan(torch.as_tensor(s), torch.as_tensor(g), task_scenes, eps, steps)
        b = p.plan(torch.as_tensor(ms), torch.as_tensor(mg), moved, eps, steps)
        ra = refine(a.to(dtype), task_scenes, iterations=iterations).trajectories.double().numpy()
        rb = refine(b.to(dtype), moved, iterations=iterations).trajectories.double().numpy()
        err = max(float(np.abs(rb[i] - T.apply(ra[i])).max()) for i, T in enumerate(Ts))
        rows.append(Check("refine", dt, err, REFINE_TOLERANCES[dt]))
    return rows
