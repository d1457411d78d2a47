"""Evaluation of saved Panda planners on dataset tasks, in joint space (docs/results.md, sec. 5).

:func:`joint_task_rows` plans and scores tasks one by one, what
:func:`bflightning.evaluation.evaluate_planner` returns for a Panda planner (joint-space metrics,
:func:`bflightning.franka.metrics.evaluate` and :func:`~bflightning.franka.metrics.smoothness`);
:func:`evaluate_experts` scores the dataset's expert trajectories the same way;
:func:`evaluate_table` runs them for several planners on one protocol and summarises the rows.

Every planner is scored by :func:`joint_task_rows` on the same tasks in the same order with
the same noise (one ``torch.Generator`` seeded with ``seed``, K candidates per task), so methods
differ only in their weights and sampler. The task sets (:func:`task_sets`):

- ``in-dist``: region-A tasks no training run saw. A dataset that stores split ``"heldout"``
  (``heldout_tasks_per_pair`` of the generator) defines them: exactly those tasks. An older
  dataset has none; then they are the tasks the training run held out, recorded in its planner
  file (``info["validation"]["val_train_task_ids"]``, written by
  :class:`bflightning.training.ExportPlanner`, used only when its ``config_sha256`` is this
  dataset's), or, for planner files without that record, the
  draw of :func:`bflightning.scenes.split.validation_split` with the training configs'
  ``val_train_tasks = 6`` and split seed 0 (the DataModule's ``seed``). Never the evaluation
  seed: :func:`split_source` says which rule gave the set;
- ``unseen``: every evaluation task (start in B, C or D: the zero-shot transfer);
- ``seen`` (optional, ``seen=True``): the A-start tasks the planners were trained on.

Per row: valid rate and success rate (means over tasks) with 95% percentile bootstrap intervals
over tasks (:func:`bflightning.evaluation.bootstrap_ci`, seeded), the collision intensity, the
joint-space path length and diversity (bfref's definitions), the smoothness of the valid
candidates (length relative to the task's mean expert length, end-effector path length, mean
second and third difference per waypoint; :data:`SMOOTHNESS_KEYS`), all means over the tasks
where they are defined, and the median planning time per task (K candidates, one batched call).
The experts' row (``method = "expert"``, ``steps = 0``) carries the same metrics, so a table
shows both.

Command line: ``bf evaluate --data <franka dataset> --checkpoint name=path ... --steps 2,10
--split train,unseen,seen`` (``train`` is ``in-dist``); the library returns the rows and never
prints (progress: a tqdm bar on stderr).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from bflightning.evaluation.stats import bootstrap_ci
from bflightning.franka.collision import FrankaCollisionChecker
from bflightning.franka.metrics import DEFAULT_MAX_STEP, evaluate, smoothness
from bflightning.franka.pybullet_check import PybulletChecker, confusion
from bflightning.franka.refine import refine_joint
from bflightning.planners import load
from bflightning.robots import get_robot, load_robot
from bflightning.scenes.franka.data import load_dataset
from bflightning.scenes.split import validation_split
from bfref.metrics import path_length

__all__ = ["SMOOTHNESS_KEYS", "METRIC_KEYS", "joint_task_rows", "evaluate_experts", "task_sets",
           "split_source", "summarize_rows", "evaluate_table", "markdown", "pybullet_agreement"]

#: smoothness keys of a row: length / the task's mean expert length (median over the valid
#: candidates), end-effector path length (m), mean |second| and |third difference| (rad)
SMOOTHNESS_KEYS = ("length_ratio", "ee_path_length", "second_difference", "jerk")
#: per-task metric keys besides ``valid_rate`` and ``success`` (NaN where undefined)
METRIC_KEYS = ("collision_intensity", "path_length", "diversity") + SMOOTHNESS_KEYS
#: the training configs' ``data.val_train_tasks`` and ``data.seed`` (configs/franka-small.yaml): the
#: held-out draw of planner files that do not record theirs
DEFAULT_VAL_TRAIN_TASKS, DEFAULT_SPLIT_SEED = 6, 0



def _scenes_for(planner, d, i):
    """``[scene]`` of task ``i`` for a planner whose network reads the scene at every waypoint
    (the arm's ``waypoint_features``), else None: the others plan from the precomputed maps, as
    they were measured."""
    if getattr(planner.net, "waypoint_features", 0):
        return [d.scenes[int(d.scene_index[i])]]
    return None

def _metrics(x, checker, robot, start, goal, expert_length) -> dict:
    """The per-task metrics of candidates ``x`` (K, N, d) (valid rate, success, METRIC_KEYS)."""
    m = evaluate(x, checker, start=start, goal=goal)
    sm = smoothness(x[m.valid], robot, expert_length=expert_length)
    return {"valid_rate": m.valid_rate, "success": float(m.success),
            "collision_intensity": m.collision_intensity, "path_length": m.path_length,
            "diversity": m.diversity, **{k: float(getattr(sm, k)) for k in SMOOTHNESS_KEYS}}


def _indices(d, pair, tasks_per_pair, pairs, task_indices):
    if task_indices is not None:
        idx = np.asarray(task_indices, dtype=int).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= len(pair)):
            raise ValueError(f"task_indices must lie in [0, {len(pair)}), got {idx.tolist()}")
        return idx
    want = sorted(set(pair.tolist())) if pairs is None else list(pairs)
    return np.concatenate(
        [np.flatnonzero(pair == p)[: int(tasks_per_pair)] for p in want]
    ).astype(int)


def joint_task_rows(
    checkpoint,
    data,
    *,
    tasks_per_pair: int = 2,
    candidates: int = 16,
    seed: int = 0,
    margin: float = 0.0,
    pairs=None,
    steps: int | None = None,
    task_indices=None,
    refine_iterations: int = 0,
    on_task=None,
) -> list[dict]:
    """Plan and score dataset tasks with a saved planner, per task (joint-space metrics).

    Parameters
    ----------
    checkpoint : path of any Panda planner file :func:`bflightning.planners.load` reads, or a
        loaded :class:`~bflightning.planners.Planner`
    data : path of a Franka dataset (:func:`bflightning.scenes.franka.data.load_dataset`)
    tasks_per_pair : int, the first tasks of each region pair (in dataset order)
    candidates : int, K; seed : int, seeds the noise (``torch.Generator``)
    margin : float, clearance of the collision checker (metres), default 0
    pairs : list of str like "AB", default every pair of the dataset
    steps : int or None, Euler (flow) or DDIM (diffusion) steps; None: the planner's stored steps
    task_indices : sequence of int or None, dataset task indices to plan (in this order) instead
        of ``tasks_per_pair`` / ``pairs``
    refine_iterations : int >= 0, default 0; when > 0 each row also holds ``refine_<key>`` for
        ``valid_rate``, ``success`` and every :data:`METRIC_KEYS` key, and ``refine_time_s``
        (planning + refinement), of the same candidates after
        :func:`bflightning.franka.refine.refine_joint` with at most this many iterations,
        scored by the same FCL check
    on_task : callable or None, called with no argument after each task (a progress bar)

    Returns
    -------
    list of dict (``pair``, ``split``, ``task_id``, ``index``, ``valid_rate``, ``success``, the
    :data:`METRIC_KEYS`, ``time_s``: wall time of planning the K candidates), one per task.
    """
    planner = checkpoint if hasattr(checkpoint, "plan") else load(checkpoint)
    if planner.space.arm is None:
        raise ValueError(f"{checkpoint} is a {planner.space.kind} planner, not an arm planner")
    d = load_dataset(data)
    pair = np.char.add(d.start_region.astype(str), d.goal_region.astype(str))
    idx = _indices(d, pair, tasks_per_pair, pairs, task_indices)
    maps = planner.space.maps([d.scenes[int(s)] for s in d.scene_index[idx]], d.starts[idx])
    checkers = {}
    robot = planner.space.arm
    if robot.name != d.robot:
        raise ValueError(f"{checkpoint} plans the {robot.title}, but {data} holds tasks of the "
                         f"{get_robot(d.robot).title}")
    g = torch.Generator().manual_seed(int(seed))
    rows = []
    for j, i in enumerate(idx):
        eps = torch.randn(
            1, int(candidates), planner.n_waypoints, planner.d, generator=g, dtype=torch.float64
        )
        t0 = time.perf_counter()
        x = planner.plan(
            torch.from_numpy(d.starts[i][None]),
            torch.from_numpy(d.goals[i][None]),
            _scenes_for(planner, d, i),
            eps,
            steps,
            maps=maps[j : j + 1],
        )[0].numpy()
        elapsed = time.perf_counter() - t0
        s = int(d.scene_index[i])
        if s not in checkers:
            checkers[s] = FrankaCollisionChecker(d.scenes[s], margin=float(margin), robot=robot)
        expert_length = float(path_length(np.asarray(d.trajectories[i], np.float64)).mean())
        row = {
            "pair": str(pair[i]),
            "split": str(d.split[i]),
            "task_id": int(d.task_id[i]),
            "index": int(i),
            **_metrics(x, checkers[s], robot, d.starts[i], d.goals[i], expert_length),
            "time_s": float(elapsed),
        }
        if int(refine_iterations) > 0:
            t1 = time.perf_counter()
            xr = refine_joint(torch.from_numpy(x)[None], [d.scenes[s]], robot=robot,
                              iterations=int(refine_iterations)).trajectories[0].numpy()
            t_ref = time.perf_counter() - t1
            mr = _metrics(xr, checkers[s], robot, d.starts[i], d.goals[i], expert_length)
            row.update({f"refine_{k}": v for k, v in mr.items()})
            row["refine_time_s"] = float(elapsed + t_ref)
        rows.append(row)
        if on_task is not None:
            on_task()
    return rows


def evaluate_experts(data, *, task_indices, margin: float = 0.0, on_task=None) -> list[dict]:
    """The dataset's expert trajectories scored as :func:`joint_task_rows` scores plans (the
    same keys; ``time_s`` is NaN).

    Parameters
    ----------
    data : path of a Franka dataset
    task_indices : sequence of int, dataset task indices
    margin : float, clearance of the collision checker (metres), default 0
    on_task : callable or None, called after each task
    """
    d = load_dataset(data)
    pair = np.char.add(d.start_region.astype(str), d.goal_region.astype(str))
    idx = _indices(d, pair, 0, None, task_indices)
    robot, checkers, rows = load_robot(d.robot), {}, []
    for i in idx:
        s = int(d.scene_index[i])
        if s not in checkers:
            checkers[s] = FrankaCollisionChecker(d.scenes[s], margin=float(margin), robot=robot)
        x = np.asarray(d.trajectories[i], dtype=np.float64)
        rows.append({"pair": str(pair[i]), "split": str(d.split[i]), "task_id": int(d.task_id[i]),
                     "index": int(i),
                     **_metrics(x, checkers[s], robot, d.starts[i], d.goals[i],
                                float(path_length(x).mean())),
                     "time_s": float("nan")})
        if on_task is not None:
            on_task()
    return rows


def _recorded_split(planners, d) -> tuple[list | None, str]:
    """The held-out task ids recorded in the first planner file that has them for dataset ``d``
    (its ``config_sha256``: a record of another dataset is not used)."""
    sha = str((d.manifest or {}).get("config_sha256", ""))
    for p in planners or ():
        rec = (getattr(p, "info", None) or {}).get("validation") or {}
        if rec.get("val_train_task_ids") is not None and rec.get("config_sha256") == sha:
            return [int(t) for t in rec["val_train_task_ids"]], (
                f"planner {p.name!r}'s recorded held-out tasks (split seed {rec.get('seed')}, "
                f"val_train_tasks {rec.get('val_train_tasks')})")
    return None, ""


def split_source(data, *, planners=None, val_train_tasks: int = DEFAULT_VAL_TRAIN_TASKS,
                 seed: int = DEFAULT_SPLIT_SEED) -> str:
    """Which rule gives :func:`task_sets`' ``in-dist`` set (see the module), in words."""
    d = load_dataset(data)
    if np.any(np.asarray(d.split).astype(str) == "heldout"):
        return "the dataset's heldout tasks"
    ids, why = _recorded_split(planners, d)
    if ids is not None:
        return why
    return (f"validation_split(val_train_tasks={int(val_train_tasks)}, split seed {int(seed)}): "
            "the dataset stores no heldout tasks and no planner file records its split")


