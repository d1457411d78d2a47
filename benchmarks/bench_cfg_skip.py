"""Latency of the null-branch skip of classifier-free guidance at omega == 1, in one process.

    OMP_NUM_THREADS=1 python benchmarks/bench_cfg_skip.py            # table; --json for the dict

At omega == 1 the guided field ``v_null + 1 (v_M - v_null)`` of Eq. (6) is ``v_M``, and
:func:`bflightning.twins.cfg.guided_batch` runs only the conditional branch: one network forward
of K candidates per Euler step. The comparison path is the doubled batch (both branches, 2K),
forced by patching ``bflightning.twins.cfg.needs_null_branch`` to the rule before the skip
(``omega is not None``), which is what main computed at omega == 1 before; its plans are the same
up to rounding.

The shipped planner (fixtures/checkpoints/pointmass2d-small.pt, float32) plans each of the first
``--tasks`` training tasks of the tiny fixture (``make_tasks`` / ``task_noise``, K candidates,
``--steps`` Euler steps), one task per call; the two paths alternate task by task in
``--rounds`` rounds after one untimed warm-up each, so both see the same machine load. Reported:
the median wall time per plan of each path, in ms, and their ratio (skip / doubled).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

from bflightning.evaluation import make_tasks, task_noise
from bflightning.planners import load
from bflightning.scenes.planar.data import load_dataset
from bflightning.twins import cfg

ROOT = Path(__file__).resolve().parents[1]


def _doubled(omega) -> bool:
    """The rule before the skip: both branches whenever omega is given."""
    return omega is not None


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=str(ROOT / "fixtures/checkpoints/pointmass2d-small.pt"))
    ap.add_argument("--data", default=str(ROOT / "fixtures/data/pointmass2d-tiny"))
    ap.add_argument("--tasks", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--candidates", type=int, default=40)
    ap.add_argument("--steps", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    planner = load(a.checkpoint)
    if planner.settings.omega != 1.0:
        raise SystemExit(f"bench_cfg_skip: error: {a.checkpoint} plans at omega "
                         f"{planner.settings.omega}, not 1: nothing to skip")
    ev = make_tasks(load_dataset(a.data), "train", tasks=a.tasks)
    T, N, K = len(ev.starts), planner.n_waypoints, int(a.candidates)
    starts = [torch.as_tensor(ev.starts[i : i + 1], dtype=torch.float64) for i in range(T)]
    goals = [torch.as_tensor(ev.goals[i : i + 1], dtype=torch.float64) for i in range(T)]
    noise = [task_noise(0, i, K, N) for i in range(T)]
    skip_rule = cfg.needs_null_branch

    def plan(i, rule):
        cfg.needs_null_branch = rule
        try:
            t0 = time.perf_counter()
            with torch.no_grad():
                planner.plan(starts[i], goals[i], [ev.scenes[i]], noise[i], a.steps)
            return time.perf_counter() - t0
        finally:
            cfg.needs_null_branch = skip_rule

    paths = {"skip": skip_rule, "doubled": _doubled}
    for rule in paths.values():  # warm-up, untimed
        plan(0, rule)
    times = {name: [] for name in paths}
    for _ in range(int(a.rounds)):
        for i in range(T):
            for name, rule in paths.items():
                times[name].append(plan(i, rule))
    med = {name: 1e3 * statistics.median(ts) for name, ts in times.items()}
    out = {"steps": a.steps, "candidates": K, "tasks": T, "rounds": a.rounds,
           "threads": a.threads, "median_ms": med, "calls": len(times["skip"]),
           "ratio_skip_to_doubled": med["skip"] / med["doubled"]}
    if a.json:
        print(json.dumps(out))
    else:
        print(f"BridgeFlow, {a.steps} steps, K={K}, {a.threads} thread(s), {T} tasks x "
              f"{a.rounds} rounds, medians per plan:")
        for name in paths:
            print(f"  {name:8s} {med[name]:8.2f} ms")
        print(f"  ratio skip / doubled: {out['ratio_skip_to_doubled']:.3f}")
    return out


if __name__ == "__main__":
    main()
