"""``bf evaluate``: the paper's metrics of trained planners on dataset tasks."""

from __future__ import annotations

import json
import math
from pathlib import Path

import click

from cli.inputs import read_json_input
from cli.limits import (
    MAX_BOOTSTRAP,
    MAX_BOOTSTRAP_BYTES,
    MAX_CANDIDATES,
    MAX_OMEGA,
    MAX_REFINE,
    MAX_SIGMA,
    MAX_TASKS,
    MAX_THREADS,
    MAX_TIME_POWER,
    MAX_TRANSLATION,
)
from cli.options import (
    SEED,
    STEP_LIST,
    FiniteFloat,
    check_output_file,
    checkpoint_specs,
    default_data,
)
from cli.plotting import draw_flow_steps

DEFAULT_DATA = "fixtures/data/pointmass2d-tiny"
#: step counts evaluated when --steps is not given, per planner method
DEFAULT_STEPS = {"flow": [2, 3, 4, 5], "diffusion": [5, 10, 15]}


def json_safe(obj):
    """Rows with NaN/inf floats (undefined length or diversity) replaced by None (JSON null)."""

    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


FRANKA_SPLITS = {"train": "in-dist", "unseen": "unseen", "seen": "seen"}



def _distinct_names(names) -> None:
    """Refuse two planners whose rows would carry the same name (two unnamed files of one
    method): one line asking to name them."""
    names = list(names)
    twice = [n for n in dict.fromkeys(names) if names.count(n) > 1]
    if twice:
        raise ValueError(f"--checkpoint: {names.count(twice[0])} planners are named "
                         f"{twice[0]!r}; name each file, NAME=PATH")


def _check_robot(planner, path, arm: bool, data):
    """``planner``, or a one-line ``ValueError`` when it is an arm planner and the dataset is not
    an arm's (or the other way round)."""
    if (planner.space.arm is not None) != arm:
        raise ValueError(f"--checkpoint {path}: {planner.space.robot_title} planner, but "
                         f"--data {data} is {'an arm' if arm else 'a 2D (PointMass2D)'} dataset")
    return planner


def check_bootstrap_memory(n_boot: int, n_tasks: int) -> None:
    """Refuse, before any planning, a ``--bootstrap`` whose intervals over ``n_tasks`` tasks
    would need more than :data:`cli.limits.MAX_BOOTSTRAP_BYTES` (16 bytes per resample and
    task: the resampled indices and values, drawn at once)."""
    need = 16 * int(n_boot) * int(n_tasks)
    if need > MAX_BOOTSTRAP_BYTES:
        raise ValueError(
            f"--bootstrap {n_boot}: the intervals over {n_tasks:,} tasks would need "
            f"{need / 2**30:.1f} GiB, over the limit of {MAX_BOOTSTRAP_BYTES / 2**30:g} GiB; "
            f"lower --bootstrap or --tasks")


def _is_franka(data) -> bool:

    manifest = Path(data) / "manifest.json"
    try:
        fmt = read_json_input(manifest, "dataset manifest").get("format", "")
    except (OSError, ValueError, AttributeError):
        return False  # load_dataset reports a missing or corrupt manifest with its own message
    return str(fmt).startswith("bridgeflow-franka")


def _check_flow_changes(flow_changes: dict, planners) -> None:
    """One line unless some planner is a flow when flow-only settings (``--time-power``,
    ``--sigma``) are given: they are refused, never dropped."""
    if flow_changes and not any(p.method == "flow" for p in planners):
        flags = ", ".join("--" + k.replace("_", "-") for k in flow_changes)
        raise ValueError(f"{flags}: settings of flow planners (the Euler grid, the bridge "
                         "prior); no checkpoint is one")


