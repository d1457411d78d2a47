"""The one entry point that scores a planner, :func:`evaluate_planner`, and the PointMass2D
rows: plan every evaluation task at every step count and aggregate the metrics into table rows
(one row per method, step count and split; see :mod:`bflightning.evaluation`).

:func:`evaluate_planner` dispatches on the planner's robot (``planner.space.kind``): a planar
planner gets :func:`planar_rows` (here), a Panda planner
:func:`bflightning.evaluation.franka.joint_task_rows` (per-task joint-space rows). The two
robots' protocols differ (task sets, metrics, aggregation), so each keeps its own keywords; the
entry point is one name, the robot picks the scoring."""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
import torch
from tqdm import tqdm

from bflightning.evaluation.franka import joint_task_rows
from bflightning.evaluation.repair import repair
from bflightning.evaluation.stats import bootstrap_ci
from bflightning.evaluation.tasks import EvalTasks, task_noise
from bflightning.planners import load
from bflightning.twins.refine import refine
from bfref import metrics

__all__ = ["ROW_KEYS", "evaluate_planner", "planar_rows"]

#: Keys every JSON row carries (rates in percent); ``*_ci`` keys hold ``[low, high]``.
ROW_KEYS = (
    "method",
    "steps",
    "split",
    "success_rate",
    "valid_rate",
    "collision_intensity",
    "path_length",
    "diversity",
    "time_s",
)


def evaluate_planner(planner, tasks, **options) -> list[dict]:
    """Score a planner on tasks: the rows of its robot's protocol (``planner.space.kind``).

    Parameters
    ----------
    planner : Planner, or the path of a planner file (:func:`bflightning.planners.load`); an
        object without ``space`` (only ``plan``, ``name``, ``n_waypoints``) counts as planar
    tasks : the tasks, by robot: EvalTasks (:func:`bflightning.evaluation.make_tasks`) for a
        planar planner; the path of a Franka dataset for a Panda planner
    **options : the keywords of the robot's scoring: :func:`planar_rows` (``steps``,
        ``candidates``, ``seed``, ``n_boot``, ``progress``, ``margin``, ``planner_kwargs``,
        ``repair_steps``, ``refine_iterations``) or
        :func:`bflightning.evaluation.franka.joint_task_rows` (``tasks_per_pair``,
        ``candidates``, ``seed``, ``margin``, ``pairs``, ``steps``, ``task_indices``,
        ``refine_iterations``, ``on_task``)

    Returns
    -------
    list of dict: planar, one row per step count (aggregated over the tasks, bootstrap
    intervals); Panda, one row per task

    Raises a one-line ValueError for tasks of the wrong kind or a robot without a protocol.
    """
    planner = planner if hasattr(planner, "plan") else load(planner)
    # a stand-in planner without a task space (an expert oracle in the tests) plans 2D tasks;
    # the space says whether it drives an arm (its robot's tabletop rows) or not (the 2D rows)
    arm = getattr(getattr(planner, "space", None), "arm", None)
    if arm is None:
        if not isinstance(tasks, EvalTasks):
            raise ValueError(f"a planar planner is scored on EvalTasks (make_tasks), got "
                             f"{type(tasks).__name__}")
        return planar_rows(planner, tasks, **options)
    if isinstance(tasks, EvalTasks):
        raise ValueError(f"{planner.space.robot_title} planner is scored on an arm dataset (its "
                         "path), not on EvalTasks")
    return joint_task_rows(planner, tasks, **options)


def planar_rows(
    planner,
    tasks: EvalTasks,
    *,
    steps: Sequence[int] = (2, 3, 4, 5),
    candidates: int = 40,
    seed: int = 0,
    n_boot: int = 1000,
    progress: bool = True,
    margin: float = metrics.DEFAULT_MARGIN,
    planner_kwargs: dict | None = None,
    repair_steps: int = 0,
    refine_iterations: int = 0,
):
    """Plan every task at every step count and aggregate the metrics into table rows (what
    :func:`evaluate_planner` returns for a planar planner).

    Parameters
    ----------
    planner : Planner (:func:`bflightning.planners.load`)
    tasks : EvalTasks
    steps : sequence of int >= 1
    candidates : int, K per task (default 40)
    seed : int, seeds the noise (:func:`task_noise`) and the bootstrap
    n_boot : int, bootstrap resamples
    progress : bool, a tqdm bar on stderr
    margin : float, the point mass's radius
    planner_kwargs : dict, settings overrides (``planner.with_settings(**planner_kwargs)``,
        e.g. ``omega``)
    repair_steps : int >= 0, default 0; when > 0, also report rows ``"<name>+repair"`` for the same
        candidates after :func:`repair` (their ``time_s`` includes planning and repair); the pure
        planner's rows are unchanged
    refine_iterations : int >= 0, default 0; when > 0, also report rows ``"<name>+refine"`` for
        the same candidates after :func:`bflightning.twins.refine.refine` with at most this many
        iterations (its other settings at their defaults, ``margin`` as given); ``time_s``
        includes planning and refinement; the pure planner's rows are unchanged

    Returns
    -------
    list of dict, one per step count (and one more per step count with repair or refine), with
    :data:`ROW_KEYS` (rates in percent) plus ``success_rate_ci``, ``valid_rate_ci``,
    ``collision_intensity_ci`` ([low, high]), ``tasks``, ``scenes``, ``candidates``
    """
    steps = [int(s) for s in steps]
    if not steps or min(steps) < 1:
        raise ValueError(f"steps must be a non-empty list of integers >= 1, got {steps}")
    T = len(tasks.starts)
    N = int(planner.n_waypoints)
    if planner_kwargs:
        planner = planner.with_settings(**planner_kwargs)
    stages = [""] + ["+repair"] * (int(repair_steps) > 0)
    stages += ["+refine"] * (int(refine_iterations) > 0)
    variants = [(s, stage) for stage in stages for s in steps]
    per = {v: [] for v in variants}
    times = {v: [] for v in variants}
    bar = tqdm(
        total=T * len(steps),
        desc=f"{planner.name} {tasks.split}",
        unit="plan",
        disable=not progress,
        leave=False,
    )
    _warm_up(planner, tasks, steps, seed=seed, candidates=candidates)
    for i in range(T):
        for s, stage, result, dt in _plan_task(
            planner, tasks, i, steps, task_noise(seed, i, candidates, N),
            repair_steps=int(repair_steps), refine_iterations=int(refine_iterations),
            margin=margin, on_plan=lambda: bar.update(1),
        ):
            per[(s, stage)].append(result)
            times[(s, stage)].append(dt)
    bar.close()
    return [
        _row(planner.name + stage, s, tasks, per[(s, stage)], times[(s, stage)], seed=seed,
             n_boot=n_boot, candidates=candidates)
        for s, stage in variants
    ]


