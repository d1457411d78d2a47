"""``bf bench``: latency of every method and step count, ratios to BridgeFlow at 2 steps."""

from __future__ import annotations

import json
from pathlib import Path

import click

from cli.commands.evaluate import DEFAULT_DATA, json_safe
from cli.limits import MAX_REFINE, MAX_REPEATS, MAX_TASKS, MAX_THREADS
from cli.options import (
    CANDIDATE_LIST,
    SEED,
    STEP_LIST,
    checkpoint_specs,
    default_data,
    split_checkpoint,
)

#: the arm's tasks when --data is not given: the committed tiny Franka fixture (6 tasks)
DEFAULT_ARM_DATA = "fixtures/data/franka-tiny"
#: the arm's defaults: K, Euler steps and refinement iterations of the first valid plan
ARM_CANDIDATES, ARM_STEPS, ARM_REFINE = (4, 16, 40), (2, 10), 30


@click.command("bench")
@click.option(
    "--checkpoint",
    "checkpoints",
    multiple=True,
    help="NAME=PATH: use this checkpoint for method NAME (bridgeflow, flowmp, mpd, mpd-prior, "
    "or a new name); methods without one use a random-initialised network. An arm planner file "
    "(PATH or bridgeflow=PATH, e.g. fixtures/checkpoints/franka-small.pt) benches the arm: its "
    "latency at every K and step count and its time to a first valid plan (plan + refine + "
    "check) against the joint-space expert pipeline.",
)
@click.option(
    "--data",
    default=None,
    type=click.Path(file_okay=False),
    help=f"Dataset whose tasks are planned [default: {DEFAULT_DATA} (its training scenes); for "
         f"the arm {DEFAULT_ARM_DATA} (evaluation tasks first)].",
)
@click.option("--tasks", default=None, type=click.IntRange(min=1, max=MAX_TASKS),
              help="Tasks planned [default: 5; 6 for the arm].")
@click.option(
    "--repeats",
    default=None,
    type=click.IntRange(min=1, max=MAX_REPEATS),
    help="Interleaved rounds over every task and configuration [default: 10; 3 for the arm].",
)
@click.option("--candidates", default=None, type=CANDIDATE_LIST,
              help="K [default: 40; for the arm 4,16,40 (a list: each K is a row)].")
@click.option(
    "--threads",
    default=1,
    show_default=True,
    type=click.IntRange(min=1, max=MAX_THREADS),
    help="torch.set_num_threads.",
)
@click.option("--flow-steps", type=STEP_LIST, default=None,
              help="Euler steps of the flow planners [default: 2,3,4,5; 2,10 for the arm].")
@click.option("--diffusion-steps", type=STEP_LIST, default="5,10,15", show_default=True)
@click.option("--no-rrt", is_flag=True,
              help="Skip OMPL RRT-Connect (and the expert pipeline's time to a first valid plan).")
@click.option("--guidance", is_flag=True,
              help="Also bench bridgeflow+guide: BridgeFlow with cost guidance inside its Euler "
                   "steps (FLOW_GUIDANCE).")
@click.option("--refine", "refine_iterations", default=None,
              type=click.IntRange(min=0, max=MAX_REFINE),
              help="Refine stage of the time to a first valid plan: at most this many iterations "
                   "of trajectory optimisation (bflightning.twins.refine; the arm: "
                   "bflightning.franka.refine) between plan and rank; 0: off [default: 0; 30 for "
                   "the arm, as bf plan]. The latency columns never include it.")
@click.option("--first-valid/--no-first-valid", default=True, show_default=True,
              help="Also time the rank of each plan (time to a first valid plan) and the expert "
                   "pipeline (RRT-Connect + shortcut + B-spline) on the same tasks.")
@click.option("--batches", default="1,16,64", show_default=True, type=CANDIDATE_LIST,
              help="Tasks per forward B of the tasks-per-second rows (BridgeFlow, K = "
                   "--first-k, Planner.plan over B tasks in one call).")
@click.option("--first-k", default=4, show_default=True, type=click.IntRange(min=1, max=1000),
              help="Any-time BridgeFlow's first round (up to K; the arm: up to its largest K) "
                   "and the K of the tasks-per-second rows.")
