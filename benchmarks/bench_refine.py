"""Refinement of the shipped planner's candidates: cost and valid/success rates before and after.

    OMP_NUM_THREADS=1 python benchmarks/bench_refine.py            # table; --json for rows
    OMP_NUM_THREADS=1 python benchmarks/bench_refine.py --set iterations=20 --set damping=0.1

For every task of the tiny fixture's ``unseen`` and ``train`` splits (bflightning.evaluation's
``make_tasks`` and ``task_noise``, K = 40 candidates), the planner plans at ``--steps`` Euler steps
(one task per call, as ``bf evaluate`` times it) and :func:`bflightning.twins.refine.refine`
refines the
40 candidates on one CPU thread. Times are per task (40 candidates): wall clock and the process's
CPU time (``time.process_time``; on a loaded shared machine the wall time includes waiting for a
core). With ``--batched`` every task of a split is refined in one call (tasks x candidates in one
batch) and the per-task time is that call's divided by the tasks. Rates come from
:func:`bfref.metrics.evaluate` (the independent float64 check, margin 0.01, endpoints within 1e-3)
on the returned candidates, in percent, with 95% bootstrap intervals over tasks.
``--set key=value`` overrides a refine keyword (repeatable).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from bflightning.evaluation import bootstrap_ci, make_tasks, task_noise
from bflightning.planners import load
from bflightning.scenes.planar.data import load_dataset
from bflightning.twins.refine import refine
from bfref import metrics

ROOT = Path(__file__).resolve().parents[1]


def _timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def _rates(res, seed):
    rng = np.random.default_rng([seed, 7])
    sr = [float(r.success) for r in res]
    vr = [r.valid_rate for r in res]
    s = metrics.summarize(res)
    return {
        "success_rate": 100 * s.success_rate,
        "success_rate_ci": [100 * v for v in bootstrap_ci(sr, rng=rng)],
        "valid_rate": 100 * s.valid_rate,
        "valid_rate_ci": [100 * v for v in bootstrap_ci(vr, rng=rng)],
        "path_length": s.path_length,
    }


def run(checkpoint, data, *, steps, candidates, dtype, seed, refine_kw, repeats, batched=False):
    planner = load(checkpoint)
    dataset = load_dataset(data)
    N = planner.n_waypoints
    rows = []
    for split in ("unseen", "train"):
        tasks = make_tasks(dataset, split)
        before, after, t_plan, t_ref, c_plan, c_ref, iters = [], [], [], [], [], [], []
        plans = []
        for i in range(len(tasks.starts)):
            start = torch.as_tensor(tasks.starts[i : i + 1], dtype=torch.float64)
            goal = torch.as_tensor(tasks.goals[i : i + 1], dtype=torch.float64)
            sc = [tasks.scenes[i]]
            eps = task_noise(seed, i, candidates, N)
            if i == 0:  # untimed warm-up of both stages
                refine(planner.plan(start, goal, sc, eps, steps).to(dtype), sc, **refine_kw)
            x, w, c = _timed(lambda: planner.plan(start, goal, sc, eps, steps))  # noqa: B023
            t_plan.append(w)
            c_plan.append(c)
            xd = x.to(dtype)
            best_w, best_c = np.inf, np.inf
            for _ in range(repeats):
                out, w, c = _timed(lambda: refine(xd, sc, **refine_kw))  # noqa: B023
                best_w, best_c = min(best_w, w), min(best_c, c)
            t_ref.append(best_w)
            c_ref.append(best_c)
            iters.append(float(out.iterations.double().mean()))
            kw = dict(margin=metrics.DEFAULT_MARGIN, start=tasks.starts[i], goal=tasks.goals[i])
            before.append(metrics.evaluate(x[0].double().numpy(), tasks.scenes[i], **kw))
            after.append(
                metrics.evaluate(out.trajectories[0].double().numpy(), tasks.scenes[i], **kw)
            )
            plans.append(xd)
        if batched:  # one call for every task of the split
            xb, sc = torch.cat(plans), list(tasks.scenes)
            best_w, best_c = np.inf, np.inf
            for _ in range(repeats):
                out, w, c = _timed(lambda: refine(xb, sc, **refine_kw))  # noqa: B023
                best_w, best_c = min(best_w, w), min(best_c, c)
            B = len(plans)
            t_ref, c_ref = [best_w / B] * B, [best_c / B] * B
            iters = [float(out.iterations.double().mean())]
            after = [metrics.evaluate(out.trajectories[i].double().numpy(), tasks.scenes[i],
                                      margin=metrics.DEFAULT_MARGIN, start=tasks.starts[i],
                                      goal=tasks.goals[i]) for i in range(B)]
        for label, res in (("planner", before), ("planner+refine", after)):
            rows.append(
                {
                    "method": label,
                    "split": split,
                    "steps": steps,
                    "tasks": len(res),
                    "candidates": candidates,
                    **_rates(res, seed),
                    "plan_ms": 1000 * float(np.median(t_plan)),
                    "plan_cpu_ms": 1000 * float(np.median(c_plan)),
                    "refine_ms": 1000 * float(np.median(t_ref)) if label != "planner" else 0.0,
                    "refine_cpu_ms": 1000 * float(np.median(c_ref)) if label != "planner" else 0.0,
                    "refine_iterations": float(np.mean(iters)) if label != "planner" else 0.0,
                }
            )
    return rows


def _value(v):
    if v.lower() == "none":
        return None
    for cast in (int, float):
        try:
            return cast(v)
        except ValueError:
            pass
    raise argparse.ArgumentTypeError(f"--set value {v!r} is not a number or none")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default=str(ROOT / "fixtures/checkpoints/pointmass2d-small.pt"))
    p.add_argument("--data", default=str(ROOT / "fixtures/data/pointmass2d-tiny"))
    p.add_argument("--steps", type=int, default=2)
    p.add_argument("--candidates", type=int, default=40)
    p.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=3, help="refine timing: best of this many")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--batched", action="store_true",
                   help="refine all tasks of a split in one call (time per task = call / tasks)")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    kw = {}
    for item in a.set:
        k, _, v = item.partition("=")
        kw[k] = v if k == "penalty" else _value(v)
    rows = run(a.checkpoint, a.data, steps=a.steps, candidates=a.candidates,
               dtype=getattr(torch, a.dtype), seed=a.seed, refine_kw=kw, repeats=a.repeats,
               batched=a.batched)
    if a.json:
        print(json.dumps({"refine": kw, "dtype": a.dtype, "rows": rows}, indent=1))
        return
    print(f"refine settings: {kw or 'defaults'}, dtype {a.dtype}, one thread"
          + (", all tasks of a split in one call" if a.batched else ""))
    print("| method | split | SR % [95% CI] | VR % [95% CI] | plan ms (cpu) | refine ms (cpu) "
          "| iters |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        sr, vr = r["success_rate_ci"], r["valid_rate_ci"]
        print(f"| {r['method']} | {r['split']} | {r['success_rate']:.1f} [{sr[0]:.0f}, {sr[1]:.0f}]"
              f" | {r['valid_rate']:.1f} [{vr[0]:.1f}, {vr[1]:.1f}] | {r['plan_ms']:.0f} "
              f"({r['plan_cpu_ms']:.0f}) | {r['refine_ms']:.1f} ({r['refine_cpu_ms']:.1f}) "
              f"| {r['refine_iterations']:.1f} |")


if __name__ == "__main__":
    main()