def _plan_task(planner, tasks: EvalTasks, i: int, steps, eps, *, repair_steps: int,
               refine_iterations: int, margin: float, on_plan):
    """Plan task ``i`` at every step count (then repair and / or refine the candidates).

    Returns a list of ``(steps, stage, bfref.metrics result, seconds)`` with ``stage`` one of
    ``""``, ``"+repair"``, ``"+refine"``; ``on_plan()`` is called after each step count (the
    progress bar).
    """
    start = torch.as_tensor(tasks.starts[i : i + 1], dtype=torch.float64)
    goal = torch.as_tensor(tasks.goals[i : i + 1], dtype=torch.float64)
    out = []
    for s in steps:
        t0 = time.perf_counter()
        x = planner.plan(start, goal, [tasks.scenes[i]], eps, s)
        t_plan = time.perf_counter() - t0
        outs = [("", x, t_plan)]
        if repair_steps > 0:
            t1 = time.perf_counter()
            xr = repair(x, start, goal, [tasks.scenes[i]], steps=repair_steps, margin=margin)
            outs.append(("+repair", xr, t_plan + time.perf_counter() - t1))
        if refine_iterations > 0:
            t1 = time.perf_counter()
            xf = refine(
                x, [tasks.scenes[i]], iterations=refine_iterations, margin=margin
            ).trajectories
            outs.append(("+refine", xf, t_plan + time.perf_counter() - t1))
        for stage, xx, dt in outs:
            result = metrics.evaluate(
                xx[0].double().cpu().numpy(),
                tasks.scenes[i],
                margin=margin,
                start=tasks.starts[i],
                goal=tasks.goals[i],
            )
            out.append((s, stage, result, dt))
        on_plan()
    return out


def _warm_up(planner, tasks: EvalTasks, steps, *, seed: int, candidates: int) -> None:
    """One untimed plan per step count: the first call of a torch model pays one-off costs."""
    N = int(planner.n_waypoints)
    for s in steps:
        planner.plan(
            torch.as_tensor(tasks.starts[:1], dtype=torch.float64),
            torch.as_tensor(tasks.goals[:1], dtype=torch.float64),
            [tasks.scenes[0]],
            task_noise(seed, 0, candidates, N),
            s,
        )


def _row(name: str, s: int, tasks: EvalTasks, res, times, *, seed: int, n_boot: int,
         candidates: int) -> dict:
    """One table row: the metrics of ``res`` (one :func:`bfref.metrics.evaluate` result per
    task) summarised, with bootstrap intervals seeded by ``(seed, 7, s)``."""
    summ = metrics.summarize(res)
    rng = np.random.default_rng([int(seed), 7, s])

    def ci(vals, scale):
        return [scale * c for c in bootstrap_ci(vals, rng=rng, n_boot=n_boot)]

    return {
        "method": name,
        "steps": s,
        "split": tasks.split,
        "success_rate": 100.0 * summ.success_rate,
        "valid_rate": 100.0 * summ.valid_rate,
        "collision_intensity": summ.collision_intensity,
        "path_length": summ.path_length,
        "diversity": summ.diversity,
        "time_s": float(np.mean(times)),
        "success_rate_ci": ci([float(r.success) for r in res], 100.0),
        "valid_rate_ci": ci([r.valid_rate for r in res], 100.0),
        "collision_intensity_ci": ci([r.collision_intensity for r in res], 1.0),
        "tasks": len(tasks.starts),
        "scenes": int(len(np.unique(tasks.scene_index))),
        "candidates": int(candidates),
    }
