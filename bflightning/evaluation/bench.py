"""Latency benchmark: every method and step count, one process, interleaved, warm, median.

For each method (a flow or diffusion planner) and step count, the latency is the wall time of
generating ``K`` candidates for one task (canonical map, prior, every network forward, guidance,
decanonicalization), measured with ``time.perf_counter`` in one process with
``torch.set_num_threads`` fixed. Every (method, steps) pair is called once untimed (warm-up), then
``repeats`` rounds each plan every task once with every configuration in turn (interleaved, so a
slow spell of a shared machine hits every configuration alike); the median over all calls is
reported, with its ratio to BridgeFlow at 2 steps.

Latency does not depend on the values of the weights, only on the architecture, the step count
and the sampler: without a checkpoint a method uses a random-initialised network of the right
architecture (the output says so).

Also measured:

- OMPL RRT-Connect's time to a first solution on the same tasks (the expert planner of
  :mod:`bflightning.scenes.planar.experts` with the FCL checker of
  :mod:`bflightning.planar.collision2d`; the checker is built once per task, outside the timing);
- the time to a first valid plan: a planner's latency plus the rank of its candidates (the
  exact analytic validity check of :func:`bfref.metrics.evaluate` and
  :func:`bflightning.evaluation.rank_candidates`, as ``bf plan`` returns them), timed in the same
  interleaved rounds, with the count of calls that gave a valid candidate; against the expert
  pipeline (OMPL RRT-Connect + shortcut + B-spline + dense re-check,
  :func:`bflightning.scenes.planar.experts.expert_trajectory`) on the same tasks. A ``refine``
  stage (a callable, :func:`bench`'s ``refine``) runs between the plan and the rank when given;
  every row says whether it ran (``refine`` column);
- the cost-guided flow (``bridgeflow+guide``, :meth:`FlowPlanner.with_guidance`) when asked for;
- BridgeFlow's overhead ratio ``latency / (steps x t_forward)``, where ``t_forward`` is the median
  time of one batched network forward as the sampler calls it (both CFG branches, ``2 x K``
  trajectories, map already encoded), timed once per task in the same interleaved rounds: how
  close the planner is to the network's own cost.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from tqdm import tqdm

from bflightning.evaluation import rank_candidates, task_noise
from bflightning.evaluation.first_valid import arm_stages, planar_stages
from bflightning.nets import PlannerNet
from bflightning.planners import (
    DiffusionSettings,
    FlowSettings,
    GuidanceSettings,
    load,
    make_planner,
)
from bflightning.planners.anytime import plan_first_valid
from bflightning.spaces import PlanarSpace
from bflightning.twins import cfg
from bfref import metrics

__all__ = [
    "BenchConfig",
    "default_planners",
    "bench",
    "markdown_bench",
    "part_calls",
    "forward_time",
    "rank_call",
    "ArmBenchConfig",
    "arm_tasks",
    "bench_arm",
    "markdown_bench_arm",
]


@dataclass
class BenchConfig:
    """Settings of one benchmark run.

    Fields
    ------
    candidates : int, K (default 40)
    tasks : int, tasks drawn from the training scenes (default 5)
    repeats : int, interleaved rounds (default 10)
    threads : int, ``torch.set_num_threads`` (default 1)
    flow_steps : tuple of int, Euler steps of the flow planners (2, 3, 4, 5)
    diffusion_steps : tuple of int, DDIM steps of the diffusion planners (5, 10, 15)
    rrt : bool, time OMPL RRT-Connect too (default True)
    seed : int, seeds the tasks and the noise
    first_valid : bool, time the rank of every plan too (time to a first valid plan) and, with
        ``rrt``, the expert pipeline (RRT-Connect + shortcut + B-spline); default False (``bf
        bench`` turns it on); also the any-time table (``result["first_valid_table"]``)
    anytime_k0, anytime_steps, anytime_refine : any-time BridgeFlow's first round, Euler steps
        and refinement iterations (bfref.refine, ``bf plan``'s 30), up to ``candidates``
    throughput, throughput_candidates : the B of the tasks-per-second rows (``()``: none) and
        their K
    """

    candidates: int = 40
    tasks: int = 5
    repeats: int = 10
    threads: int = 1
    flow_steps: tuple = (2, 3, 4, 5)
    diffusion_steps: tuple = (5, 10, 15)
    rrt: bool = True
    seed: int = 0
    first_valid: bool = False
    anytime_k0: int = 4
    anytime_steps: int = 2
    anytime_refine: int = 30
    throughput: tuple = (1, 16, 64)
    throughput_candidates: int = 4
    extra: dict = field(default_factory=dict)


def default_planners(checkpoints: dict | None = None, *, net_kwargs: dict | None = None,
                     guidance: GuidanceSettings | None = None):
    """The benchmarked planners: ``bridgeflow``, ``flowmp``, ``mpd``, ``mpd-prior`` (and
    ``bridgeflow+guide`` with ``guidance``).

    Parameters
    ----------
    checkpoints : dict name -> path, optional; a named method loads its checkpoint (any other name
        is added as a flow or diffusion planner from its file)
    net_kwargs : dict, PlannerNet arguments of the random-initialised networks (default: those of
        the ``bridgeflow`` checkpoint when given, else PlannerNet's defaults)
    guidance : GuidanceSettings or None; when given, ``bridgeflow`` is benchmarked a second time
        with this cost guidance inside its Euler steps (:meth:`FlowPlanner.with_guidance`), as
        ``bridgeflow+guide``, right after it

    Returns
    -------
    (planners, weights) : list of Planner, and dict name -> "checkpoint PATH" or "random-init"
    """
    checkpoints = dict(checkpoints or {})
    loaded = {name: load(path, name=name) for name, path in checkpoints.items()}
    arch = dict(net_kwargs or {})
    if net_kwargs is None and "bridgeflow" in loaded:  # the trained model's architecture
        arch = dict(loaded["bridgeflow"].net_kwargs)
        space = PlanarSpace(**{k: getattr(loaded["bridgeflow"].space, k)
                               for k in ("map_channels", "map_size", "map_resolution")})
    else:
        n_channels = int(arch.get("map_channels", 2))
        space = PlanarSpace(map_channels=PlanarSpace().map_channels[:n_channels],
                            map_size=float(arch.get("map_size", 3.0)),
                            map_resolution=int(arch.get("map_resolution", 64)))
    arch["endpoint_cond"] = False  # the random planners are canonical

    def fresh(settings, name):
        net = PlannerNet(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in arch.items()})
        return make_planner(space, net.eval(), settings, net_kwargs=arch, name=name)

    made = {
        "bridgeflow": lambda: fresh(FlowSettings(pin_endpoints=False), "bridgeflow"),
        "flowmp": lambda: fresh(FlowSettings(prior="gaussian", pin_endpoints=False), "flowmp"),
        "mpd": lambda: fresh(DiffusionSettings(), "mpd"),
        "mpd-prior": lambda: fresh(DiffusionSettings(guidance=None), "mpd-prior"),
    }
    planners, weights = [], {}
    for name, make in made.items():
        if name in loaded:
            planners.append(loaded.pop(name))
            weights[name] = f"checkpoint {checkpoints[name]}"
        else:
            planners.append(make())
            weights[name] = "random-init"
        if name == "bridgeflow" and guidance is not None:
            planners.append(planners[-1].with_guidance(guidance))
            weights[planners[-1].name] = weights[name]
    for name, p in loaded.items():
        planners.append(p)
        weights[name] = f"checkpoint {checkpoints[name]}"
    return planners, weights


def _steps_of(planner, config: BenchConfig):
    return tuple(config.diffusion_steps if planner.method == "diffusion" else config.flow_steps)


def part_calls(planner, start, goal, scene, eps) -> dict:
    """Zero-argument calls of the parts of one flow plan, for timing them apart.

    Parameters
    ----------
    planner : FlowPlanner (its ``settings.omega`` not None and not 1 doubles the batch: both
        CFG branches in one call; at omega 1 the null branch is skipped)
    start, goal : (1, d) float64 tensors; scene : the task's scene; eps : (1, K, N, d) tensor

    Returns
    -------
    dict with ``"map"`` (the task batch with its map in the network's frame), ``"encode"`` (the
    map encoder on the batch the planner encodes: two copies with CFG unless
    ``settings.encode_map_once``) and ``"forward"`` (one guided field evaluation: one batched
    network forward of ``2 x K`` trajectories with CFG at omega != 1, of ``K`` otherwise, map
    already encoded)
    """
    net, omega = planner.net, planner.settings.omega
    dtype = next(net.parameters()).dtype

    def make_map():
        return planner.task(start, goal, [scene])

    task = make_map()
    maps = task.maps.to(dtype)
    if cfg.needs_null_branch(omega) and not planner.settings.encode_map_once:
        maps = torch.cat([maps, maps])
    with torch.no_grad():
        field = planner.space.condition(net, task, omega, encode_map_once=True)
    x = torch.as_tensor(eps).double()

    def encode():
        with torch.no_grad():
            net.encode_map(maps)

    def forward():
        with torch.no_grad():
            field(x, 0.5)

    return {"map": make_map, "encode": encode, "forward": forward}


def forward_time(planner, start, goal, scene, eps, *, repeats: int = 20):
    """Median time (seconds) of one guided field evaluation of ``planner`` as the flow sampler
    calls it, over ``repeats`` calls after one warm-up (see :func:`part_calls`)."""
    call = part_calls(planner, start, goal, scene, eps)["forward"]
    times = []
    for i in range(int(repeats) + 1):
        t0 = time.perf_counter()
        call()
        if i:
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def rank_call(scene, start, goal, *, margin: float = metrics.DEFAULT_MARGIN):
    """The rank stage of a plan: ``rank(x_world) -> (order, any_valid)`` for ``(1, K, N, 2)``
    candidates, with the exact analytic check of :func:`bfref.metrics.evaluate` (margin, ends
    within 1e-3) and :func:`bflightning.evaluation.rank_candidates` (valid first, then
    shortest)."""

    def rank(x_world):
        x = x_world[0].double().cpu().numpy()
        valid = metrics.evaluate(x, scene, margin=margin, start=start, goal=goal).valid
        return rank_candidates(x, valid), bool(valid.any())

    return rank


def _p95(v):
    return float(np.percentile(v, 95)) if v else None


def anytime_times(planner, starts, goals, scenes, stages, noise, *, steps: int, k0: int,
                  repeats: int) -> dict:
    """Time to a first valid plan of any-time planning
    (:func:`bflightning.planners.anytime.plan_first_valid`) on every task, ``repeats`` rounds
    after one untimed warm-up call: ``{"times", "found", "calls", "median_s", "p95_s",
    "sampled", "refined", "checked", "plan_s", "refine_s", "check_s"}`` (the parts are medians
    over the calls: the profile of where the time goes).

    ``stages``: one :class:`~bflightning.evaluation.first_valid.Stages` per task; ``noise``:
    one ``(K, N, d)`` array per task (``K`` = the most candidates)."""
    def one(i):
        return plan_first_valid(planner, starts[i], goals[i], scenes[i], noise[i],
                                stages[i].check, stages[i].refine, steps=int(steps), k0=int(k0))

    one(0)  # warm-up, untimed
    recs = [one(i) for _ in range(int(repeats)) for i in range(len(starts))]
    times = [r.time_s for r in recs if r.found]
    med = {k: statistics.median(getattr(r, k) for r in recs)
           for k in ("sampled", "refined", "checked", "plan_s", "refine_s", "check_s")}
    return {"times": times, "found": len(times), "calls": len(recs),
            "median_s": statistics.median(times) if times else None, "p95_s": _p95(times),
            "worst_s": max(r.time_s for r in recs), **med}


def tasks_per_second(planner, starts, goals, scenes, *, K: int, steps: int,
                     batches=(1, 16, 64), repeats: int = 3, seed: int = 0) -> list[dict]:
    """Tasks per second of ``planner.plan`` over B tasks in one batched forward, for each B of
    ``batches`` (the tasks cycled to B), median of ``repeats`` calls after one warm-up:
    rows ``{"batch", "candidates", "steps", "median_s", "tasks_per_s", "ratio_to_b1"}``."""
    T = len(starts)
    rows = []
    for B in batches:
        idx = [i % T for i in range(int(B))]
        s = torch.as_tensor(np.asarray(starts)[idx], dtype=torch.float64)
        g = torch.as_tensor(np.asarray(goals)[idx], dtype=torch.float64)
        sc = [scenes[i] for i in idx]
        gen = torch.Generator().manual_seed(int(seed))
        eps = torch.randn(int(B), int(K), planner.n_waypoints, planner.d, generator=gen,
                          dtype=torch.float64)
        planner.plan(s, g, sc, eps, int(steps))
        times = []
        for _ in range(int(repeats)):
            t0 = time.perf_counter()
            planner.plan(s, g, sc, eps, int(steps))
            times.append(time.perf_counter() - t0)
        m = statistics.median(times)
        rows.append({"batch": int(B), "candidates": int(K), "steps": int(steps), "median_s": m,
                     "tasks_per_s": B / m})
    base = rows[0]["tasks_per_s"] if rows and rows[0]["batch"] == 1 else None
    for r in rows:
        r["ratio_to_b1"] = r["tasks_per_s"] / base if base else None
    return rows


def _expert_times(tasks, config: BenchConfig, n_waypoints: int):
    """The expert pipeline per task (RRT-Connect, shortcut, B-spline, resample to N waypoints,
    dense re-check; checkers built outside the timing): ``(times, solved)``, one float and one
    bool per call."""
    from bflightning.planar.collision2d import FCLChecker2D  # FCL/OMPL: only when the experts run
    from bflightning.scenes.planar.experts import PlanarExpertConfig, expert_trajectory

    cfg = PlanarExpertConfig()
    margin = metrics.DEFAULT_MARGIN
    checkers = [(FCLChecker2D(sc, margin=margin),
                 FCLChecker2D(sc, margin=margin + cfg.shortcut_clearance)) for sc in tasks.scenes]
    times, solved = [], []
    for r in range(int(config.repeats)):
        for i, (chk, short) in enumerate(checkers):
            seed = 1 + (int(config.seed) * 7919 + r * 104729 + i) % (2**31 - 2)
            start = tasks.starts[i].astype(np.float32).astype(np.float64)
            goal = tasks.goals[i].astype(np.float32).astype(np.float64)
            t0 = time.perf_counter()
            traj, _ = expert_trajectory(chk, short, start, goal, seed, int(n_waypoints), cfg)
            times.append(time.perf_counter() - t0)
            solved.append(traj is not None)
    return times, solved


def _rrt_times(tasks, config: BenchConfig):
    from bflightning.planar.collision2d import FCLChecker2D  # FCL/OMPL: only when the experts run
    from bflightning.scenes.planar.experts import rrt_connect

    times, solved = [], 0
    checkers = [FCLChecker2D(sc) for sc in tasks.scenes]
    for r in range(int(config.repeats)):
        for i, chk in enumerate(checkers):
            seed = 1 + (int(config.seed) * 7919 + r * 104729 + i) % (2**31 - 2)
            t0 = time.perf_counter()
            path = rrt_connect(chk, tasks.starts[i], tasks.goals[i], seed)
            times.append(time.perf_counter() - t0)
            solved += path is not None
    return times, solved


def bench(planners, tasks, config: BenchConfig, *, progress: bool = True,
          refine: Callable | None = None) -> dict:
    """Run the benchmark.

    Parameters
    ----------
    planners : list of Planner; one must be named
        ``bridgeflow`` for the ratios
    tasks : bflightning.evaluation.EvalTasks
    config : BenchConfig
    refine : callable or None, the refine stage of the time to a first valid plan (the hook of
        issue 12's refinement): ``refine(x_world, start, goal, scenes) -> x_world`` with
        ``x_world`` ``(1, K, N, 2)`` (world frame), ``start, goal`` ``(1, 2)`` tensors and a list
        of one scene; run between plan and rank, timed apart (``refine_s``); the pure latency
        rows (``median_s``) never include it

    Returns
    -------
    dict with ``rows`` (list of ``{"method", "steps", "median_s", "ratio_to_bridgeflow_2", ...}``,
    with ``config.first_valid`` also ``"rank_s"``, ``"first_valid_s"`` (median of plan + refine +
    rank over the calls that found a valid candidate; None when none did), ``"found"`` (calls
    with a valid candidate), ``"refine"`` (bool) and ``"refine_s"``; a staged method such as
    ``bridgeflow+guide`` also has ``"ratio_to_base"``, its latency over ``bridgeflow``'s at the
    same steps; the expert pipeline's row is
    ``"expert"``), ``overhead_ratio`` (dict steps -> ratio for BridgeFlow), ``forward_s`` and the
    run's settings
    """
    torch.set_num_threads(int(config.threads))
    K = int(config.candidates)
    T = len(tasks.starts)
    starts = [torch.as_tensor(tasks.starts[i : i + 1], dtype=torch.float64) for i in range(T)]
    goals = [torch.as_tensor(tasks.goals[i : i + 1], dtype=torch.float64) for i in range(T)]
    configs = [(p, s) for p in planners for s in _steps_of(p, config)]
    noise = {
        p.n_waypoints: [task_noise(config.seed, i, K, p.n_waypoints) for i in range(T)]
        for p in planners
    }
    for p, s in configs:  # warm-up, untimed
        p.plan(starts[0], goals[0], [tasks.scenes[0]], noise[p.n_waypoints][0], s)
    times = {(p.name, s): [] for p, s in configs}
    bar = tqdm(
        total=int(config.repeats) * T * len(configs),
        desc="bench",
        unit="plan",
        disable=not progress,
        leave=False,
    )
    bf = next((p for p in planners if p.name == "bridgeflow"), None)
    parts = []
    if bf is not None:  # BridgeFlow's parts per task, timed in the same interleaved rounds
        parts = [
            part_calls(
                bf,
                starts[i],
                goals[i],
                tasks.scenes[i],
                noise[bf.n_waypoints][i],
            )
            for i in range(T)
        ]
        for call in parts[0].values():
            call()
    t_parts = {"map": [], "encode": [], "forward": []}
    ranks = [rank_call(tasks.scenes[i], tasks.starts[i], tasks.goals[i]) for i in range(T)]
    first = {k: {"rank": [], "refine": [], "total": [], "found": 0} for k in times}
    for _ in range(int(config.repeats)):
        for i in range(T):
            for p, s in configs:
                t0 = time.perf_counter()
                x = p.plan(starts[i], goals[i], [tasks.scenes[i]], noise[p.n_waypoints][i], s)
                t_plan = time.perf_counter() - t0
                times[(p.name, s)].append(t_plan)
                if config.first_valid:
                    f = first[(p.name, s)]
                    t1 = time.perf_counter()
                    if refine is not None:
                        x = refine(x, starts[i], goals[i], [tasks.scenes[i]])
                    t2 = time.perf_counter()
                    _, found = ranks[i](x)
                    t3 = time.perf_counter()
                    f["refine"].append(t2 - t1)
                    f["rank"].append(t3 - t2)
                    if found:
                        f["found"] += 1
                        f["total"].append(t_plan + t3 - t1)
                bar.update(1)
            for key, call in parts[i].items() if parts else ():
                t0 = time.perf_counter()
                call()
                t_parts[key].append(time.perf_counter() - t0)
    bar.close()
    med = {k: statistics.median(v) for k, v in times.items()}
    ref = med.get(("bridgeflow", 2))
    rows = [
        {
            "method": name,
            "steps": s,
            "median_s": m,
            "ratio_to_bridgeflow_2": (m / ref) if ref else None,
            "calls": len(times[(name, s)]),
        }
        for (name, s), m in med.items()
    ]
    for r in rows:  # a stage's cost: "<method>+guide" against "<method>" at the same steps
        base = med.get((r["method"].partition("+")[0], r["steps"]))
        if "+" in r["method"] and base:
            r["ratio_to_base"] = r["median_s"] / base
    if config.first_valid:
        for r in rows:
            f = first[(r["method"], r["steps"])]
            r.update(
                rank_s=statistics.median(f["rank"]),
                first_valid_s=statistics.median(f["total"]) if f["total"] else None,
                found=int(f["found"]),
                refine=refine is not None,
                refine_s=statistics.median(f["refine"]) if refine is not None else None,
            )
    overhead, t_fwd = {}, None
    if bf is not None:
        t_fwd = statistics.median(t_parts["forward"])
        for s in _steps_of(bf, config):
            overhead[s] = med[("bridgeflow", s)] / (s * t_fwd)
        for r in rows:
            if r["method"] == "bridgeflow":
                r["overhead_ratio"] = overhead[r["steps"]]
    if config.rrt:
        rt, solved = _rrt_times(tasks, config)
        rrt_solved = solved
        m = statistics.median(rt)
        rows.append(
            {
                "method": "rrt-connect",
                "steps": None,
                "median_s": m,
                "ratio_to_bridgeflow_2": (m / ref) if ref else None,
                "calls": len(rt),
                "solved": int(solved),
            }
        )
    if config.first_valid and config.rrt:
        et, solved = _expert_times(tasks, config, planners[0].n_waypoints)
        ok = [t for t, good in zip(et, solved, strict=True) if good]
        m = statistics.median(et)
        rows.append(
            {
                "method": "expert",
                "steps": None,
                "median_s": m,
                "ratio_to_bridgeflow_2": (m / ref) if ref else None,
                "calls": len(et),
                "first_valid_s": statistics.median(ok) if ok else None,
                "found": len(ok),
                "refine": False,
            }
        )
    table = []
    if config.first_valid and bf is not None:
        stages = [planar_stages(tasks.scenes[i], tasks.starts[i], tasks.goals[i],
                                iterations=int(config.anytime_refine)) for i in range(T)]
        a = anytime_times(bf, tasks.starts, tasks.goals, tasks.scenes, stages,
                          [n[0] for n in noise[bf.n_waypoints]], steps=config.anytime_steps,
                          k0=config.anytime_k0, repeats=config.repeats)
        table.append({"method": "bridgeflow (any-time)", "steps": int(config.anytime_steps),
                      "k0": int(config.anytime_k0), "k_max": K,
                      **{k: v for k, v in a.items() if k != "times"}})
        if config.rrt:
            ok = [t for t, good in zip(et, solved, strict=True) if good]
            table.append({"method": "expert", "found": len(ok), "calls": len(et),
                          "median_s": statistics.median(ok) if ok else None, "p95_s": _p95(ok)})
            table.append({"method": "rrt-connect", "found": int(rrt_solved), "calls": len(rt),
                          "median_s": statistics.median(rt), "p95_s": _p95(rt)})
        e = next((r for r in table if r["method"] == "expert"), None)
        for r in table:
            r["ratio_to_expert"] = (r["median_s"] / e["median_s"]
                                    if e and e["median_s"] and r["median_s"] else None)
    throughput = []
    if bf is not None and config.throughput:
        throughput = tasks_per_second(bf, tasks.starts, tasks.goals, tasks.scenes,
                                      K=config.throughput_candidates,
                                      steps=config.anytime_steps, batches=config.throughput,
                                      seed=config.seed)
    return {
        "rows": rows,
        "first_valid_table": table,
        "throughput": throughput,
        "overhead_ratio": {str(k): v for k, v in overhead.items()},
        "forward_s": t_fwd,
        "map_s": statistics.median(t_parts["map"]) if parts else None,
        "encode_s": statistics.median(t_parts["encode"]) if parts else None,
        "candidates": K,
        "tasks": T,
        "repeats": int(config.repeats),
        "threads": int(config.threads),
        "torch": torch.__version__,
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "cpu_count": os.cpu_count(),
        "load_average": list(os.getloadavg()),
        "parameters": {p.name: int(sum(q.numel() for q in p.net.parameters())) for p in planners},
    }


def markdown_bench(result: dict, weights: dict | None = None) -> str:
    """The benchmark as a markdown table with a header naming the run's settings."""
    fv = any("found" in r for r in result["rows"])
    extra_head = " Rank (ms) | First valid (ms) | Found | Refine |" if fv else ""
    lines = [
        "| Method | Steps | Median latency (ms) | Ratio to BridgeFlow @ 2 | Overhead ratio "
        "| Weights |" + extra_head,
        "|---|---|---|---|---|---|" + ("---|---|---|---|" if fv else ""),
    ]
    weights = weights or {}
    for r in result["rows"]:
        ratio = "n/a" if r["ratio_to_bridgeflow_2"] is None else f"{r['ratio_to_bridgeflow_2']:.2f}"
        over = f"{r['overhead_ratio']:.3f}" if "overhead_ratio" in r else ""
        if "ratio_to_base" in r:
            over = f"x{r['ratio_to_base']:.2f} of base"
        steps = (
            "first solution"
            if r["steps"] is None
            else (f"{r['steps']} (DDIM)" if r["method"].startswith("mpd") else str(r["steps"]))
        )
        w = weights.get(r["method"], "OMPL" if r["method"] == "rrt-connect" else "")
        if r["method"] == "rrt-connect":
            w = f"OMPL, solved {r.get('solved', '?')}/{r['calls']}"
        if r["method"] == "expert":
            steps = "RRT-Connect + shortcut + B-spline"
            w = "OMPL + FCL"
        line = f"| {r['method']} | {steps} | {1e3 * r['median_s']:.2f} | {ratio} | {over} | {w} |"
        if fv:
            def ms(v):
                return "" if v is None else f"{1e3 * v:.2f}"

            found = f"{r['found']}/{r['calls']}" if "found" in r else ""
            refine = "" if "refine" not in r else ("yes" if r["refine"] else "no")
            line += f" {ms(r.get('rank_s'))} | {ms(r.get('first_valid_s'))} | {found} | {refine} |"
        lines.append(line)
    fwd = result.get("forward_s")
    lines.append("")
    lines.append(
        f"K = {result['candidates']} candidates, {result['tasks']} tasks x {result['repeats']} "
        f"interleaved rounds, median of all calls after one warm-up call each; torch "
        f"{result['torch']}, {result['threads']} thread(s), {result['cpu_count']} CPUs "
        f"({result['machine']}), load average at the end {result['load_average'][0]:.2f}."
    )
    if fwd is not None:
        lines.append(
            f"One batched BridgeFlow forward (both CFG branches, 2 x K trajectories, map encoded): "
            f"{1e3 * fwd:.2f} ms; overhead ratio = latency / (steps x forward), target <= 1.15."
        )
        if result.get("map_s") is not None:
            ms_map, ms_enc = 1e3 * result["map_s"], 1e3 * result["encode_s"]
            lines.append(
                f"Once per task, inside BridgeFlow's latency: canonical map {ms_map:.2f} ms, "
                f"map encoding (the sampler's CFG batch) {ms_enc:.2f} ms."
            )
    if fv:
        lines.append(
            "First valid = plan (+ refine) + rank (exact validity check, valid first then "
            "shortest), median over the calls that found a valid candidate (Found); expert = "
            "RRT-Connect + shortcut + B-spline + dense re-check to N waypoints, on the same tasks "
            "in the same run."
        )
    if any(w == "random-init" for w in weights.values()):
        lines.append(
            "random-init: a randomly initialised network of the method's architecture; latency "
            "depends on the architecture, the step count and the sampler, not on the weights."
        )
    return "\n".join(lines) + markdown_anytime(result)


def markdown_anytime(result: dict) -> str:
    """The any-time table (time to a first valid plan, median and p95, with the profile) and the
    tasks-per-second table of a bench result ("" when it has neither)."""
    ms = lambda v: "" if v is None else f"{1e3 * v:.2f}"  # noqa: E731
    lines = []
    table = result.get("first_valid_table") or []
    if table:
        lines += ["", "| Time to a first valid plan | Median (ms) | p95 (ms) | Found "
                  "| Ratio to expert | Sampled / refined / checked (median) "
                  "| Sample / refine / check (ms, median) |", "|---|---|---|---|---|---|---|"]
        for r in table:
            ratio = "" if r.get("ratio_to_expert") is None else f"{r['ratio_to_expert']:.2f}"
            name = r["method"]
            prof = parts = ""
            if "sampled" in r:
                name += f", {r['steps']} steps, k0 = {r['k0']}, up to K = {r['k_max']}"
                prof = f"{r['sampled']:g} / {r['refined']:g} / {r['checked']:g}"
                parts = f"{ms(r['plan_s'])} / {ms(r['refine_s'])} / {ms(r['check_s'])}"
            lines.append(f"| {name} | {ms(r['median_s'])} | {ms(r['p95_s'])} | "
                         f"{r['found']}/{r['calls']} | {ratio} | {prof} | {parts} |")
        lines.append("")
        lines.append("Any-time: sample k0 candidates in one forward, check them one by one, "
                     "refine and check them one by one, stop at the first valid; else sample "
                     "more (the total doubling to K); medians over the calls that found one. "
                     "Expert: RRT-Connect + shortcut + B-spline + dense re-check; rrt-connect: "
                     "its first solution alone (every call).")
    tp = result.get("throughput") or []
    if tp:
        lines += ["", "| Tasks per forward (B) | K | Steps | Median call (ms) | Tasks/s "
                  "| Ratio to B = 1 |", "|---|---|---|---|---|---|"]
        for r in tp:
            ratio = "" if r["ratio_to_b1"] is None else f"{r['ratio_to_b1']:.1f}"
            lines.append(f"| {r['batch']} | {r['candidates']} | {r['steps']} | "
                         f"{ms(r['median_s'])} | {r['tasks_per_s']:.1f} | {ratio} |")
        lines.append("")
        lines.append("One Planner.plan call over B tasks (B x K candidates in one batched "
                     "forward per step), median after one warm-up.")
    return "\n" + "\n".join(lines) if lines else ""


# -- the arm ----------------------------------------------------------------------------------
@dataclass
class ArmBenchConfig:
    """Settings of one arm benchmark run (:func:`bench_arm`).

    Fields
    ------
    candidates : tuple of int, the K of the latency and first-valid rows (default 4, 16 and 40)
    steps : tuple of int, Euler steps of the latency rows (default 2 and 10)
    first_valid_steps : int, steps of the time to a first valid plan (default 2)
    refine : int >= 0, joint-space refinement iterations of the first-valid stage (default 30,
        ``bf plan``'s; 0: plan + check only)
    tasks : int, tasks of the dataset (evaluation split first, then training); default 6
    repeats : int, interleaved rounds (default 3)
    threads : int, ``torch.set_num_threads`` (default 1)
    margin : float, clearance of the checker (metres), the same for the planner and the experts
    rrt : bool, time the expert pipeline too (default True)
    seed : int, seeds the noise and OMPL
    """

    candidates: tuple = (4, 16, 40)
    steps: tuple = (2, 10)
    first_valid_steps: int = 2
    refine: int = 30
    tasks: int = 6
    repeats: int = 3
    threads: int = 1
    margin: float = 0.0
    rrt: bool = True
    seed: int = 0
    throughput: tuple = (1, 16, 64)
    throughput_candidates: int = 4
    anytime_k0: int | None = None


def arm_tasks(data, n: int):
    """The first ``n`` tasks of a Franka dataset, evaluation split (starts in B, C, D) first:
    ``(starts (T, d), goals (T, d), scenes)``."""
    from bflightning.scenes.franka.data import load_dataset  # the arm's dataset reader

    d = load_dataset(data)
    order = np.concatenate([np.flatnonzero(d.split == "eval"), np.flatnonzero(d.split != "eval")])
    idx = order[: int(n)]
    return (np.asarray(d.starts[idx], np.float64), np.asarray(d.goals[idx], np.float64),
            [d.scenes[int(s)] for s in d.scene_index[idx]])


def _arm_noise(seed: int, task: int, K: int, N: int, d: int):
    g = torch.Generator().manual_seed(int(seed) * 1_000_003 + int(task))
    return torch.randn(1, int(K), int(N), int(d), generator=g, dtype=torch.float64)


def bench_arm(planner, tasks, config: ArmBenchConfig, *, progress: bool = True) -> dict:
    """Latency and time to a first valid plan of an arm planner against the joint-space expert
    pipeline, in one process, interleaved.

    Per round and task: every ``(K, steps)`` of the latency rows plans once (``median_s``); at
    ``first_valid_steps`` the same call is followed by
    :func:`bflightning.franka.refine.refine_joint` (``config.refine`` iterations) and the
    project's check (:func:`bflightning.franka.metrics.evaluate`: limits, table, obstacles,
    self-collision; the same checker the experts use), and its time to a first valid plan is
    plan + refine + check when a candidate is valid; then the expert pipeline
    (:func:`bflightning.scenes.franka.experts.expert_trajectory`: OMPL RRT-Connect in the
    joint-limit box, shortcut, cubic B-spline to N waypoints, dense re-check) plans the same task.
    Checkers are built once per task, outside the timing.

    Parameters
    ----------
    planner : an arm Planner (``space.arm`` is not None)
    tasks : ``(starts (T, d), goals (T, d), scenes)``, e.g. :func:`arm_tasks`
    config : ArmBenchConfig

    Returns
    -------
    dict with ``rows`` (planner rows ``{"method", "candidates", "steps", "median_s",
    "ratio_to_base"}``, the base being ``base`` = (smallest K, ``first_valid_steps``),
    first-valid rows with ``"first_valid_s"``, ``"found"``,
    ``"refine_s"``, ``"check_s"``, ``"ratio_to_expert"`` (all K refined and checked, as ``bf
    plan`` does) and the ``"expert"`` row), ``first_valid_table`` (any-time planning,
    :func:`anytime_times`, from the smallest K doubling to the largest, against the expert
    pipeline and RRT-Connect alone: median, p95 and the profile), ``throughput``
    (:func:`tasks_per_second`) and the run's settings
    """
    # FCL, pybullet data and the sphere model: loaded only when the arm is benched
    from bflightning.franka.collision import FrankaCollisionChecker
    from bflightning.franka.metrics import evaluate
    from bflightning.franka.refine import refine_joint

    if planner.space.arm is None:
        raise ValueError(f"bench_arm needs an arm planner, got a {planner.space.kind} planner")
    torch.set_num_threads(int(config.threads))
    starts, goals, scenes = tasks
    T, N = len(starts), planner.n_waypoints
    fv_steps = int(config.first_valid_steps)
    configs = [(int(K), int(s)) for K in config.candidates for s in config.steps]
    fv_configs = [(int(K), fv_steps) for K in config.candidates]
    for fv in fv_configs:
        if fv not in configs:
            configs.append(fv)
    noise = {K: [_arm_noise(config.seed, i, K, N, planner.space.d) for i in range(T)]
             for K in config.candidates}
    s_t = [torch.as_tensor(starts[i : i + 1]) for i in range(T)]
    g_t = [torch.as_tensor(goals[i : i + 1]) for i in range(T)]
    arm = planner.space.arm
    checkers = [FrankaCollisionChecker(sc, margin=float(config.margin), robot=arm)
                for sc in scenes]
    experts_ok = bool(config.rrt)
    if experts_ok:
        from bflightning.scenes.franka.experts import (  # OMPL: only when the experts run
            JointExpertConfig,
            expert_trajectory,
            rrt_connect,
        )

        ecfg = JointExpertConfig()
        grown = float(config.margin) + ecfg.shortcut_clearance
        shortcut = [FrankaCollisionChecker(sc, margin=grown, robot=arm) for sc in scenes]
    for K, s in configs:  # warm-up, untimed
        planner.plan(s_t[0], g_t[0], [scenes[0]], noise[K][0], s)
    times = {c: [] for c in configs}
    first = {c: {"refine": [], "check": [], "total": [], "found": 0} for c in fv_configs}
    expert = {"times": [], "ok": []}
    rrt = {"times": [], "ok": []}
    bar = tqdm(total=int(config.repeats) * T, desc="bench (arm)", unit="task",
               disable=not progress, leave=False)
    for r in range(int(config.repeats)):
        for i in range(T):
            for c in configs:
                K, s = c
                t0 = time.perf_counter()
                x = planner.plan(s_t[i], g_t[i], [scenes[i]], noise[K][i], s)
                t_plan = time.perf_counter() - t0
                times[c].append(t_plan)
                if c in first:
                    f = first[c]
                    t1 = time.perf_counter()
                    if config.refine:
                        x = refine_joint(x, [scenes[i]], iterations=int(config.refine),
                                         robot=arm).trajectories
                    t2 = time.perf_counter()
                    ok = evaluate(x[0].numpy(), checkers[i], start=starts[i], goal=goals[i]).valid
                    t3 = time.perf_counter()
                    f["refine"].append(t2 - t1)
                    f["check"].append(t3 - t2)
                    if bool(ok.any()):
                        f["found"] += 1
                        f["total"].append(t3 - t0)
            if experts_ok:
                seed = 1 + (int(config.seed) * 7919 + r * 104729 + i) % (2**31 - 2)
                t0 = time.perf_counter()
                traj, _ = expert_trajectory(checkers[i], shortcut[i], starts[i], goals[i], seed, N,
                                            ecfg)
                expert["times"].append(time.perf_counter() - t0)
                expert["ok"].append(traj is not None)
                t0 = time.perf_counter()  # RRT-Connect alone: its first solution
                path = rrt_connect(checkers[i], starts[i], goals[i], seed, ecfg)
                rrt["times"].append(time.perf_counter() - t0)
                rrt["ok"].append(path is not None)
            bar.update(1)
    bar.close()
    med = {c: statistics.median(v) for c, v in times.items()}
    ref = med.get((min(config.candidates), fv_steps))
    rows = [{"method": planner.name, "candidates": K, "steps": s, "median_s": m,
             "ratio_to_base": m / ref if ref else None, "calls": len(times[(K, s)])}
            for (K, s), m in med.items()]
    ok_times = [t for t, good in zip(expert["times"], expert["ok"], strict=True) if good]
    e_first = statistics.median(ok_times) if ok_times else None
    for (K, s), f in first.items():
        fv = statistics.median(f["total"]) if f["total"] else None
        rows.append({
            "method": f"{planner.name}+refine" if config.refine else planner.name,
            "candidates": K, "steps": s, "stage": "first valid",
            "first_valid_s": fv, "found": int(f["found"]), "calls": len(times[(K, s)]),
            "plan_s": med[(K, s)], "refine_s": statistics.median(f["refine"]),
            "check_s": statistics.median(f["check"]), "refine": int(config.refine),
            "ratio_to_expert": (fv / e_first) if fv is not None and e_first else None,
        })
    k_max = max(config.candidates)
    k0 = min(config.candidates) if config.anytime_k0 is None else min(config.anytime_k0, k_max)
    stages = [arm_stages(scenes[i], checkers[i], starts[i], goals[i],
                         iterations=int(config.refine)) for i in range(T)]
    a = anytime_times(planner, starts, goals, scenes, stages,
                      [noise[k_max][i][0] for i in range(T)], steps=fv_steps, k0=k0,
                      repeats=config.repeats)
    table = [{"method": f"{planner.name} (any-time)", "steps": fv_steps, "k0": int(k0),
              "k_max": int(k_max), **{k: v for k, v in a.items() if k != "times"}}]
    if experts_ok:
        table.append({"method": "expert", "found": len(ok_times), "calls": len(expert["times"]),
                      "median_s": e_first, "p95_s": _p95(ok_times)})
        table.append({"method": "rrt-connect", "found": sum(rrt["ok"]), "calls": len(rrt["times"]),
                      "median_s": statistics.median(rrt["times"]), "p95_s": _p95(rrt["times"])})
    for r in table:
        r["ratio_to_expert"] = (r["median_s"] / e_first if e_first and r["median_s"] else None)
    throughput = (tasks_per_second(planner, starts, goals, scenes, K=config.throughput_candidates,
                                   steps=fv_steps, batches=config.throughput, seed=config.seed)
                  if config.throughput else [])
    if experts_ok:
        rows.append({"method": "expert", "candidates": 1, "steps": None, "stage": "first valid",
                     "first_valid_s": e_first, "found": len(ok_times),
                     "calls": len(expert["times"]),
                     "median_s": statistics.median(expert["times"]), "ratio_to_expert": 1.0})
    return {
        "robot": "panda", "rows": rows, "first_valid_table": table, "throughput": throughput,
        "base": [min(config.candidates), fv_steps], "tasks": T,
        "repeats": int(config.repeats),
        "threads": int(config.threads), "refine": int(config.refine), "margin": config.margin,
        "first_valid_steps": fv_steps, "waypoints": N, "torch": torch.__version__,
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "cpu_count": os.cpu_count(), "load_average": list(os.getloadavg()),
        "parameters": int(sum(q.numel() for q in planner.net.parameters())),
    }


def markdown_bench_arm(result: dict, weights: str = "") -> str:
    """The arm benchmark as two markdown tables (latency; time to a first valid plan)."""
    ms = lambda v: "n/a" if v is None else f"{1e3 * v:.1f}"  # noqa: E731
    rows = result["rows"]
    lat = [r for r in rows if "stage" not in r]
    K0, s0 = result["base"]
    lines = [f"| Method | K | Steps | Median latency (ms) | Ratio to K = {K0}, {s0} steps |",
             "|---|---|---|---|---|"]
    for r in lat:
        ratio = "" if r["ratio_to_base"] is None else f"{r['ratio_to_base']:.2f}"
        lines.append(f"| {r['method']} | {r['candidates']} | {r['steps']} | {ms(r['median_s'])} "
                     f"| {ratio} |")
    lines += ["", "| Time to a first valid plan | K | Steps | Plan (ms) | Refine (ms) "
              "| Check (ms) | First valid (ms) | Found | Ratio to expert |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r.get("stage") != "first valid":
            continue
        ratio = "" if r["ratio_to_expert"] is None else f"{r['ratio_to_expert']:.2f}"
        if r["method"] == "expert":
            lines.append(f"| expert (RRT-Connect + shortcut + B-spline + dense re-check) | | | "
                         f"| | | {ms(r['first_valid_s'])} | {r['found']}/{r['calls']} | {ratio} "
                         f"|")
        else:
            lines.append(f"| {r['method']} | {r['candidates']} | {r['steps']} | "
                         f"{ms(r['plan_s'])} | {ms(r['refine_s'])} | {ms(r['check_s'])} | "
                         f"{ms(r['first_valid_s'])} | {r['found']}/{r['calls']} | {ratio} |")
    lines += ["", f"{result['tasks']} tasks x {result['repeats']} interleaved rounds, medians "
              f"after one warm-up call per configuration; {result['threads']} thread(s), torch "
              f"{result['torch']}, {result['cpu_count']} CPUs ({result['machine']}), load average "
              f"at the end {result['load_average'][0]:.2f}; planner {weights or 'as given'} "
              f"({result['parameters']:,} parameters). First valid = plan + joint-space refine "
              f"(up to {result['refine']} iterations) + the project's check (limits, table, "
              f"obstacles, self-collision, margin {result['margin']:g} m), median over the calls "
              f"that found a valid candidate; the expert uses the same checker."]
    return "\n".join(lines) + markdown_anytime(result)