def _evaluate_franka(checkpoints, data, split_list, steps, candidates, seed, n_boot, as_json,
                     refine_iterations=0, changes=None, flow_changes=None, tasks=None,
                     progress=True):
    """The Franka rows (:mod:`bflightning.evaluation.franka`): the experts' row and each
    planner's, with valid rate, success and collision intensity (95% bootstrap intervals),
    length, diversity, smoothness and the median time per task, in joint space (joint-limit
    violations invalid). ``changes``: settings overrides of every planner (``omega``);
    ``flow_changes``: of the flow planners only (``time_power``, ``sigma``); ``tasks``: at most
    this many tasks per split (seeded by ``seed``)."""
    # torch, FCL and the arm's models: only when an arm dataset is evaluated
    from bflightning.evaluation.franka import (
        SMOOTHNESS_KEYS,
        evaluate_table,
        markdown,
        split_source,
        task_sets,
    )
    from bflightning.planners import load

    bad = [s for s in split_list if s not in FRANKA_SPLITS]
    if bad or not split_list:
        raise ValueError(f"--split on a Franka dataset must be a comma-separated subset of "
                         f"{', '.join(FRANKA_SPLITS)}, got {','.join(split_list)!r}")
    planners = []
    for name, path in checkpoint_specs(checkpoints):
        planner = load(path)
        _check_robot(planner, path, True, data)
        kw = {**(changes or {}), **((flow_changes or {}) if planner.method == "flow" else {})}
        planners.append((name, planner.with_settings(**kw) if kw else planner,
                         list(steps or [2, 10])))
    _distinct_names(n or p.name for n, p, _ in planners)
    _check_flow_changes(flow_changes, [p for _, p, _ in planners])
    loaded = [p for _, p, _ in planners]
    every = task_sets(data, seen="seen" in split_list, planners=loaded, tasks=tasks,
                      subset_seed=seed)
    source = split_source(data, planners=loaded)
    sets = {FRANKA_SPLITS[s]: every[FRANKA_SPLITS[s]] for s in split_list}
    check_bootstrap_memory(n_boot, max((len(v) for v in sets.values()), default=0))
    table = evaluate_table(planners, data, candidates=candidates, seed=seed, n_boot=n_boot,
                           sets=sets, refine_iterations=refine_iterations, experts=True,
                           progress=progress)
    rows = [{"method": r["method"], "steps": r["steps"],
             "split": next(k for k, v in FRANKA_SPLITS.items() if v == r["set"]),
             "success_rate": 100.0 * r["success"], "valid_rate": 100.0 * r["valid_rate"],
             "collision_intensity": r["collision_intensity"],
             "path_length": r["path_length"], "diversity": r["diversity"],
             **{k: r[k] for k in SMOOTHNESS_KEYS},
             "success_rate_ci": [100.0 * v for v in r["success_ci"]],
             "valid_rate_ci": [100.0 * v for v in r["valid_rate_ci"]],
             "collision_intensity_ci": r["collision_intensity_ci"],
             "time_s": r["time_ms_median"] / 1e3, "tasks": r["tasks"],
             **({"in_dist": source} if r["set"] == "in-dist" else {})} for r in table]
    if as_json:
        click.echo(json.dumps(json_safe(rows)))
    else:
        click.echo(markdown(table))
        click.echo(f"\n{candidates} candidates per task; data {data}; seed {seed}; in-dist = "
                   f"held-out region-A tasks ({source}), unseen = tasks from B, C, D; "
                   "expert = the dataset's experts of the same tasks; length / expert: median "
                   "over valid candidates of joint-space length / the task's mean expert length; "
                   "2nd diff, jerk: mean |second|, |third difference| per waypoint; "
                   "intervals: 95% percentile bootstrap over tasks.")


