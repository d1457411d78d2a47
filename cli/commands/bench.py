"""``bf bench``: latency of every method and step count, ratios to BridgeFlow at 2 steps."""

from __future__ import annotations

import json

import click

from cli.commands.evaluate import DEFAULT_DATA, json_safe
from cli.options import INT_LIST, SEED


@click.command("bench")
@click.option(
    "--checkpoint",
    "checkpoints",
    multiple=True,
    help="NAME=PATH: use this checkpoint for method NAME (bridgeflow, flowmp, mpd, mpd-prior, "
    "or a new name); methods without one use a random-initialised network.",
)
@click.option(
    "--data",
    default=DEFAULT_DATA,
    show_default=True,
    type=click.Path(file_okay=False),
    help="Dataset whose training-scene tasks are planned.",
)
@click.option("--tasks", default=5, show_default=True, type=click.IntRange(min=1))
@click.option(
    "--repeats",
    default=10,
    show_default=True,
    type=click.IntRange(min=1),
    help="Interleaved rounds over every task and configuration.",
)
@click.option("--candidates", default=40, show_default=True, type=click.IntRange(min=1))
@click.option(
    "--threads",
    default=1,
    show_default=True,
    type=click.IntRange(min=1),
    help="torch.set_num_threads.",
)
@click.option("--flow-steps", type=INT_LIST, default="2,3,4,5", show_default=True)
@click.option("--diffusion-steps", type=INT_LIST, default="5,10,15", show_default=True)
@click.option("--no-rrt", is_flag=True,
              help="Skip OMPL RRT-Connect (and the expert pipeline's time to a first valid plan).")
@click.option("--guidance", is_flag=True,
              help="Also bench bridgeflow+guide: BridgeFlow with cost guidance inside its Euler "
                   "steps (FLOW_GUIDANCE).")
@click.option("--refine", "refine_iterations", default=0, show_default=True,
              type=click.IntRange(min=0),
              help="Refine stage of the time to a first valid plan: at most this many iterations "
                   "of trajectory optimisation (bflightning.refine) between plan and rank; 0: off. "
                   "The latency columns never include it.")
@click.option("--first-valid/--no-first-valid", default=True, show_default=True,
              help="Also time the rank of each plan (time to a first valid plan) and the expert "
                   "pipeline (RRT-Connect + shortcut + B-spline) on the same tasks.")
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
    seed,
    as_json,
    quiet,
):
    """Latency of generating K candidates for one task, every method and step count, in one
    process, interleaved and warm; median, ratio to BridgeFlow at 2 steps, BridgeFlow's overhead
    over its network forwards, OMPL RRT-Connect's time to a first solution, and each planner's
    time to a first valid plan (plan + rank) against the expert pipeline's."""
    from bflightning.bench import BenchConfig, default_planners, markdown_bench
    from bflightning.bench import bench as run_bench
    from bflightning.evaluation import make_tasks
    from bflightning.planners import FLOW_GUIDANCE
    from bflightning.scenes.planar.data import load_dataset

    ckpts = {}
    for spec in checkpoints:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            raise ValueError(f"--checkpoint must be NAME=PATH, got {spec!r}")
        ckpts[name] = path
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
    )
    refine = None
    if refine_iterations:
        if not first_valid:
            raise ValueError("--refine times the first valid plan: drop --no-first-valid")
        from bflightning.refine import refine as refine_batch

        def refine(x, start, goal, scenes):
            return refine_batch(x, scenes, iterations=refine_iterations).trajectories

    result = run_bench(planners, ts, cfg, progress=not quiet, refine=refine)
    result["weights"] = weights
    if as_json:
        click.echo(json.dumps(json_safe(result)))
    else:
        click.echo(markdown_bench(result, weights))
