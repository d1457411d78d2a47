"""The learning-curve instrument: planning quality against training cost, at equal CPU time.

:class:`LearningCurveCallback` is a Lightning callback. At the start of training, every
``interval_s`` seconds of *training* time (wall or CPU, ``clock``) and at the end, it plans a
fixed set of tasks with fixed noise, scores them with :func:`bfref.metrics.evaluate` and appends
one CSV row per (split, Euler step count) with the valid rate, success rate and collision
intensity against:

- ``train_wall_s``: wall seconds since training started, without the instrument's own time;
- ``train_cpu_s``: CPU seconds of this process (``time.process_time``) since training started,
  without the instrument's own CPU time (validation, logging and checkpointing count as training);
- ``global_step`` (optimiser steps) and ``samples`` (expert trajectories seen, the sum of
  ``B x M`` over the training batches, times the number of DDP ranks);

Under DDP the instrument runs on rank 0 only and its CPU time is that of rank 0's process.
- ``instrument_wall_s``, ``instrument_cpu_s``: the instrument's own cumulative time (planning,
  scoring and writing), measured and reported separately.

Planning goes through the module's planner object (``pl_module.planner().plan``, the Planner
API of :mod:`bflightning.planners`), so every method and robot the planners support is measured
the same way as ``bf evaluate`` measures it.

**The arm** (a module whose task space is the joint one): the tasks are the DataModule's
validation tasks (``"train"``: its held-out region-A tasks; ``"unseen"``: tasks starting in B, C,
D), the first ``tasks`` of each; the score is :func:`bflightning.franka.metrics.evaluate` with the
space's checker, and the rows add the smoothness columns of :data:`SMOOTHNESS`.

2D tasks are :func:`bflightning.evaluation.make_tasks` of each split (``"train"``: tasks on the
training scenes, as ``bf evaluate --split train``; ``"unseen"``: unseen scenes), ``tasks`` per
split, seeded by ``seed``; task ``i``'s noise is :func:`bflightning.evaluation.task_noise`
``(seed, i, candidates, N)``. Tasks and noise are therefore pure functions of ``seed`` and the
dataset, the same at every point of the curve and in every run, and a point of the curve equals
``bf evaluate --split train,unseen --tasks T --seed S --candidates K --steps 2,5`` on the planner
of that moment (up to float rounding of batched planning).

The CSV is rewritten atomically (a temporary file, then ``os.replace``) after every point, so a
reader never sees a half-written file. It is resumable: the callback's state (times, samples,
rows written) is saved in Lightning checkpoints, and resuming with ``--ckpt_path`` keeps the rows
written up to that checkpoint and continues the clocks from there. A fresh (not resumed) run
starts a new CSV. :meth:`LearningCurveCallback.on_point` is called after each point with the
rows so far; the library draws nothing (``cli.learning_curve.PlottedLearningCurve`` redraws a PNG
there, :func:`cli.plotting.plot_learning_curve`).
"""

from __future__ import annotations

import csv
import logging
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from lightning.pytorch.callbacks import Callback
from lightning.pytorch.utilities import rank_zero_warn

from bflightning.evaluation import make_tasks, task_noise
from bflightning.franka.metrics import evaluate as evaluate_joint
from bflightning.scenes.planar.data import load_dataset
from bfref import metrics

__all__ = ["LearningCurveCallback", "COLUMNS", "read_curve", "module_planner", "STATE_NAME"]

log = logging.getLogger(__name__)

#: The CSV's columns, in order (valid and success rates are fractions in [0, 1]; collision
#: intensity is in percent, as :func:`bfref.metrics.evaluate` gives it).
COLUMNS = ("point", "event", "global_step", "samples", "train_wall_s", "train_cpu_s",
           "instrument_wall_s", "instrument_cpu_s", "split", "steps", "tasks", "candidates",
           "valid_rate", "success_rate", "collision_intensity", "second_difference",
           "length_ratio")
