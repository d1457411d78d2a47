"""Evaluation of saved Panda planners on dataset tasks, in joint space (docs/results.md, sec. 5).

:func:`evaluate_planner` plans and scores tasks one by one (joint-space metrics,
:func:`bflightning.franka.metrics.evaluate`); :func:`evaluate_table` runs it for several planners
on one protocol and summarises the rows.

Every planner is scored by :func:`evaluate_planner` on the same tasks in the same order with
the same noise (one ``torch.Generator`` seeded with ``seed``, K candidates per task), so methods
differ only in their weights and sampler:

- ``in-dist``: the training-split tasks (start in A) that the DataModule held out of training
  (:func:`bflightning.scenes.split.validation_split` with the config's ``val_train_tasks``
  and ``seed``); the dataset has no A-start evaluation tasks;
- ``unseen``: every evaluation task (start in B, C or D: the zero-shot transfer);
- ``seen`` (optional, ``seen=True``): the A-start tasks the planners were trained on.

Per row: valid rate and success rate (means over tasks) with 95% percentile bootstrap intervals
over tasks (:func:`bflightning.evaluation.bootstrap_ci`, seeded) and the median planning time
per task (K candidates, one batched call).

Command line: ``bf evaluate --data <franka dataset> --checkpoint name=path ... --steps 2,10
--split train,unseen,seen`` (``train`` is ``in-dist``); the library returns the rows and never
prints.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch

from bflightning.evaluation.stats import bootstrap_ci
from bflightning.franka.collision import FrankaCollisionChecker
from bflightning.franka.metrics import evaluate
from bflightning.franka.refine import refine_joint
from bflightning.planners import load
from bflightning.scenes.franka.data import load_dataset
from bflightning.scenes.split import validation_split

__all__ = ["evaluate_planner", "task_sets", "summarize_rows", "evaluate_table", "markdown"]


def evaluate_planner(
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
    refine_iterations : int >= 0, default 0; when > 0 each row also holds ``refine_valid_rate``,
        ``refine_success``, ``refine_collision_intensity`` and ``refine_time_s`` (planning +
        refinement) of the same candidates after
        :func:`bflightning.franka.refine.refine_joint` with at most this many iterations,
        scored by the same FCL check

    Returns
    -------
    list of dict (``pair``, ``split``, ``task_id``, ``index``, ``valid_rate``, ``success``,
    ``collision_intensity``, ``time_s``: wall time of planning the K candidates), one per task.
    """
    planner = checkpoint if hasattr(checkpoint, "plan") else load(checkpoint)
    if planner.space.kind != "joint":
        raise ValueError(f"{checkpoint} is a {planner.space.kind} planner, not a Panda planner")
    d = load_dataset(data)
    pair = np.char.add(d.start_region.astype(str), d.goal_region.astype(str))
    if task_indices is not None:
        idx = np.asarray(task_indices, dtype=int).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= len(pair)):
            raise ValueError(f"task_indices must lie in [0, {len(pair)}), got {idx.tolist()}")
    else:
        want = sorted(set(pair.tolist())) if pairs is None else list(pairs)
        idx = np.concatenate(
            [np.flatnonzero(pair == p)[: int(tasks_per_pair)] for p in want]
        ).astype(int)
    maps = planner.space.maps([d.scenes[int(s)] for s in d.scene_index[idx]], d.starts[idx])
    checkers = {}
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
            None,
            eps,
            steps,
            maps=maps[j : j + 1],
        )[0].numpy()
        elapsed = time.perf_counter() - t0
        s = int(d.scene_index[i])
        if s not in checkers:
            checkers[s] = FrankaCollisionChecker(d.scenes[s], margin=float(margin))
        m = evaluate(x, checkers[s], start=d.starts[i], goal=d.goals[i])
        row = {
            "pair": str(pair[i]),
            "split": str(d.split[i]),
            "task_id": int(d.task_id[i]),
            "index": int(i),
            "valid_rate": m.valid_rate,
            "success": float(m.success),
            "collision_intensity": m.collision_intensity,
            "time_s": float(elapsed),
        }
        if int(refine_iterations) > 0:
            t1 = time.perf_counter()
            xr = refine_joint(torch.from_numpy(x)[None], [d.scenes[s]],
                              iterations=int(refine_iterations)).trajectories[0].numpy()
            mr = evaluate(xr, checkers[s], start=d.starts[i], goal=d.goals[i])
            row.update(refine_valid_rate=mr.valid_rate, refine_success=float(mr.success),
                       refine_collision_intensity=mr.collision_intensity,
                       refine_time_s=float(elapsed + time.perf_counter() - t1))
        rows.append(row)
    return rows


