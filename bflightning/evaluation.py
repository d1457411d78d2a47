"""Evaluation of trained planners on the PointMass2D benchmark (the paper's Tables I and II).

Three task splits, all drawn from a :class:`bflightning.scenes.planar.data.Dataset2D`:

- ``"train"``: tasks on the training scenes (the training distribution);
- ``"unseen"``: tasks on the unseen scenes (new obstacle layouts and new start-goal pairs);
- ``"se2"``: tasks on the training scenes with the whole scene and task moved by a random rigid
  motion (angle uniform in [-pi, pi), translation uniform in a square of half-side
  ``max_translation``), seeded; a task may be drawn several times under different motions.

Every planner generates ``K`` candidates per task from the same seeded noise (the noise of task
``i`` depends only on ``(seed, i)``, so every method and step count sees the same draws). One task
is planned per call, so ``time_s`` is the mean latency of one task's candidate set (canonical
map included, after one untimed warm-up call per step count), as in the paper. Metrics are those
of :func:`bfref.metrics.evaluate` (exact analytic collision check, margin 0.01, endpoints within
1e-3); each rate carries a percentile bootstrap interval over tasks (``n_boot`` resamples, seeded).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch

from bflightning import canon
from bflightning.planners import FlowPlanner
from bflightning.planners.diffusion import guide
from bflightning.refine import refine
from bflightning.tasks import collision_cost
from bfref import metrics
from bfref.scene import Scene2D

__all__ = [
    "SPLITS",
    "EvalTasks",
    "make_tasks",
    "transform_scene",
    "task_noise",
    "bootstrap_ci",
    "evaluate_planner",
    "repair",
    "rank_candidates",
    "markdown_table",
    "ROW_KEYS",
    "draw_flow_steps",
]

SPLITS = ("train", "unseen", "se2")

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


class EvalTasks(NamedTuple):
    """A set of evaluation tasks.

    Fields
    ------
    scenes : list of T Scene2D, world frame (one per task; moved scenes for ``"se2"``)
    starts, goals : (T, 2) float64 arrays, world frame
    scene_index : (T,) int array, the dataset scene each task comes from
    split : str, one of :data:`SPLITS`
    """

    scenes: list
    starts: np.ndarray
    goals: np.ndarray
    scene_index: np.ndarray
    split: str


def transform_scene(scene: Scene2D, T) -> Scene2D:
    """The scene moved by the rigid motion ``T`` (a :class:`bfref.se2.SE2`), world frame.

    Circle and box centres and the workspace centre are mapped by ``T``; box and workspace
    angles gain ``T.theta``.
    """
    circles = np.array(scene.circles, dtype=np.float64)
    boxes = np.array(scene.boxes, dtype=np.float64)
    ws = np.array(scene.workspace, dtype=np.float64)
    if len(circles):
        circles[:, :2] = T.apply(circles[:, :2])
    if len(boxes):
        boxes[:, :2] = T.apply(boxes[:, :2])
        boxes[:, 4] = boxes[:, 4] + T.theta
    ws[:2] = T.apply(ws[:2])
    ws[4] = ws[4] + T.theta
    return Scene2D(circles, boxes, ws)


def make_tasks(
    data, split: str, *, tasks: int | None = None, seed: int = 0, max_translation: float = 1.0
) -> EvalTasks:
    """Evaluation tasks of one split.

    Parameters
    ----------
    data : Dataset2D
    split : "train", "unseen" or "se2"
    tasks : int or None; at most this many tasks (default: every task of the split). A smaller
        number takes a seeded random subset. ``"se2"`` takes exactly the tasks (and order) of
        ``"train"`` with the same ``tasks`` and ``seed``, each moved by its own random motion, so
        with the same noise (:func:`task_noise` is keyed by position) an equivariant planner gives
        the same metrics on both splits up to rounding; more tasks than the training scenes hold
        repeat them under fresh motions.
    seed : int, seeds the subset (``np.random.default_rng([seed, 5])``) and the motions
        (``np.random.default_rng([seed, 6])``)
    max_translation : float >= 0, half-side of the translation square of ``"se2"`` (default 1.0)

    Returns
    -------
    EvalTasks
    """
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    if tasks is not None and int(tasks) < 1:
        raise ValueError(f"tasks must be >= 1, got {tasks}")
    scene_split = np.asarray(data.scene_split)[np.asarray(data.scene_index)]
    pool = np.flatnonzero(scene_split == ("unseen" if split == "unseen" else "train"))
    if pool.size == 0:
        raise ValueError(
            f"the dataset has no tasks on {'unseen' if split == 'unseen' else 'training'} scenes"
        )
    n = pool.size if tasks is None else int(tasks)
    rng = np.random.default_rng([int(seed), 5])
    idx = pool if n >= pool.size else np.sort(rng.permutation(pool)[:n])
    if split == "se2":
        from bfref.testing import random_se2

        idx = np.resize(idx, n)  # repeats the training tasks when more are asked for
        motions = np.random.default_rng([int(seed), 6])
        scenes, starts, goals = [], [], []
        for i in idx:
            T = random_se2(motions, max_translation=float(max_translation))
            scenes.append(transform_scene(data.scenes[int(data.scene_index[i])], T))
            starts.append(T.apply(data.starts[i]))
            goals.append(T.apply(data.goals[i]))
        return EvalTasks(
            scenes, np.array(starts), np.array(goals), np.asarray(data.scene_index)[idx], split
        )
    scenes = [data.scenes[int(data.scene_index[i])] for i in idx]
    return EvalTasks(
        scenes,
        np.asarray(data.starts[idx], dtype=np.float64),
        np.asarray(data.goals[idx], dtype=np.float64),
        np.asarray(data.scene_index)[idx],
        split,
    )


def task_noise(seed: int, task: int, K: int, N: int):
    """The standard normal noise of task ``task``: ``(1, K, N, 2)`` float64 tensor, canonical frame.

    A pure function of ``(seed, task)``: every method and step count plans a task from the same
    draw.
    """
    g = torch.Generator().manual_seed(int(seed) * 1_000_003 + int(task))
    return torch.randn(1, int(K), int(N), 2, generator=g, dtype=torch.float64)


# -- statistics ----------------------------------------------------------------------------------
def bootstrap_ci(values, *, rng: np.random.Generator, n_boot: int = 1000, level: float = 0.95):
    """Percentile bootstrap interval of the mean of ``values`` (NaNs dropped).

    Parameters
    ----------
    values : (T,) float array, one value per task
    rng : np.random.Generator
    n_boot : int >= 1, resamples; level : float in (0, 1)

    Returns
    -------
    (low, high) : floats (NaN, NaN when no value is finite)

    Examples
    --------
    >>> bootstrap_ci([1.0, 1.0, 1.0], rng=np.random.default_rng(0))
    (1.0, 1.0)
    """
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level}")
    if v.size == 0:
        return (float("nan"), float("nan"))
    means = v[rng.integers(0, v.size, size=(int(n_boot), v.size))].mean(axis=1)
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(means, [a, 1.0 - a])
    return (float(lo), float(hi))


def rank_candidates(trajectories, valid):
    """Order of candidates as a user receives them: valid first, then by path length.

    Parameters
    ----------
    trajectories : (K, N, 2) float array, world frame
    valid : (K,) bool array

    Returns
    -------
    order : (K,) int array; ``trajectories[order[0]]`` is the shortest valid candidate (or the
        shortest one when none is valid)

    Examples
    --------
    >>> x = np.zeros((3, 2, 2)); x[:, 1, 0] = [3.0, 1.0, 2.0]
    >>> rank_candidates(x, np.array([True, False, True])).tolist()
    [2, 0, 1]
    """
    lengths = metrics.path_length(np.asarray(trajectories, dtype=np.float64))
    return np.lexsort((lengths, ~np.asarray(valid, dtype=bool)))


# -- evaluation ----------------------------------------------------------------------------------
def evaluate_planner(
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
    """Plan every task at every step count and aggregate the metrics into table rows.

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
        the same candidates after :func:`bflightning.refine.refine` with at most this many
        iterations (its other settings at their defaults, ``margin`` as given); ``time_s``
        includes planning and refinement; the pure planner's rows are unchanged

    Returns
    -------
    list of dict, one per step count (and one more per step count with repair or refine), with
    :data:`ROW_KEYS` (rates in percent) plus ``success_rate_ci``, ``valid_rate_ci``,
    ``collision_intensity_ci`` ([low, high]), ``tasks``, ``scenes``, ``candidates``
    """
    from tqdm import tqdm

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
    for s in steps:  # warm-up, untimed: the first call of a torch model pays one-off costs
        planner.plan(
            torch.as_tensor(tasks.starts[:1], dtype=torch.float64),
            torch.as_tensor(tasks.goals[:1], dtype=torch.float64),
            [tasks.scenes[0]],
            task_noise(seed, 0, candidates, N),
            s,
        )
    for i in range(T):
        start = torch.as_tensor(tasks.starts[i : i + 1], dtype=torch.float64)
        goal = torch.as_tensor(tasks.goals[i : i + 1], dtype=torch.float64)
        eps = task_noise(seed, i, candidates, N)
        for s in steps:
            t0 = time.perf_counter()
            x = planner.plan(start, goal, [tasks.scenes[i]], eps, s)
            t_plan = time.perf_counter() - t0
            outs = [("", x, t_plan)]
            if int(repair_steps) > 0:
                t1 = time.perf_counter()
                xr = repair(
                    x, start, goal, [tasks.scenes[i]], steps=int(repair_steps), margin=margin
                )
                outs.append(("+repair", xr, t_plan + time.perf_counter() - t1))
            if int(refine_iterations) > 0:
                t1 = time.perf_counter()
                xf = refine(
                    x, [tasks.scenes[i]], iterations=int(refine_iterations), margin=margin
                ).trajectories
                outs.append(("+refine", xf, t_plan + time.perf_counter() - t1))
            for stage, xx, dt in outs:
                times[(s, stage)].append(dt)
                per[(s, stage)].append(
                    metrics.evaluate(
                        xx[0].double().cpu().numpy(),
                        tasks.scenes[i],
                        margin=margin,
                        start=tasks.starts[i],
                        goal=tasks.goals[i],
                    )
                )
            bar.update(1)
    bar.close()
    rows = []
    for s, stage in variants:
        res = per[(s, stage)]
        summ = metrics.summarize(res)
        rng = np.random.default_rng([int(seed), 7, s])

        def ci(vals, scale, rng=rng):
            return [scale * c for c in bootstrap_ci(vals, rng=rng, n_boot=n_boot)]

        rows.append(
            {
                "method": planner.name + stage,
                "steps": s,
                "split": tasks.split,
                "success_rate": 100.0 * summ.success_rate,
                "valid_rate": 100.0 * summ.valid_rate,
                "collision_intensity": summ.collision_intensity,
                "path_length": summ.path_length,
                "diversity": summ.diversity,
                "time_s": float(np.mean(times[(s, stage)])),
                "success_rate_ci": ci([float(r.success) for r in res], 100.0),
                "valid_rate_ci": ci([r.valid_rate for r in res], 100.0),
                "collision_intensity_ci": ci([r.collision_intensity for r in res], 1.0),
                "tasks": T,
                "scenes": int(len(np.unique(tasks.scene_index))),
                "candidates": int(candidates),
            }
        )
    return rows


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
    :func:`bflightning.tasks.collision_cost`), each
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


def _fmt(v, nd):
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.{nd}f}"


def markdown_table(rows) -> str:
    """The rows as a markdown table in the paper's layout (method x steps; SR, VR, intensity,
    length, diversity, time), each rate followed by its 95% bootstrap interval."""
    head = (
        "| Method | Steps | Split | SR (%) [95% CI] | VR (%) [95% CI] | Intensity (%) [95% CI] | "
        "Avg length | Diversity | Time (s) | Tasks |"
    )
    lines = [head, "|" + "---|" * 10]
    for r in rows:

        def rate(k, nd=1, r=r):
            lo, hi = r.get(f"{k}_ci", (float("nan"), float("nan")))
            return f"{_fmt(r[k], nd)} [{_fmt(lo, nd)}, {_fmt(hi, nd)}]"

        lines.append(
            f"| {r['method']} | {r['steps']} | {r['split']} | {rate('success_rate', 0)} | "
            f"{rate('valid_rate', 2)} | {rate('collision_intensity', 2)} | "
            f"{_fmt(r['path_length'], 4)} | {_fmt(r['diversity'], 4)} | {_fmt(r['time_s'], 4)} | "
            f"{r.get('tasks', '')} |"
        )
    return "\n".join(lines)


# -- Fig. 3 --------------------------------------------------------------------------------------
def draw_flow_steps(
    planner: FlowPlanner,
    scene: Scene2D,
    start,
    goal,
    path,
    *,
    steps: int = 5,
    candidates: int = 40,
    seed: int = 0,
    margin: float = metrics.DEFAULT_MARGIN,
):
    """The paper's Fig. 3 for one task: the flow's state after each Euler step, in the world frame
    (top row) and in the task's canonical frame (bottom row); valid final candidates in colour,
    invalid ones in grey.

    Parameters
    ----------
    planner : FlowPlanner of a canonicalized 2D bridge-prior checkpoint
    scene : Scene2D; start, goal : (2,) float arrays, world frame
    path : PNG file to write
    steps, candidates, seed : Euler steps, K, seed of the noise

    Returns
    -------
    pathlib.Path
    """
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bflightning.scene import canonical_signed_distance

    if (not isinstance(planner, FlowPlanner) or planner.settings.prior != "bridge"
            or not getattr(planner.space, "canonicalize", False) or planner.space.kind != "planar"):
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
    sdf_c = canonical_signed_distance(scene, st[0], gl[0], size=size, resolution=256).numpy()
    d = float(np.hypot(*(np.asarray(goal) - np.asarray(start))))
    ext_c = [d / 2 - size / 2, d / 2 + size / 2, -size / 2, size / 2]
    cx, cy, hw, hh, _ = scene.workspace
    r = float(np.hypot(hw, hh)) * 1.02
    xs, ys = np.linspace(cx - r, cx + r, 256), np.linspace(cy - r, cy + r, 256)
    X, Y = np.meshgrid(xs, ys)
    sdf_w = scene.signed_distance(np.stack([X, Y], -1))
    ext_w = [cx - r, cx + r, cy - r, cy + r]
    S = int(steps)
    fig, axes = plt.subplots(2, S + 1, figsize=(2.2 * (S + 1), 4.6), dpi=110, squeeze=False)
    for row, (states, sdf, ext, ends) in enumerate(
        ((world, sdf_w, ext_w, (start, goal)), (canon_path, sdf_c, ext_c, ((0.0, 0.0), (d, 0.0))))
    ):
        for k in range(S + 1):
            ax = axes[row, k]
            ax.imshow(
                sdf < margin,
                origin="lower",
                extent=ext,
                cmap="Greys",
                vmin=0,
                vmax=1.6,
                interpolation="nearest",
            )
            for x, ok in zip(states[k], valid, strict=True):
                ax.plot(
                    x[:, 0],
                    x[:, 1],
                    color="#e8a500" if ok else "0.45",
                    lw=0.7 if ok else 0.4,
                    alpha=0.9 if ok else 0.5,
                    zorder=3 if ok else 2,
                )
            ax.plot(*ends[0], "o", color="tab:green", ms=4, zorder=4)
            ax.plot(*ends[1], "*", color="tab:red", ms=6, zorder=4)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_aspect("equal")
            ax.set_xlim(ext[0], ext[1])
            ax.set_ylim(ext[2], ext[3])
            if row == 0:
                ax.set_title(f"t = {k / S:.2f}", fontsize=8)
        axes[row, 0].set_ylabel("world frame" if row == 0 else "canonical frame", fontsize=8)
    fig.suptitle(
        f"{planner.name}: {S} Euler steps, {int(valid.sum())}/{len(valid)} valid (orange)",
        fontsize=9,
    )
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