#: The arm's smoothness columns (empty in 2D rows): ``second_difference``, the mean
#: ``|x_{i+1} - 2 x_i + x_{i-1}|`` per waypoint and joint over the valid candidates (radians),
#: and ``length_ratio``, the median over tasks of the valid candidates' mean joint-space length
#: over the task's mean expert length.
SMOOTHNESS = ("second_difference", "length_ratio")
#: The name the callback's state is saved under in a checkpoint (``STATE_NAME{'out': ...}``), the
#: same for every subclass, so a run resumes its clocks whichever subclass records it
STATE_NAME = "LearningCurveCallback"


def module_planner(pl_module):
    """The planner of a training module at this moment: ``pl_module.planner()``, the
    :class:`bflightning.planners.Planner` of its planning (EMA) weights and settings."""
    if not callable(getattr(pl_module, "planner", None)):
        raise ValueError(f"{type(pl_module).__name__} has no planner() method: the learning curve "
                         "needs a module of bflightning.training")
    return pl_module.planner()


class _JointTasks(NamedTuple):
    """The arm's tasks of one split: world-frame starts and goals (T, d), the scenes (for the
    planner), the space's scene items (for its checker) and the mean expert length (T,)."""

    starts: np.ndarray
    goals: np.ndarray
    scenes: list
    items: list
    expert_length: np.ndarray


def _path_length(x) -> np.ndarray:
    """Joint-space polyline length ``(...,)`` of ``(..., N, d)`` trajectories."""
    return np.linalg.norm(np.diff(np.asarray(x, np.float64), axis=-2), axis=-1).sum(-1)


def _smoothness(plans, results, expert_length) -> dict:
    """The :data:`SMOOTHNESS` columns of one split's plans (``(K, N, d)`` each) and their
    per-candidate verdicts (NaN when no candidate is valid)."""
    valid = [x[r.valid] for x, r in zip(plans, results, strict=True)]
    second = [np.abs(np.diff(v, 2, axis=-2)).mean() for v in valid if len(v)]
    ratio = [_path_length(v).mean() / e for v, e in zip(valid, expert_length, strict=True)
             if len(v) and e > 0]
    return {"second_difference": float(np.mean(second)) if second else float("nan"),
            "length_ratio": float(np.median(ratio)) if ratio else float("nan")}