def task_sets(data, *, val_train_tasks: int = 6, seed: int = 0, seen: bool = False) -> dict:
    """``{"in-dist": held-out A-start task indices, "unseen": B/C/D-start task indices}``, plus
    ``"seen"`` (the A-start training tasks) when ``seen``."""
    d = load_dataset(data)
    train, held, _ = validation_split(d.split, val_train_tasks, 0, seed, unseen="eval")
    sets = {"in-dist": held.tolist(), "unseen": np.flatnonzero(d.split == "eval").tolist()}
    if seen:
        sets["seen"] = train.tolist()
    return sets


def summarize_rows(rows, *, n_boot: int = 1000, seed: int = 0) -> dict:
    """Means, 95% bootstrap intervals over tasks and the median time of per-task rows."""
    out = {"tasks": len(rows)}
    for k in ("valid_rate", "success"):
        v = np.array([r[k] for r in rows], dtype=np.float64)
        out[k] = float(np.mean(v))
        out[f"{k}_ci"] = list(bootstrap_ci(v, rng=np.random.default_rng(seed), n_boot=n_boot))
    out["time_ms_median"] = 1e3 * float(np.median([r["time_s"] for r in rows]))
    return out


def evaluate_table(
    planners, data, *, candidates: int = 16, seed: int = 0, n_boot: int = 1000, sets=None, out=None,
    refine_iterations: int = 0,
) -> list[dict]:
    """Score every ``(name, checkpoint, steps)`` of ``planners`` on every task set.

    Parameters
    ----------
    planners : list of (str, path or Planner, list of int) tuples; an empty name takes the
        planner's own (:attr:`bflightning.planners.Planner.name`)
    data : dataset path; candidates : int, K; seed : int, noise and bootstrap seed
    sets : dict of name -> task indices (default :func:`task_sets`)
    out : directory or None; per-task rows are written to ``<out>/<name>-s<steps>.json``
    refine_iterations : int >= 0; when > 0, a ``"<name>+refine"`` row follows each row: the same
        candidates after joint-space refinement (:func:`bflightning.franka.refine.refine_joint`)

    Returns
    -------
    list of dict, one per planner x steps x set (:func:`summarize_rows` plus ``method``,
    ``steps``, ``set``)
    """
    sets = task_sets(data, seed=seed) if sets is None else sets
    table = []
    for name, ck, steps_list in planners:
        planner = ck if hasattr(ck, "plan") else load(ck)
        name = name or planner.name
        for steps in steps_list:
            per_set = {}
            for set_name, idx in sets.items():
                rows = evaluate_planner(
                    planner, data, candidates=candidates, seed=seed, steps=steps, task_indices=idx,
                    refine_iterations=refine_iterations,
                )
                per_set[set_name] = rows
                summary = summarize_rows(rows, n_boot=n_boot, seed=seed)
                table.append({"method": name, "steps": int(steps), "set": set_name, **summary})
                if int(refine_iterations) > 0:
                    refined = [{k: r[f"refine_{k}"] for k in ("valid_rate", "success", "time_s")}
                               for r in rows]
                    table.append({"method": f"{name}+refine", "steps": int(steps),
                                  "set": set_name,
                                  **summarize_rows(refined, n_boot=n_boot, seed=seed)})
            if out is not None:
                Path(out).mkdir(parents=True, exist_ok=True)
                Path(out, f"{name}-s{steps}.json").write_text(json.dumps(per_set))
    return table


def markdown(table) -> str:
    """Valid rate / success with intervals, in-distribution and unseen side by side."""
    key = {}
    for r in table:
        key.setdefault((r["method"], r["steps"]), {})[r["set"]] = r
    names = ["in-dist", "unseen"] + (["seen"] if any(r["set"] == "seen" for r in table) else [])
    head = " | ".join(f"{n} valid | {n} success" for n in names)
    lines = [
        f"| method | steps | {head} | time/task (ms) |",
        "|---|---|" + "---|---|" * len(names) + "---|",
    ]

    def cell(r, k):
        lo, hi = r[f"{k}_ci"]
        return f"{r[k]:.3f} [{lo:.2f}, {hi:.2f}]"

    for (m, s), by in key.items():
        rs = [by.get(n) for n in names]
        cells = [cell(r, k) if r else "-" for r in rs for k in ("valid_rate", "success")]
        t = next(r for r in rs[::-1] if r)["time_ms_median"]
        lines.append(f"| {m} | {s} | " + " | ".join(cells) + f" | {t:.0f} |")
    return "\n".join(lines)