@click.command("evaluate")
@click.option(
    "--checkpoint",
    "checkpoints",
    required=True,
    multiple=True,
    help="Planner checkpoint (.pt export or Lightning .ckpt); repeat for several methods. "
    "NAME=PATH sets the method's name in the table.",
)
@click.option(
    "--data",
    default=DEFAULT_DATA,
    show_default=True,
    type=click.Path(file_okay=False),
    help="Dataset directory (manifest.json + shards).",
)
@click.option(
    "--split",
    "splits",
    default="train",
    show_default=True,
    help="Comma-separated splits: train (training scenes), unseen (unseen scenes), "
    "se2 (training tasks under random seeded SE(2) motions). On a Franka dataset: train "
    "(held-out region-A tasks), unseen (tasks from regions B, C, D), seen (the A training tasks).",
)
@click.option(
    "--steps",
    type=STEP_LIST,
    default=None,
    help="Comma-separated step counts [default: 2,3,4,5 for flows, 5,10,15 for diffusion].",
)
@click.option(
    "--candidates",
    default=40,
    show_default=True,
    type=click.IntRange(min=1, max=MAX_CANDIDATES),
    help="Candidates K per task.",
)
@click.option(
    "--tasks",
    default=None,
    type=click.IntRange(min=1, max=MAX_TASKS),
    help="Tasks per split, a random subset seeded by --seed [default: every task of the split]. "
    "On a Franka dataset the sets themselves never depend on --seed: in-dist is the dataset's "
    "heldout tasks (or the planner file's recorded held-out tasks).",
)
@click.option(
    "--omega", default=None, type=FiniteFloat(min=-MAX_OMEGA, max=MAX_OMEGA),
    help="Guidance weight, for every step count [default: the checkpoint's, per step count].",
)
@click.option(
    "--time-power",
    default=None,
    type=FiniteFloat(min=0, min_open=True, max=MAX_TIME_POWER),
    help="Euler grid t_k = (k/steps)^p of the flow planners (1: uniform, Eq. (7)) [default: the "
    "checkpoint's].",
)
@click.option(
    "--sigma",
    default=None,
    type=FiniteFloat(min=0, min_open=True, max=MAX_SIGMA),
    help="Scale of the flow planners' bridge prior (its width; narrower: fewer collisions, less "
    "diversity) [default: the checkpoint's].",
)
@click.option(
    "--seed",
    default=0,
    show_default=True,
    type=SEED,
    help="Seeds the task subset (--tasks), the SE(2) motions, the noise and the bootstrap.",
)
@click.option(
    "--max-translation",
    default=1.0,
    show_default=True,
    type=FiniteFloat(min=0, max=MAX_TRANSLATION),
    help="Half-side of the translation square of the se2 split (world units).",
)
@click.option(
    "--bootstrap",
    "n_boot",
    default=1000,
    show_default=True,
    type=click.IntRange(min=1, max=MAX_BOOTSTRAP),
    help="Bootstrap resamples of the 95% intervals.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the rows as a JSON list.")