@click.option("--seed", default=0, show_default=True, type=SEED)
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def bench(
    checkpoints,
    data,
    tasks,
    repeats,
    candidates,
    threads,
    flow_steps,
    diffusion_steps,
    no_rrt,
    guidance,
    refine_iterations,
    first_valid,
    batches,
    first_k,
    seed,
    as_json,
    quiet,
):
    """Latency of generating K candidates for one task, every method and step count, in one
    process, interleaved and warm; median, ratio to BridgeFlow at 2 steps, BridgeFlow's overhead
    over its network forwards, OMPL RRT-Connect's time to a first solution, and each planner's
    time to a first valid plan (plan + rank) against the expert pipeline's."""
    # torch and the planners: loaded when the command runs, so `bf bench --help` stays light
    from bflightning.evaluation import make_tasks
    from bflightning.evaluation.bench import BenchConfig, default_planners, markdown_bench
    from bflightning.evaluation.bench import bench as run_bench
    from bflightning.planners import FLOW_GUIDANCE
    from bflightning.scenes.planar.data import load_dataset

    ckpts = {}
    for spec in checkpoints:
        name, path = split_checkpoint(spec)
        if not name and path.endswith((".pt", ".ckpt")):  # a bare path: the bridgeflow planner
            name = "bridgeflow"
        if not name or not path:
            raise ValueError(f"--checkpoint must be NAME=PATH, got {spec!r}")
    # a bare .pt/.ckpt path is the bridgeflow planner; a name or file given twice is refused
    for name, path in checkpoint_specs(
            [s if split_checkpoint(s)[0] or not split_checkpoint(s)[1].endswith((".pt", ".ckpt"))
             else f"bridgeflow={s}" for s in checkpoints]):
        ckpts[name] = path
    arm = _arm_planner(ckpts)
    if arm is not None:
        return _bench_arm(arm, ckpts, data, tasks, repeats, candidates, threads, flow_steps,
                          no_rrt, guidance, refine_iterations, seed, as_json, quiet,
                          batches=tuple(batches), first_k=first_k)
    data = default_data(DEFAULT_DATA if data is None else data, DEFAULT_DATA)
    tasks = 5 if tasks is None else tasks
    repeats = 10 if repeats is None else repeats
    flow_steps = [2, 3, 4, 5] if flow_steps is None else flow_steps
    refine_iterations = 0 if refine_iterations is None else refine_iterations
    if candidates is None:
        candidates = 40
    elif len(candidates) != 1:
        raise ValueError(f"--candidates {','.join(map(str, candidates))}: the 2D bench takes one "
                         "K (a list is for the arm)")
    else:
        candidates = candidates[0]
    if 2 not in flow_steps:
        raise ValueError("--flow-steps must include 2 (the reference of the ratios)")
    planners, weights = default_planners(ckpts, guidance=FLOW_GUIDANCE if guidance else None)
    ts = make_tasks(load_dataset(data), "train", tasks=tasks, seed=seed)
    cfg = BenchConfig(
        candidates=candidates,
        tasks=tasks,
        repeats=repeats,
        threads=threads,
        flow_steps=tuple(flow_steps),
        diffusion_steps=tuple(diffusion_steps),
        rrt=not no_rrt,
        seed=seed,
        first_valid=first_valid,
        anytime_k0=min(first_k, candidates),
        anytime_refine=30 if refine_iterations == 0 else refine_iterations,
        throughput=tuple(batches),
        throughput_candidates=first_k,
    )
    refine = None
    if refine_iterations:
        if not first_valid:
            raise ValueError("--refine times the first valid plan: drop --no-first-valid")
        # torch and the planners: loaded when the command runs, so `bf bench --help` stays light
        from bflightning.twins.refine import refine as refine_batch

        def refine(x, start, goal, scenes):
            return refine_batch(x, scenes, iterations=refine_iterations).trajectories

    result = run_bench(planners, ts, cfg, progress=not quiet, refine=refine)
    result["weights"] = weights
    if as_json:
        click.echo(json.dumps(json_safe(result)))
    else:
        click.echo(markdown_bench(result, weights))


#: the bench's built-in method names and the planner kind each stands for
BUILTIN_METHODS = {"bridgeflow": "flow", "flowmp": "flow", "mpd": "diffusion",
                   "mpd-prior": "diffusion"}


def _arm_planner(ckpts: dict):
    """The arm planner among ``ckpts`` (name -> path), or None when every one is planar; an
    arm file beside other files is a one-line error (the arm bench takes one planner)."""

    # torch and the planners: loaded when the command runs, so `bf bench --help` stays light
    from bflightning.planners import load

    for name, path in ckpts.items():
        if not Path(path).is_file():
            raise ValueError(f"--checkpoint {name}={path}: checkpoint not found")
    found = {name: load(path, name=name) for name, path in ckpts.items()}
    for name, planner in found.items():  # a built-in name's rows are labelled by its method
        expected = BUILTIN_METHODS.get(name)
        if expected is not None and planner.method != expected:
            raise ValueError(
                f"--checkpoint {name}={ckpts[name]}: a {planner.method} planner, but {name!r} "
                f"is the bench's {expected} method (its rows would be labelled "
                f"{'DDIM' if expected == 'diffusion' else 'Euler'}); give it another name, "
                f"e.g. my-{planner.method}={ckpts[name]}")
    arms = {n: p for n, p in found.items() if p.space.arm is not None}
    if not arms:
        return None
    if len(found) > 1:
        raise ValueError(f"--checkpoint: {', '.join(arms)} is an arm planner; the arm bench "
                         f"takes exactly one planner file, got {len(found)}")
    return next(iter(arms.values()))


def _bench_arm(planner, ckpts, data, tasks, repeats, candidates, threads, flow_steps, no_rrt,
               guidance, refine_iterations, seed, as_json, quiet, *, batches=(1, 16, 64),
               first_k=None):
    # torch and the planners: loaded when the command runs, so `bf bench --help` stays light
    from bflightning.evaluation.bench import (
        ArmBenchConfig,
        arm_tasks,
        bench_arm,
        markdown_bench_arm,
    )

    if guidance:
        planner = planner.with_guidance()
    steps = ARM_STEPS if flow_steps is None else tuple(flow_steps)
    cfg = ArmBenchConfig(
        candidates=ARM_CANDIDATES if candidates is None else tuple(candidates),
        steps=steps, first_valid_steps=2 if 2 in steps else min(steps),
        refine=ARM_REFINE if refine_iterations is None else refine_iterations,
        tasks=6 if tasks is None else tasks, repeats=3 if repeats is None else repeats,
        threads=threads, rrt=not no_rrt, seed=seed, throughput=batches,
        throughput_candidates=4 if first_k is None else first_k, anytime_k0=first_k)
    ts = arm_tasks(default_data(DEFAULT_ARM_DATA if data is None else data, DEFAULT_ARM_DATA),
                   cfg.tasks)
    result = bench_arm(planner, ts, cfg, progress=not quiet)
    path = next(iter(ckpts.values()))
    result["weights"] = f"checkpoint {path}"
    if as_json:
        click.echo(json.dumps(json_safe(result)))
    else:
        click.echo(markdown_bench_arm(result, f"checkpoint {path}"))