def _write_atomic(path: Path, rows: list[dict]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def read_curve(path) -> list[dict]:
    """The rows of a learning-curve CSV, numbers parsed (``split``, ``event`` stay strings; the
    :data:`SMOOTHNESS` columns are None where empty)."""
    rows = []
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            out = {}
            for k in COLUMNS:
                v = r.get(k, "")
                if k in ("split", "event"):
                    out[k] = v
                elif k in SMOOTHNESS and v == "":
                    out[k] = None  # a 2D row (or a CSV from before these columns)
                elif k in ("point", "global_step", "samples", "steps", "tasks", "candidates"):
                    out[k] = int(v)
                else:
                    out[k] = float(v) if v not in ("", "nan") else float("nan")
            rows.append(out)
    return rows


class LearningCurveCallback(Callback):
    """Plan fixed tasks with fixed noise at fixed intervals of training wall time; write a CSV.

    Parameters
    ----------
    out : str, the CSV file (its folder is created)
    data : str, optional; the dataset folder the tasks come from. Default: the dataset of the
        Trainer's DataModule (``trainer.datamodule.data``, e.g. :class:`PlannerDataModule`)
    interval_s : float > 0, seconds of training time between points (on ``clock``), default 300
    tasks : int >= 1, tasks per split, default 32
    candidates : int >= 1, K per task, default 40
    steps : sequence of int >= 1, Euler steps (DDIM steps for a diffusion module), default (2, 5)
    splits : sequence of "train" / "unseen" / "se2", default ("train", "unseen")
    seed : int, seeds tasks and noise, default 0
    at_start : bool, also a point before the first optimiser step, default True
    batch_tasks : int >= 1, tasks planned per batched call, default 8
    clock : "wall" (default) or "cpu": which training clock ``interval_s`` counts (``train_wall_s``
        or ``train_cpu_s``). On a shared machine the CPU clock puts the points of runs that run
        side by side at the same training cost.
    cpu_budget_s : float > 0, optional; stop training (``trainer.should_stop``) once
        ``train_cpu_s`` reaches it, after recording a last point: runs compared at equal CPU
        time end at the same cost, whatever their step rate. Default None (no budget).
    """

    def __init__(self, out: str, data: str | None = None,
                 interval_s: float = 300.0, tasks: int = 32, candidates: int = 40,
                 steps: Sequence[int] = (2, 5), splits: Sequence[str] = ("train", "unseen"),
                 seed: int = 0, at_start: bool = True, batch_tasks: int = 8,
                 clock: str = "wall", cpu_budget_s: float | None = None):
        super().__init__()
        if not interval_s > 0:
            raise ValueError(f"interval_s must be > 0, got {interval_s}")
        if clock not in ("wall", "cpu"):
            raise ValueError(f"clock must be 'wall' or 'cpu', got {clock!r}")
        if cpu_budget_s is not None and not float(cpu_budget_s) > 0:
            raise ValueError(f"cpu_budget_s must be > 0, got {cpu_budget_s}")
        self.clock = clock
        self.cpu_budget_s = None if cpu_budget_s is None else float(cpu_budget_s)
        if min(int(tasks), int(candidates), int(batch_tasks)) < 1:
            raise ValueError("tasks, candidates and batch_tasks must be >= 1")
        steps = tuple(int(s) for s in steps)
        if not steps or min(steps) < 1:
            raise ValueError(f"steps must be a non-empty list of integers >= 1, got {list(steps)}")
        self.out = Path(out)
        self.data, self.interval_s = data, float(interval_s)
        self.n_tasks, self.candidates, self.steps = int(tasks), int(candidates), steps
        self.splits, self.seed = tuple(splits), int(seed)
        self.at_start, self.batch_tasks = bool(at_start), int(batch_tasks)
        self._tasks = None
        self.rows: list[dict] = []
        # clocks: totals up to the last (re)start, plus this session's counters
        self._base = {"wall": 0.0, "cpu": 0.0, "iwall": 0.0, "icpu": 0.0}
        self._t0 = self._c0 = None
        self._iwall = self._icpu = 0.0  # instrument time in this session
        self.samples = 0
        self._last_grid = 0.0
        self._restored_rows: int | None = None

    @property
    def state_key(self) -> str:
        return f"{STATE_NAME}{ {'out': str(self.out)}!r}"

    def on_point(self, rows: list[dict]) -> None:
        """Called on rank 0 after every point, once the CSV holds ``rows`` (all rows so far,
        as :func:`read_curve` reads them back); does nothing here (a subclass may draw)."""

    # -- clocks ------------------------------------------------------------------------------
    def train_time(self) -> tuple[float, float]:
        """(training wall s, training CPU s) so far, without the instrument's time."""
        if self._t0 is None:
            return self._base["wall"], self._base["cpu"]
        wall = self._base["wall"] + (time.perf_counter() - self._t0) - self._iwall
        cpu = self._base["cpu"] + (time.process_time() - self._c0) - self._icpu
        return wall, cpu

    def instrument_time(self) -> tuple[float, float]:
        """(instrument wall s, instrument CPU s) so far."""
        return self._base["iwall"] + self._iwall, self._base["icpu"] + self._icpu

    def state_dict(self) -> dict:
        wall, cpu = self.train_time()
        iwall, icpu = self.instrument_time()
        return {"train_wall_s": wall, "train_cpu_s": cpu, "instrument_wall_s": iwall,
                "instrument_cpu_s": icpu, "samples": int(self.samples),
                "last_grid_s": float(self._last_grid), "rows": len(self.rows)}

    def load_state_dict(self, state_dict: dict) -> None:
        self._base = {"wall": float(state_dict["train_wall_s"]),
                      "cpu": float(state_dict["train_cpu_s"]),
                      "iwall": float(state_dict["instrument_wall_s"]),
                      "icpu": float(state_dict["instrument_cpu_s"])}
        self.samples = int(state_dict["samples"])
        self._last_grid = float(state_dict["last_grid_s"])
        self._restored_rows = int(state_dict["rows"])

    def on_load_checkpoint(self, trainer, pl_module, checkpoint: dict) -> None:
        """A run folder moved or copied elsewhere has a new ``out`` and so a new
        :attr:`state_key`: take the checkpoint's one learning-curve state then, with a warning,
        instead of silently restarting the clocks (Lightning restores only matching keys)."""
        states = checkpoint.get("callbacks") or {}
        if self.state_key in states:
            return
        mine = [k for k in states if isinstance(k, str) and k.startswith(STATE_NAME)]
        if len(mine) == 1:
            rank_zero_warn(f"learning curve: the checkpoint's curve state is {mine[0]}, not "
                           f"{self.state_key}; continuing its clocks and rows in {self.out}")
            self.load_state_dict(states[mine[0]])
        elif mine:
            rank_zero_warn(f"learning curve: the checkpoint has {len(mine)} curve states and none "
                           f"for {self.out}; the clocks start again")

    # -- tasks -------------------------------------------------------------------------------
    def _resolve_tasks(self, trainer):
        if self._tasks is not None:
            return self._tasks
        if self.data is not None:
            data = load_dataset(self.data)
        else:
            data = getattr(getattr(trainer, "datamodule", None), "data", None)
            if data is None:
                raise ValueError("LearningCurveCallback needs data=... or a DataModule with .data")
        space = getattr(getattr(trainer, "lightning_module", None), "space", None)
        if getattr(space, "arm", None) is not None:
            self._tasks = self._joint_tasks(trainer, data)
            return self._tasks
        self._tasks = {s: make_tasks(data, s, tasks=self.n_tasks, seed=self.seed)
                       for s in self.splits}
        return self._tasks

    def _joint_tasks(self, trainer, data):
        """The arm's tasks per split: the DataModule's validation tasks (module docstring)."""
        dm = trainer.datamodule
        pools = {"train": dm.val_train_idx, "unseen": dm.val_unseen_idx}
        bad = [s for s in self.splits if s not in pools]
        if bad:
            raise ValueError(f"the arm's learning curve has splits 'train' and 'unseen', got {bad}")
        space = trainer.lightning_module.space
        out = {}
        for split in self.splits:
            idx = np.asarray(pools[split], dtype=np.int64)[: self.n_tasks]
            out[split] = _JointTasks(
                starts=np.asarray(data.starts[idx], np.float64),
                goals=np.asarray(data.goals[idx], np.float64),
                scenes=[data.scenes[int(s)] for s in data.scene_index[idx]],
                items=[space.scene_item(data, int(i)) for i in idx],
                expert_length=np.array([_path_length(data.trajectories[int(i)]).mean()
                                        for i in idx]))
        return out

    # -- hooks -------------------------------------------------------------------------------
    def on_train_start(self, trainer, pl_module):
        if not trainer.is_global_zero:
            return
        self.out.parent.mkdir(parents=True, exist_ok=True)
        if self._restored_rows is not None and self.out.exists():
            self.rows = read_curve(self.out)[: self._restored_rows]
            _write_atomic(self.out, self.rows)
        else:
            self.rows = []
        self._resolve_tasks(trainer)
        self._t0, self._c0 = time.perf_counter(), time.process_time()
        self._iwall = self._icpu = 0.0
        if self.at_start and not self.rows:
            self._record(trainer, pl_module, "start")

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        # A point is measured here, before the next step: the state after ``global_step``
        # complete steps (Lightning runs the module's own on_train_batch_end, e.g. its EMA
        # update, after the callbacks' one).
        if not trainer.is_global_zero or (self.rows and
                                          self.rows[-1]["global_step"] == trainer.global_step):
            return
        wall, cpu = self.train_time()
        if self._clock_now(wall, cpu) >= self._last_grid + self.interval_s:
            self._record(trainer, pl_module, "interval")

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        x1 = batch.get("x1_world") if isinstance(batch, dict) else None
        if x1 is not None:  # every DDP rank draws its own batch of this size
            self.samples += int(x1.shape[0] * x1.shape[1]) * int(trainer.world_size)
        if self.cpu_budget_s is None:
            return
        spent = trainer.is_global_zero and self._budget_spent()  # rank 0's clock decides
        if trainer.world_size > 1:
            spent = trainer.strategy.reduce_boolean_decision(spent, all=False)
        if spent:  # Lightning stops after this step; on_train_end measures it
            trainer.should_stop = True

    def _budget_spent(self) -> bool:
        return self.cpu_budget_s is not None and self.train_time()[1] >= self.cpu_budget_s

    def on_train_end(self, trainer, pl_module):
        if not trainer.is_global_zero:
            return
        if self.rows and self.rows[-1]["global_step"] == trainer.global_step:
            return  # this step has its point already
        self._record(trainer, pl_module, "budget" if self._budget_spent() else "end")

    def _clock_now(self, wall: float, cpu: float) -> float:
        return cpu if self.clock == "cpu" else wall

    # -- one point ---------------------------------------------------------------------------
    def evaluate(self, pl_module) -> list[dict]:
        """Plan and score every split and step count with the module's current planner.

        Returns
        -------
        list of dict with ``split``, ``steps``, ``tasks``, ``candidates``, ``valid_rate``,
        ``success_rate`` (fractions), ``collision_intensity`` (percent)
        """
        nets = [m for m in pl_module.modules() if m is not pl_module]
        modes = [m.training for m in nets]  # restored afterwards: planning runs in eval mode
        planner = module_planner(pl_module)
        planner.net.eval()
        out = []
        try:
            for split, tasks in self._tasks.items():
                T, N = len(tasks.starts), int(planner.n_waypoints)
                eps = torch.cat([task_noise(self.seed, i, self.candidates, N, planner.d)
                                 for i in range(T)])
                for s in self.steps:
                    res, plans = [], []
                    for a in range(0, T, self.batch_tasks):
                        b = min(a + self.batch_tasks, T)
                        with torch.no_grad():
                            x = planner.plan(torch.as_tensor(tasks.starts[a:b]),
                                             torch.as_tensor(tasks.goals[a:b]),
                                             list(tasks.scenes[a:b]), eps[a:b], s)
                        x = x.double().cpu().numpy()
                        for i in range(a, b):
                            res.append(self._score(pl_module, tasks, i, x[i - a]))
                            plans.append(x[i - a])
                    summ = metrics.summarize(res)
                    row = {"split": split, "steps": s, "tasks": T,
                           "candidates": self.candidates, "valid_rate": summ.valid_rate,
                           "success_rate": summ.success_rate,
                           "collision_intensity": summ.collision_intensity}
                    if isinstance(tasks, _JointTasks):
                        row.update(_smoothness(plans, res, tasks.expert_length))
                    out.append(row)
        finally:
            for m, mode in zip(nets, modes, strict=True):
                m.training = mode
        return out

    @staticmethod
    def _score(pl_module, tasks, i, x):
        if isinstance(tasks, _JointTasks):
            return evaluate_joint(x, pl_module.space._checker(tasks.items[i]),
                                  start=tasks.starts[i], goal=tasks.goals[i])
        return metrics.evaluate(x, tasks.scenes[i], start=tasks.starts[i], goal=tasks.goals[i])

    def _record(self, trainer, pl_module, event: str) -> None:
        w0, c0 = time.perf_counter(), time.process_time()
        wall, cpu = self.train_time()
        point = (self.rows[-1]["point"] + 1) if self.rows else 0
        results = self.evaluate(pl_module)
        now = self._clock_now(wall, cpu)
        while self._last_grid + self.interval_s <= now:  # points stay on the interval grid
            self._last_grid += self.interval_s
        iwall, icpu = self.instrument_time()
        for r in results:
            self.rows.append({"point": point, "event": event,
                              "global_step": int(trainer.global_step), "samples": self.samples,
                              "train_wall_s": wall, "train_cpu_s": cpu,
                              "instrument_wall_s": iwall, "instrument_cpu_s": icpu, **r})
        _write_atomic(self.out, self.rows)
        self.on_point(self.rows)
        self._iwall += time.perf_counter() - w0
        self._icpu += time.process_time() - c0
        log.info("learning curve point %d at step %d: %s", point, trainer.global_step,
                 ", ".join(f"{r['split']}@{r['steps']} VR {r['valid_rate']:.3f}" for r in results))