def task_sets(data, *, val_train_tasks: int = DEFAULT_VAL_TRAIN_TASKS,
              seed: int = DEFAULT_SPLIT_SEED, seen: bool = False, planners=None,
              tasks: int | None = None, subset_seed: int = 0) -> dict:
    """``{"in-dist": held-out A-start task indices, "unseen": B/C/D-start task indices}``, plus
    ``"seen"`` (the A-start training tasks) when ``seen``.

    Parameters
    ----------
    data : path of a Franka dataset
    val_train_tasks, seed : the training run's ``val_train_tasks`` and split seed (the
        DataModule's ``seed``, not the evaluation's), used only when neither the dataset
        (split ``"heldout"``) nor a planner file of ``planners`` fixes the held-out tasks
    seen : bool, add the training tasks
    planners : sequence of Planner or None; the first whose ``info["validation"]`` records
        ``val_train_task_ids`` of this dataset (same ``config_sha256``) fixes ``in-dist`` on a
        dataset without ``"heldout"`` tasks
    tasks : int >= 1 or None, at most this many tasks per set: a random subset seeded by
        ``np.random.default_rng([subset_seed, 5])``, as the 2D ``bf evaluate --tasks``
    subset_seed : int, seeds that subset (``bf evaluate --seed``)

    Returns
    -------
    dict of set name -> sorted list of dataset task indices
    """
    d = load_dataset(data)
    split = np.asarray(d.split).astype(str)
    heldout = np.flatnonzero(split == "heldout")
    ids, _ = _recorded_split(planners, d)
    if heldout.size:
        held, train = heldout, np.flatnonzero(split == "train")
    elif ids is not None:
        known = {int(t): i for i, t in enumerate(np.asarray(d.task_id))}
        missing = [t for t in ids if t not in known]
        if missing:
            raise ValueError(f"{data}: the planner file's held-out task ids {missing[:5]} are not "
                             "in this dataset (was it trained on another dataset?)")
        held = np.sort([known[t] for t in ids])
        train = np.setdiff1d(np.flatnonzero(split == "train"), held)
    else:
        train, held, _ = validation_split(split, val_train_tasks, 0, seed, unseen="eval")
    sets = {"in-dist": held, "unseen": np.flatnonzero(split == "eval")}
    if seen:
        sets["seen"] = train
    if tasks is not None:
        if int(tasks) < 1:
            raise ValueError(f"tasks must be >= 1, got {tasks}")
        rng = np.random.default_rng([int(subset_seed), 5])
        sets = {k: (v if len(v) <= int(tasks) else np.sort(rng.permutation(v)[: int(tasks)]))
                for k, v in sets.items()}
    return {k: [int(i) for i in v] for k, v in sets.items()}


