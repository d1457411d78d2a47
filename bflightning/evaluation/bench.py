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

from bflightning.evaluation import rank_candidates, task_noise
from bflightning.nets import PlannerNet
from bflightning.planners import (
    DiffusionSettings,
    FlowSettings,
    GuidanceSettings,
    load,
    make_planner,
)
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
        bench`` turns it on)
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
    from bflightning.planar.collision2d import FCLChecker2D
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
    from tqdm import tqdm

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
    return {
        "rows": rows,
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
    return "\n".join(lines)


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


def arm_tasks(data, n: int):
    """The first ``n`` tasks of a Franka dataset, evaluation split (starts in B, C, D) first:
    ``(starts (T, 7), goals (T, 7), scenes)``."""
    from bflightning.scenes.franka.data import load_dataset  # the arm's dataset reader

    d = load_dataset(data)
    order = np.concatenate([np.flatnonzero(d.split == "eval"), np.flatnonzero(d.split != "eval")])
    idx = order[: int(n)]
    return (np.asarray(d.starts[idx], np.float64), np.asarray(d.goals[idx], np.float64),
            [d.scenes[int(s)] for s in d.scene_index[idx]])


def _arm_noise(seed: int, task: int, K: int, N: int):
    g = torch.Generator().manual_seed(int(seed) * 1_000_003 + int(task))
    return torch.randn(1, int(K), int(N), 7, generator=g, dtype=torch.float64)


def _first_valid_early(x, scene, checker, start, goal, refine: int):
    """Stop at the first valid candidate: check the samples ``x (1, K, N, 7)`` one at a time in
    the planner's order; when none is valid, refine them all (``refine`` iterations) and check
    the refined ones one at a time, sphere-free first. Returns ``"sampled"``, ``"refined"`` or
    None (no valid candidate)."""
    # FCL, pybullet data and the sphere model: loaded only when the arm is benched
    from bflightning.franka.metrics import evaluate
    from bflightning.franka.refine import refine_joint

    def first_ok(q, order):
        for k in order:
            if evaluate(q[k : k + 1], checker, start=start, goal=goal).valid[0]:
                return True
        return False

    q = x[0].numpy()
    if first_ok(q, range(len(q))):
        return "sampled"
    if not refine:
        return None
    r = refine_joint(x, [scene], iterations=int(refine))
    order = torch.argsort((~r.sphere_free[0]).to(torch.int8), stable=True).tolist()
    return "refined" if first_ok(r.trajectories[0].numpy(), order) else None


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
    planner : an arm Planner (``space.kind == "joint"``)
    tasks : ``(starts (T, 7), goals (T, 7), scenes)``, e.g. :func:`arm_tasks`
    config : ArmBenchConfig

    Returns
    -------
    dict with ``rows`` (planner rows ``{"method", "candidates", "steps", "median_s",
    "ratio_to_base"}``, the base being ``base`` = (smallest K, ``first_valid_steps``),
    first-valid rows with ``"first_valid_s"``, ``"found"``,
    ``"refine_s"``, ``"check_s"``, ``"ratio_to_expert"`` (all K refined and checked, as ``bf
    plan`` does) and ``"first_valid_early_s"``, ``"found_early"``, ``"from_samples"``,
    ``"ratio_early_to_expert"`` (the early-exit pipeline of :func:`_first_valid_early` on the same
    samples), and the ``"expert"`` row), and the run's settings
    """
    from tqdm import tqdm

    # FCL, pybullet data and the sphere model: loaded only when the arm is benched
    from bflightning.franka.collision import FrankaCollisionChecker
    from bflightning.franka.metrics import evaluate
    from bflightning.franka.refine import refine_joint

    if planner.space.kind != "joint":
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
    noise = {K: [_arm_noise(config.seed, i, K, N) for i in range(T)] for K in config.candidates}
    s_t = [torch.as_tensor(starts[i : i + 1]) for i in range(T)]
    g_t = [torch.as_tensor(goals[i : i + 1]) for i in range(T)]
    checkers = [FrankaCollisionChecker(sc, margin=float(config.margin)) for sc in scenes]
    experts_ok = bool(config.rrt)
    if experts_ok:
        from bflightning.scenes.franka.experts import (  # OMPL: only when the experts run
            JointExpertConfig,
            expert_trajectory,
        )

        ecfg = JointExpertConfig()
        grown = float(config.margin) + ecfg.shortcut_clearance
        shortcut = [FrankaCollisionChecker(sc, margin=grown) for sc in scenes]
    for K, s in configs:  # warm-up, untimed
        planner.plan(s_t[0], g_t[0], [scenes[0]], noise[K][0], s)
    times = {c: [] for c in configs}
    first = {c: {"refine": [], "check": [], "total": [], "found": 0, "early": [],
                 "early_found": 0, "from_samples": 0} for c in fv_configs}
    expert = {"times": [], "ok": []}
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
                    x_sampled = x
                    t1 = time.perf_counter()
                    if config.refine:
                        x = refine_joint(x, [scenes[i]], iterations=int(config.refine)).trajectories
                    t2 = time.perf_counter()
                    ok = evaluate(x[0].numpy(), checkers[i], start=starts[i], goal=goals[i]).valid
                    t3 = time.perf_counter()
                    f["refine"].append(t2 - t1)
                    f["check"].append(t3 - t2)
                    if bool(ok.any()):
                        f["found"] += 1
                        f["total"].append(t3 - t0)
                    t4 = time.perf_counter()  # the early-exit pipeline on the same samples
                    stage = _first_valid_early(x_sampled, scenes[i], checkers[i], starts[i],
                                               goals[i], int(config.refine))
                    if stage is not None:
                        f["early_found"] += 1
                        f["from_samples"] += stage == "sampled"
                        f["early"].append(t_plan + time.perf_counter() - t4)
            if experts_ok:
                seed = 1 + (int(config.seed) * 7919 + r * 104729 + i) % (2**31 - 2)
                t0 = time.perf_counter()
                traj, _ = expert_trajectory(checkers[i], shortcut[i], starts[i], goals[i], seed, N,
                                            ecfg)
                expert["times"].append(time.perf_counter() - t0)
                expert["ok"].append(traj is not None)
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
            "first_valid_early_s": statistics.median(f["early"]) if f["early"] else None,
            "found_early": int(f["early_found"]), "from_samples": int(f["from_samples"]),
            "ratio_early_to_expert": (statistics.median(f["early"]) / e_first)
            if f["early"] and e_first else None,
        })
    if experts_ok:
        rows.append({"method": "expert", "candidates": 1, "steps": None, "stage": "first valid",
                     "first_valid_s": e_first, "found": len(ok_times),
                     "calls": len(expert["times"]),
                     "median_s": statistics.median(expert["times"]), "ratio_to_expert": 1.0})
    return {
        "robot": "panda", "rows": rows, "base": [min(config.candidates), fv_steps], "tasks": T,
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
              "| Check (ms) | First valid (ms) | Found | Ratio to expert | Early exit (ms) "
              "| Found (from samples) | Early ratio to expert |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r.get("stage") != "first valid":
            continue
        ratio = "" if r["ratio_to_expert"] is None else f"{r['ratio_to_expert']:.2f}"
        if r["method"] == "expert":
            lines.append(f"| expert (RRT-Connect + shortcut + B-spline + dense re-check) | | | "
                         f"| | | {ms(r['first_valid_s'])} | {r['found']}/{r['calls']} | {ratio} "
                         f"| | | |")
        else:
            early = ("" if r["ratio_early_to_expert"] is None
                     else f"{r['ratio_early_to_expert']:.2f}")
            lines.append(f"| {r['method']} | {r['candidates']} | {r['steps']} | "
                         f"{ms(r['plan_s'])} | {ms(r['refine_s'])} | {ms(r['check_s'])} | "
                         f"{ms(r['first_valid_s'])} | {r['found']}/{r['calls']} | {ratio} | "
                         f"{ms(r['first_valid_early_s'])} | {r['found_early']}/{r['calls']} "
                         f"({r['from_samples']}) | {early} |")
    lines += ["", f"{result['tasks']} tasks x {result['repeats']} interleaved rounds, medians "
              f"after one warm-up call per configuration; {result['threads']} thread(s), torch "
              f"{result['torch']}, {result['cpu_count']} CPUs ({result['machine']}), load average "
              f"at the end {result['load_average'][0]:.2f}; planner {weights or 'as given'} "
              f"({result['parameters']:,} parameters). First valid = plan + joint-space refine "
              f"(up to {result['refine']} iterations) + the project's check (limits, table, "
              f"obstacles, self-collision, margin {result['margin']:g} m), median over the calls "
              f"that found a valid candidate; the expert uses the same checker. Early exit = "
              f"plan, then check the samples one at a time and stop at the first valid one; "
              f"when none is, refine them all and check the refined ones one at a time "
              f"(sphere-free first); (from samples) = calls whose plan was a raw sample."]
    return "\n".join(lines)
