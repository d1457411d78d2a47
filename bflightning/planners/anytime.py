"""Any-time planning: stop at the first valid candidate, for any planner and robot.

:func:`plan_first_valid` samples a few candidates of one task (``k0``), checks them one by one in
the noise's order and returns at the first valid one; when none is valid it refines them one by
one and checks each again; only when none of the round is valid does it sample more, the total
doubling (``k0, 2 k0, 4 k0, ...``) up to ``k_max``. Candidate ``i`` always comes from noise row
``eps[i]``, so a round samples rows ``[done, total)`` in one forward.

The robot enters only through two callables (the planner layer knows no checker):

- ``check(x (k, N, d) float64 array, world frame) -> (k,) bool array``: the validity of the
  project's checker (2D: :func:`bfref.metrics.evaluate`; the arm:
  :func:`bflightning.franka.metrics.evaluate`); :mod:`bflightning.evaluation.first_valid` makes
  both;
- ``refine(x (k, N, d) float64 array) -> (k, N, d) float64 array`` or None (no refinement).

Worst case (no valid candidate, :func:`worst_case`): ``k_max`` sampled in
``len(round_sizes(k0, k_max))`` forwards (``ceil(log2(k_max / k0)) + 1``),
``k_max`` refined, ``2 k_max`` checked; the record (:class:`FirstValid`) says how many of each
this call took, and its time split into sampling, refinement and checking.

``early_exit=False`` is today's ``bf plan``: all ``k_max`` sampled in one forward, checked, all
refined in one call, checked again; the record then holds every candidate (``candidates``,
``valid``, ``sampled_candidates``, ``sampled_valid``, in noise order).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["FirstValid", "plan_first_valid", "round_sizes", "worst_case", "DEFAULT_K0"]

#: the first round's candidates
DEFAULT_K0 = 4


def round_sizes(k0: int, k_max: int, growth: int = 2) -> list[int]:
    """Candidates sampled in each round: the total ``k0, growth k0, ...`` capped at ``k_max``.

    >>> round_sizes(4, 40)
    [4, 4, 8, 16, 8]
    """
    k0, k_max, growth = int(k0), int(k_max), int(growth)
    if k0 < 1 or k_max < 1 or growth < 2:
        raise ValueError(f"need k0 >= 1, k_max >= 1 and growth >= 2, got {k0}, {k_max}, {growth}")
    sizes, total = [], 0
    target = min(k0, k_max)
    while total < k_max:
        sizes.append(target - total)
        total = target
        target = min(total * growth, k_max)
    return sizes


@dataclass(frozen=True)
class FirstValid:
    """The record of one any-time plan.

    Fields
    ------
    trajectory : (N, d) float64 array, world frame, the first valid candidate (None: none valid)
    index : int, its noise row (None when none is valid)
    stage : "sampled" (valid as sampled), "refined" (valid after refinement) or None
    sampled, refined, checked, forwards : int, what this call did (the worst case is
        ``k_max``, ``k_max``, ``2 k_max`` and ``len(round_sizes(k0, k_max))``)
    k0, k_max : int, the settings; early_exit : bool
    time_s : float, wall time of the whole call; plan_s, refine_s, check_s : its parts
    candidates, valid, sampled_candidates, sampled_valid : with ``early_exit=False`` every
        candidate ``(K, N, d)`` / ``(K,)`` in noise order, after and before refinement (None
        otherwise)
    """

    trajectory: np.ndarray | None
    index: int | None
    stage: str | None
    sampled: int
    refined: int
    checked: int
    forwards: int
    k0: int
    k_max: int
    early_exit: bool
    time_s: float
    plan_s: float
    refine_s: float
    check_s: float
    candidates: np.ndarray | None = None
    valid: np.ndarray | None = None
    sampled_candidates: np.ndarray | None = None
    sampled_valid: np.ndarray | None = None

    @property
    def found(self) -> bool:
        return self.trajectory is not None

    def summary(self) -> dict:
        """The plain-typed counts and times (for plan.json and bench rows)."""
        return {"found": self.found, "index": self.index, "stage": self.stage,
                "sampled": self.sampled, "refined": self.refined, "checked": self.checked,
                "forwards": self.forwards, "k0": self.k0, "k_max": self.k_max,
                "early_exit": self.early_exit, "time_s": self.time_s, "plan_s": self.plan_s,
                "refine_s": self.refine_s, "check_s": self.check_s}


def plan_first_valid(planner, start, goal, scene, eps, check: Callable,
                     refine: Callable | None = None, *, steps: int | None = None,
                     k0: int = DEFAULT_K0, k_max: int | None = None, growth: int = 2,
                     early_exit: bool = True, maps=None) -> FirstValid:
    """Plan one task until its first valid candidate (module docstring).

    Parameters
    ----------
    planner : Planner (any robot)
    start, goal : (d,) float arrays, world frame
    scene : the task's scene (Scene2D, TabletopScene or World)
    eps : (K, N, d) float array or tensor, standard normal noise; row i makes candidate i
    check : callable ``(k, N, d) -> (k,) bool``; refine : callable ``(k, N, d) -> (k, N, d)``
        or None
    steps : int, Euler / DDIM steps (None: the planner's)
    k0 : int >= 1, the first round's candidates (default 4); k_max : int, at most this many
        (default and at most K); growth : int >= 2, the total's factor per round
    early_exit : bool, False: every candidate, as ``bf plan`` (the module docstring)
    maps : (1, C, H, W) tensor, optional: the task's map in the network's frame, made once

    Returns
    -------
    FirstValid
    """
    t_start = time.perf_counter()
    eps = torch.as_tensor(eps).double()
    if eps.ndim != 3:
        raise ValueError(f"eps must have shape (K, N, d), got {tuple(eps.shape)}")
    K = eps.shape[0] if k_max is None else int(k_max)
    if not 1 <= K <= eps.shape[0]:
        raise ValueError(f"k_max must be in [1, {eps.shape[0]}] (the noise rows), got {K}")
    s = torch.as_tensor(np.asarray(start, np.float64)[None])
    g = torch.as_tensor(np.asarray(goal, np.float64)[None])
    t = {"plan": 0.0, "refine": 0.0, "check": 0.0}

    def timed(key, fn, *args):
        t0 = time.perf_counter()
        out = fn(*args)
        t[key] += time.perf_counter() - t0
        return out

    def sample(lo, hi):
        x = planner.plan(s, g, [scene], eps[None, lo:hi], steps, maps=maps)
        return np.asarray(x[0].cpu().numpy(), np.float64)

    def record(traj, index, stage, **counts):
        return FirstValid(traj, index, stage, k0=int(k0), k_max=K, early_exit=early_exit,
                          time_s=time.perf_counter() - t_start, plan_s=t["plan"],
                          refine_s=t["refine"], check_s=t["check"], **counts)

    if maps is None:  # the map once for every round
        maps = planner.task(s, g, [scene]).maps
    if not early_exit:
        x_sampled = timed("plan", sample, 0, K)
        v_sampled = np.asarray(timed("check", check, x_sampled), bool)
        x, v = x_sampled, v_sampled
        if refine is not None:
            x = timed("refine", refine, x_sampled)
            v = np.asarray(timed("check", check, x), bool)
        first = int(np.flatnonzero(v)[0]) if v.any() else None
        stage = None if first is None else ("sampled" if v_sampled[first] else "refined")
        return record(None if first is None else x[first], first, stage, sampled=K,
                      refined=K if refine is not None else 0,
                      checked=2 * K if refine is not None else K, forwards=1,
                      candidates=x, valid=v, sampled_candidates=x_sampled,
                      sampled_valid=v_sampled)
    done = refined = checked = forwards = 0
    for size in round_sizes(k0, K, growth):
        x = timed("plan", sample, done, done + size)
        forwards += 1
        for j in range(size):
            checked += 1
            if timed("check", check, x[j : j + 1])[0]:
                return record(x[j], done + j, "sampled", sampled=done + size, refined=refined,
                              checked=checked, forwards=forwards)
        if refine is not None:
            for j in range(size):
                r = timed("refine", refine, x[j : j + 1])
                refined += 1
                checked += 1
                if timed("check", check, r)[0]:
                    return record(r[0], done + j, "refined", sampled=done + size,
                                  refined=refined, checked=checked, forwards=forwards)
        done += size
    return record(None, None, None, sampled=done, refined=refined, checked=checked,
                  forwards=forwards)


def worst_case(k0: int, k_max: int, growth: int = 2, refine: bool = True) -> dict:
    """The bound of :func:`plan_first_valid`: ``{"sampled", "refined", "checked", "forwards"}``
    when no candidate is valid."""
    return {"sampled": int(k_max), "refined": int(k_max) if refine else 0,
            "checked": (2 if refine else 1) * int(k_max),
            "forwards": len(round_sizes(k0, k_max, growth))}