def _mean(vals) -> float:
    v = np.asarray(vals, dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def summarize_rows(rows, *, n_boot: int = 1000, seed: int = 0) -> dict:
    """Means (over the tasks where defined), 95% bootstrap intervals over tasks of the valid
    rate, success and collision intensity, and the median time of per-task rows."""
    out = {"tasks": len(rows)}
    for k in ("valid_rate", "success", "collision_intensity"):
        v = np.array([r[k] for r in rows], dtype=np.float64)
        out[k] = float(np.mean(v))
        out[f"{k}_ci"] = list(bootstrap_ci(v, rng=np.random.default_rng(seed), n_boot=n_boot))
    for k in METRIC_KEYS[1:]:
        out[k] = _mean([r.get(k, float("nan")) for r in rows])
    t = np.array([r["time_s"] for r in rows], dtype=np.float64)
    out["time_ms_median"] = 1e3 * float(np.median(t)) if np.isfinite(t).all() else float("nan")
    return out


def evaluate_table(
    planners, data, *, candidates: int = 16, seed: int = 0, n_boot: int = 1000, sets=None, out=None,
    refine_iterations: int = 0, experts: bool = False, progress: bool = False,
) -> list[dict]:
    """Score every ``(name, checkpoint, steps)`` of ``planners`` on every task set.

    Parameters
    ----------
    planners : list of (str, path or Planner, list of int) tuples; an empty name takes the
        planner's own (:attr:`bflightning.planners.Planner.name`)
    data : dataset path; candidates : int, K; seed : int, noise and bootstrap seed
    sets : dict of name -> task indices (default :func:`task_sets` of the planners)
    out : directory or None; per-task rows are written to ``<out>/<name>-s<steps>.json``
    refine_iterations : int >= 0; when > 0, a ``"<name>+refine"`` row follows each row: the same
        candidates after joint-space refinement (:func:`bflightning.franka.refine.refine_joint`)
    experts : bool, default False; first an ``"expert"`` row (``steps`` 0) per set: the
        dataset's experts scored the same way (:func:`evaluate_experts`)
    progress : bool, default False, a tqdm bar on stderr (one tick per task planned)

    Returns
    -------
    list of dict, one per planner x steps x set (:func:`summarize_rows` plus ``method``,
    ``steps``, ``set``)
    """
    loaded = [(name, ck if hasattr(ck, "plan") else load(ck), st) for name, ck, st in planners]
    sets = task_sets(data, planners=[p for _, p, _ in loaded]) if sets is None else sets
    n_tasks = sum(len(v) for v in sets.values())
    total = n_tasks * (int(bool(experts)) + sum(len(st) for _, _, st in loaded))
    bar = tqdm(total=total, desc="franka evaluate", unit="task", disable=not progress,
               leave=False)
    table = []
    if experts:
        for set_name, idx in sets.items():
            rows = evaluate_experts(data, task_indices=idx, on_task=lambda: bar.update(1))
            table.append({"method": "expert", "steps": 0, "set": set_name,
                          **summarize_rows(rows, n_boot=n_boot, seed=seed)})
    for name, planner, steps_list in loaded:
        name = name or planner.name
        for steps in steps_list:
            per_set = {}
            for set_name, idx in sets.items():
                bar.set_postfix_str(f"{name} s{steps} {set_name}")
                rows = joint_task_rows(
                    planner, data, candidates=candidates, seed=seed, steps=steps, task_indices=idx,
                    refine_iterations=refine_iterations, on_task=lambda: bar.update(1),
                )
                per_set[set_name] = rows
                summary = summarize_rows(rows, n_boot=n_boot, seed=seed)
                table.append({"method": name, "steps": int(steps), "set": set_name, **summary})
                if int(refine_iterations) > 0:
                    keys = ("valid_rate", "success", "time_s") + METRIC_KEYS
                    refined = [{k: r[f"refine_{k}"] for k in keys} for r in rows]
                    table.append({"method": f"{name}+refine", "steps": int(steps),
                                  "set": set_name,
                                  **summarize_rows(refined, n_boot=n_boot, seed=seed)})
            if out is not None:
                Path(out).mkdir(parents=True, exist_ok=True)
                Path(out, f"{name}-s{steps}.json").write_text(json.dumps(per_set))
    bar.close()
    return table


def markdown(table) -> str:
    """One line per method x steps x set: valid rate and success with intervals, collision
    intensity, length, smoothness, diversity and time."""
    lines = [
        "| method | steps | set | valid [95% CI] | success [95% CI] | intensity (%) | "
        "length (rad) | length / expert | EE length (m) | 2nd diff (rad) | jerk (rad) | "
        "diversity | time/task (ms) | tasks |",
        "|" + "---|" * 14,
    ]

    def f(v, nd):
        return "n/a" if v is None or not np.isfinite(v) else f"{v:.{nd}f}"

    def cell(r, k):
        lo, hi = r[f"{k}_ci"]
        return f"{r[k]:.3f} [{lo:.2f}, {hi:.2f}]"

    for r in table:
        lines.append(
            f"| {r['method']} | {r['steps']} | {r['set']} | {cell(r, 'valid_rate')} | "
            f"{cell(r, 'success')} | {f(r['collision_intensity'], 2)} | "
            f"{f(r['path_length'], 2)} | {f(r['length_ratio'], 2)} | "
            f"{f(r['ee_path_length'], 2)} | {f(r['second_difference'], 4)} | "
            f"{f(r['jerk'], 4)} | {f(r['diversity'], 2)} | {f(r['time_ms_median'], 0)} | "
            f"{r['tasks']} |")
    return "\n".join(lines)


def pybullet_agreement(planner, data, *, task_indices, candidates: int = 16, seed: int = 0,
                       steps: int | None = None, experts: bool = True,
                       max_step: float = DEFAULT_MAX_STEP, points_per_segment: int = 10,
                       pybullet_max_step: float = 0.01, on_task=None) -> dict:
    """The project's validity verdict (FCL, :func:`bflightning.franka.metrics.evaluate` at margin
    0, check spacing ``max_step``) against pybullet's own
    (:class:`bflightning.franka.pybullet_check.PybulletChecker`), candidate by candidate.

    Parameters
    ----------
    planner : path or Planner (Panda); None: only the experts
    data : Franka dataset path; task_indices : sequence of int, the tasks
    candidates, seed, steps : the plans, as :func:`joint_task_rows` (same noise)
    experts : bool, also compare on the tasks' expert trajectories
    max_step : float, the project's check spacing (radians)
    points_per_segment, pybullet_max_step : pybullet's interpolation (see PybulletChecker)
    on_task : callable or None, called after each task

    Returns
    -------
    dict: ``"plans"`` and (with ``experts``) ``"experts"``, each ``{"confusion": Confusion as a
    dict, "disagreements": [{"index", "candidate", "project_valid", "pybullet_valid",
    "pybullet_min_distance"}, ...]}``, and ``"configurations"`` (pybullet's checked count)
    """
    d = load_dataset(data)
    idx = [int(i) for i in task_indices]
    planner = None if planner is None else (planner if hasattr(planner, "plan") else load(planner))
    if planner is not None and planner.space.arm is None:
        raise ValueError(f"{planner.name} is a {planner.space.kind} planner, not an arm planner")
    maps = (planner.space.maps([d.scenes[int(d.scene_index[i])] for i in idx], d.starts[idx])
            if planner is not None and idx else None)
    g = torch.Generator().manual_seed(int(seed))
    kinds = (["plans"] if planner is not None else []) + (["experts"] if experts else [])
    verdicts = {k: ([], [], []) for k in kinds}  # project, pybullet, (index, candidate, dmin)
    fcl, pyb, n_conf = {}, {}, 0
    try:
        for j, i in enumerate(idx):
            s = int(d.scene_index[i])
            if s not in fcl:
                fcl[s] = FrankaCollisionChecker(d.scenes[s], margin=0.0,
                                                robot=load_robot(d.robot))
                pyb[s] = PybulletChecker(d.scenes[s], points_per_segment=points_per_segment,
                                         max_step=pybullet_max_step, robot=d.robot)
            todo = {}
            if planner is not None:
                eps = torch.randn(1, int(candidates), planner.n_waypoints, planner.d,
                                  generator=g, dtype=torch.float64)
                todo["plans"] = planner.plan(torch.from_numpy(d.starts[i][None]),
                                             torch.from_numpy(d.goals[i][None]),
                                             _scenes_for(planner, d, i), eps,
                                             steps, maps=maps[j : j + 1])[0].numpy()
            if experts:
                todo["experts"] = np.asarray(d.trajectories[i], dtype=np.float64)
            for kind, x in todo.items():
                ours = evaluate(x, fcl[s], max_step=max_step).valid
                theirs = pyb[s].verdicts(x)
                n_conf += theirs.configurations
                verdicts[kind][0].append(ours)
                verdicts[kind][1].append(theirs.valid)
                verdicts[kind][2].extend(
                    {"index": i, "candidate": int(k), "project_valid": bool(ours[k]),
                     "pybullet_valid": bool(theirs.valid[k]),
                     "pybullet_min_distance": float(theirs.min_distance[k])}
                    for k in np.flatnonzero(ours != theirs.valid))
            if on_task is not None:
                on_task()
    finally:
        for c in pyb.values():
            c.close()
    out = {"configurations": int(n_conf)}
    for kind, (ours, theirs, dis) in verdicts.items():
        c = confusion(np.concatenate(ours) if ours else np.zeros(0, bool),
                      np.concatenate(theirs) if theirs else np.zeros(0, bool))
        out[kind] = {"confusion": c._asdict(), "disagreements": dis}
    return out