@click.option(
    "--figure",
    default=None,
    type=click.Path(dir_okay=False),
    help="Write the paper's Fig. 3 (each Euler step, world and canonical frame) for the "
    "first task of the first split, with the first checkpoint, as PNG.",
)
@click.option(
    "--threads",
    default=1,
    show_default=True,
    type=click.IntRange(min=1, max=MAX_THREADS),
    help="torch.set_num_threads for planning (fixed, so times are comparable).",
)
@click.option(
    "--repair",
    "repair_steps",
    default=0,
    show_default=True,
    type=click.IntRange(min=0, max=MAX_REFINE),
    help="Deprecated alias of --refine N (prints a one-line notice on stderr).",
)
@click.option(
    "--refine",
    "refine_iterations",
    default=0,
    show_default=True,
    type=click.IntRange(min=0, max=MAX_REFINE),
    help="Also report '<method>+refine' rows: the same candidates after at most this many "
    "iterations of trajectory optimisation (bflightning.twins.refine, docs/method.md Sec. 8; "
    "0: off). "
    "The pure planner's rows are unchanged.",
)
@click.option(
    "--unguided",
    "unguided",
    multiple=True,
    metavar="NAME",
    help="Plan the diffusion checkpoint named NAME without cost guidance (e.g. "
    "--checkpoint mpd=P --checkpoint mpd-prior=P --unguided mpd-prior: MPD Prior is the MPD model "
    "sampled without guidance). Repeatable.",
)
@click.option(
    "--guidance",
    is_flag=True,
    help="Also report '<method>+guide' rows for every flow checkpoint: cost guidance (collision "
    "hinge + smoothness) inside its Euler steps, FLOW_GUIDANCE. The pure planner's rows are "
    "unchanged.",
)
@click.option("--quiet", is_flag=True, help="No progress bar.")
def evaluate(
    checkpoints,
    data,
    splits,
    steps,
    candidates,
    tasks,
    omega,
    time_power,
    sigma,
    seed,
    max_translation,
    n_boot,
    as_json,
    figure,
    threads,
    repair_steps,
    refine_iterations,
    unguided,
    guidance,
    quiet,
):
    """Success rate, valid rate, collision intensity, length, diversity and time of each
    checkpoint at each step count, with 95% bootstrap intervals, as a markdown table or JSON.
    On a Franka dataset also smoothness (length relative to the experts', end-effector length,
    second difference, jerk) and an 'expert' row of the dataset's experts."""
    # torch and the planners: only when the command runs (`bf evaluate --help` stays light)
    import torch

    from bflightning.evaluation import (
        SPLITS,
        evaluate_planner,
        make_tasks,
        markdown_table,
    )
    from bflightning.evaluation.figure import flow_steps
    from bflightning.planners import load
    from bflightning.scenes.planar.data import load_dataset

    data = default_data(data, DEFAULT_DATA)
    if figure:
        check_output_file(figure, "--figure")  # before any planning: a bad path loses no work
    if repair_steps:
        if refine_iterations and refine_iterations != repair_steps:
            raise ValueError(f"--repair {repair_steps} and --refine {refine_iterations} disagree: "
                             "--repair is an alias of --refine, give one")
        click.echo(f"bf: notice: --repair is replaced by --refine; running --refine {repair_steps}",
                   err=True)
        refine_iterations = repair_steps
    torch.set_num_threads(threads)
    flow_changes = {k: v for k, v in (("time_power", time_power), ("sigma", sigma))
                    if v is not None}
    items = [s.strip() for s in splits.split(",")]
    if any(not s for s in items):
        raise ValueError(f"--split {splits!r}: has an empty item")
    twice = [s for s in dict.fromkeys(items) if items.count(s) > 1]
    if twice:
        raise ValueError(f"--split {splits!r}: gives {twice[0]!r} twice")
    split_list = items
    if _is_franka(data):
        if guidance:
            raise ValueError("--guidance is not available on a Franka dataset yet (2D only)")
        for flag, given in (("--unguided", unguided), ("--figure", figure)):
            if given:
                raise ValueError(f"{flag} is not available on a Franka dataset (2D only)")
        _evaluate_franka(checkpoints, data, split_list, steps, candidates, seed, n_boot, as_json,
                         refine_iterations,
                         changes={} if omega is None else {"omega": omega},
                         flow_changes=flow_changes, tasks=tasks, progress=not quiet)
        return
    bad = [s for s in split_list if s not in SPLITS]
    if bad or not split_list:
        raise ValueError(
            f"--split must be a comma-separated subset of {', '.join(SPLITS)}, got {splits!r}"
        )
    planners = []
    for name, path in checkpoint_specs(checkpoints):
        planners.append(_check_robot(load(path, name=name or None), path, False, data))
    _distinct_names(p.name for p in planners)
    for name in unguided:
        if not any(p.name == name and p.method == "diffusion" for p in planners):
            raise ValueError(f"--unguided {name}: no diffusion checkpoint is named {name!r}")
        planners = [p.with_settings(guidance=None) if p.name == name else p for p in planners]
    if guidance:  # each flow planner a second time, guided, right after it
        planners = [q for p in planners
                    for q in ((p, p.with_guidance()) if p.method == "flow" else (p,))]
    dataset = load_dataset(data)
    task_sets = {
        s: make_tasks(dataset, s, tasks=tasks, seed=seed, max_translation=max_translation)
        for s in split_list
    }
    check_bootstrap_memory(n_boot, max((len(ts.starts) for ts in task_sets.values()),
                                       default=0))
    rows = []
    _check_flow_changes(flow_changes, planners)
    for planner in planners:
        st = steps or DEFAULT_STEPS[planner.method]
        kw = {} if omega is None else {"omega": omega}
        if planner.method == "flow":
            kw.update(flow_changes)
        for s in split_list:
            rows += evaluate_planner(
                planner,
                task_sets[s],
                steps=st,
                candidates=candidates,
                seed=seed,
                n_boot=n_boot,
                progress=not quiet,
                planner_kwargs=kw,
                refine_iterations=refine_iterations,
            )
    if figure:
        first = planners[0]
        ts = task_sets[split_list[0]]
        fs = flow_steps(
            first,
            ts.scenes[0],
            ts.starts[0],
            ts.goals[0],
            steps=max(steps or [5]),
            candidates=candidates,
            seed=seed,
        )
        png = draw_flow_steps(figure, fs)
        click.echo(f"wrote {png}", err=True)
    if as_json:
        click.echo(json.dumps(json_safe(rows)))
    else:
        click.echo(markdown_table(rows))
        n_sc = {r["split"]: r["scenes"] for r in rows}
        click.echo(
            f"\n{candidates} candidates per task; tasks per split: "
            + ", ".join(
                f"{s} {task_sets[s].starts.shape[0]} on {n_sc.get(s, '?')} scenes"
                for s in split_list
            )
            + f"; data {data}; seed {seed}; intervals: 95% percentile bootstrap over tasks."
        )
