"""``bf plan``: plan one task on a scene."""

from __future__ import annotations

import json
import os
from pathlib import Path

import click
import numpy as np

from cli.inputs import load_scene_2d
from cli.limits import (
    MAX_CANDIDATES,
    MAX_OMEGA,
    MAX_REFINE,
    MAX_SIGMA,
    MAX_STEPS,
    MAX_TIME_POWER,
    MAX_WAYPOINTS,
)
from cli.options import POINT, SEED, TASK_END, FiniteFloat, check_output_dir, write_atomic
from cli.planning import (
    configured_planner,
    load_tasks,
    npz_bytes,
    plan_tasks,
    task_dir,
    used_settings,
)
from cli.plotting import draw_plan
from cli.progress import stage


def _point(p) -> str:
    """``(x, y)`` with plain numbers (no ``np.float64(...)`` reprs)."""
    return "(" + ", ".join(f"{float(v):g}" for v in p) + ")"


def check_task(scene, start, goal, margin):
    """One-line errors for an impossible task.

    Start and goal closer than ``bfref.canon.DEFAULT_MIN_DISTANCE`` (1e-6, absolute, the distance
    below which bfref's canonical frame is undefined) are refused as "start equals goal".
    """

    # bfref pulls SciPy: only when planning, so `bf plan --help` stays light
    from bfref.canon import DEFAULT_MIN_DISTANCE

    for name, p in (("start", start), ("goal", goal)):
        if not np.all(np.isfinite(p)):
            raise ValueError(f"--{name} {_point(p)} contains NaN or inf")
        sd = float(scene.signed_distance(np.asarray(p)))
        if sd < margin:
            where = ("outside the workspace or inside an obstacle" if sd < 0
                     else "too close to an obstacle or wall")
            raise ValueError(f"--{name} {_point(p)} is {where} (signed distance {sd:.3g} < "
                             f"margin {margin:g})")
    distance = float(np.hypot(*(np.asarray(goal) - np.asarray(start))))
    if distance < DEFAULT_MIN_DISTANCE:
        raise ValueError(f"start equals goal {_point(start)}: --start and --goal are "
                         f"{distance:.3g} apart, less than {DEFAULT_MIN_DISTANCE:g}")


def _number(x, fmt: str, what: str) -> str:
    """``x`` formatted, or ``n/a (what)`` when it is NaN (e.g. no valid candidate)."""
    return f"n/a ({what})" if x != x else format(x, fmt)


#: the files ``bf plan`` writes into ``--out``
OUTPUT_FILES = ("candidates.npz", "plan.json", "plan.png", "plan.gif")


def _check_inputs_kept(out, **inputs) -> None:
    """One line, before any work, when a file ``bf plan`` writes into ``out`` is one of its
    inputs (``inputs``: option name -> path or None), or ``out`` is an input file itself."""
    outputs = {(Path(out) / n).resolve() for n in OUTPUT_FILES}
    for option, path in inputs.items():
        if path is None:
            continue
        flag = "--" + option.replace("_", "-")
        where = Path(path).resolve()
        if where in outputs:
            raise ValueError(f"--out {out}: would overwrite the input {flag} {path}")
        if where == Path(out).resolve():
            raise ValueError(f"--out {out}: is the input {flag} {path}")


def _check_request(request_path, scene_path, start, goal, checkpoint, reference, out):
    """One-line errors, before any work, for ``--request`` with options it cannot go with."""
    if start is not None or goal is not None:
        raise ValueError(f"--request {request_path} gives the start and goal: drop "
                         f"{'--start' if start is not None else '--goal'}")
    if scene_path is None:
        raise ValueError(f"--request {request_path} needs --scene: its MoveIt planning scene "
                         "(sceneNNNN.yaml)")
    if reference or checkpoint is None:
        raise ValueError(f"--request {request_path} is planned by an arm planner: give "
                         "--checkpoint (e.g. fixtures/checkpoints/franka-long.pt)")
    for option, path in (("--request", request_path), ("--scene", scene_path)):
        if not Path(path).is_file():
            raise ValueError(f"{option} {path}: file not found")


def _check_tasks_options(tasks_path, start, goal, request_path):
    if start is not None or goal is not None:
        raise ValueError(f"--tasks {tasks_path} gives the starts and goals: drop "
                         f"{'--start' if start is not None else '--goal'}")
    if request_path is not None:
        raise ValueError(f"--tasks {tasks_path}: a MoveIt --request is one task; give one "
                         "or the other")
    if not Path(tasks_path).is_file():
        raise ValueError(f"--tasks {tasks_path}: file not found")


#: ``bf plan --refine`` default: at most this many refinement iterations (the number
#: bfref.refine.DEFAULT_ITERATIONS also uses; written here so ``bf --help`` imports no SciPy)
DEFAULT_REFINE = 30

#: ``--margin`` when not given: the point mass's radius in 2D, zero clearance on the arm (the
#: arm's benchmark margin, bflightning.evaluation.franka)
DEFAULT_MARGIN_2D = 0.01
DEFAULT_MARGIN_ARM = 0.0

#: The trained planner shipped with the project, used when --checkpoint is not given: the long run
#: of configs/pointmass2d-long.yaml (docs/training.md, "The long run"). The earlier default,
#: fixtures/checkpoints/pointmass2d-small.pt, stays as the compatibility tests' fixture.
SHIPPED_CHECKPOINT = (Path(__file__).resolve().parents[2] / "fixtures" / "checkpoints"
                      / "pointmass2d-long.pt")


@click.command("plan")
@click.option("--scene", "scene_path", default=None, type=click.Path(dir_okay=False),
              help="Scene JSON: a 2D scene (e.g. fixtures/scenes/demo.json; required in 2D) or, "
                   "for an arm planner, a tabletop scene [default for the arm: "
                   "fixtures/scenes/franka-tabletop.json].")
@click.option("--start", default=None, type=TASK_END,
              help="Start: x,y (2D, world frame); for an arm planner 7 joint angles "
                   "q1,...,q7 (radians) or a region A, B, C or D (solved by IK, seeded by "
                   "--seed). Required unless --request gives it.")
@click.option("--goal", default=None, type=TASK_END, help="Goal, written as --start.")
@click.option("--request", "request_path", default=None, type=click.Path(dir_okay=False),
              help="Arm only: a MoveIt motion plan request (requestNNNN.yaml: start_state, "
                   "goal_constraints[0].joint_constraints) planned in the MoveIt planning scene "
                   "--scene (sceneNNNN.yaml) instead of --start/--goal on a tabletop; the "
                   "fingers open as the request asks (clamped into [0, 0.04] m, noted in "
                   "plan.json).")
@click.option("--checkpoint", "checkpoint", default=None, type=click.Path(dir_okay=False),
              help="Trained planner (.pt from bf fit, or a Lightning .ckpt), 2D or arm (the file "
                   "says which). Default: the shipped fixtures/checkpoints/pointmass2d-long.pt "
                   "when it exists, else the reference planner.")
@click.option("--reference", is_flag=True,
              help="Use the reference planner (bfref's fixed analytic field, no network).")
@click.option("--steps", default=None, type=click.IntRange(min=1, max=MAX_STEPS),
              help="Euler (flow) or DDIM (diffusion) steps [default: the checkpoint's, 5 for the "
                   "reference planner].")
@click.option("--candidates", default=40, show_default=True,
              type=click.IntRange(min=1, max=MAX_CANDIDATES))
@click.option("--sigma", default=None, type=FiniteFloat(min=0, max=MAX_SIGMA),
              help="Bridge prior scale [default: the checkpoint's, 0.1 for the reference planner].")
@click.option("--omega", default=None, type=FiniteFloat(min=-MAX_OMEGA, max=MAX_OMEGA),
              help="Guidance weight (checkpoints only) [default: the checkpoint's for the step "
                   "count].")
@click.option("--time-power", default=None,
              type=FiniteFloat(min=0, min_open=True, max=MAX_TIME_POWER),
              help="Euler grid t_k = (k/steps)^p of a flow planner (1: uniform, Eq. (7)) "
                   "[default: the checkpoint's, 1 for the reference planner].")
@click.option("--seed", default=0, show_default=True, type=SEED, help="Seed of the prior noise.")
@click.option("--waypoints", default=None, type=click.IntRange(min=2, max=MAX_WAYPOINTS),
              help="Waypoints N [default: the checkpoint's, 64 for the reference planner].")
@click.option("--margin", default=None, type=FiniteFloat(min=0),
              help="Validity margin (>= 0): the point mass's radius in 2D [default: 0.01], the "
                   "arm's clearance to the table and obstacles in metres [default: 0].")
@click.option("--refine", "refine_iterations", default=DEFAULT_REFINE, show_default=True,
              type=click.IntRange(min=0, max=MAX_REFINE),
              help="Refine the candidates with at most this many iterations of trajectory "
                   "optimisation (bfref.refine, docs/method.md Sec. 8; a candidate stops once "
                   "valid); 0: the raw samples, exactly as sampled. The method becomes "
                   "'<method>+refine', the summary gives the valid count after refinement and "
                   "as sampled, plan.json keeps the planner's own metrics under "
                   "'before_refine' and candidates.npz the sampled candidates alongside.")
@click.option("--out", default="out/plan", show_default=True, type=click.Path(file_okay=False),
              help="Directory for candidates.npz, plan.json and plan.png (and plan.gif for the "
                   "arm).")
@click.option("--frames", default=16, show_default=True, type=click.IntRange(min=2, max=120),
              help="Arm only: frames of the best plan in plan.gif (plan.png shows up to 6 of "
                   "them, in rows of 3).")
@click.option("--width", default=320, show_default=True, type=click.IntRange(min=32, max=1920),
              help="Arm only: width of one rendered frame (pixels).")
@click.option("--height", default=240, show_default=True, type=click.IntRange(min=32, max=1080),
              help="Arm only: height of one rendered frame (pixels).")
@click.option("--guidance", is_flag=True,
              help="Cost guidance (collision hinge + smoothness) inside a flow planner's Euler "
                   "steps (FLOW_GUIDANCE; checkpoints only).")
@click.option("--first-valid", is_flag=True,
              help="Any-time planning (checkpoints only): sample --first-k candidates, check "
                   "them one by one, refine and check them one by one, stop at the first valid "
                   "one; only when none is, sample more (the total doubling up to --candidates). "
                   "Writes the one plan; plan.json's first_valid says how many candidates it "
                   "sampled, refined and checked and the time.")
@click.option("--first-k", default=4, show_default=True,
              type=click.IntRange(min=1, max=MAX_CANDIDATES),
              help="With --first-valid: the first round's candidates.")
@click.option("--tasks", "tasks_path", default=None, type=click.Path(dir_okay=False),
              help="A JSON list of tasks on the one --scene, [{\"start\": ..., \"goal\": ...}, "
                   "...] (each end written as --start's value: [x, y] in 2D; 7 joint angles or a "
                   "region name for the arm), planned in one batched forward, each with "
                   "--seed's noise; one output folder per task, --out/task-000, ... "
                   "(checkpoints only; instead of --start/--goal).")
@click.option("--json", "as_json", is_flag=True, help="Print the metrics as JSON.")
def plan(scene_path, start, goal, request_path, checkpoint, reference, steps, candidates, sigma,
         omega, time_power, seed, waypoints, margin, refine_iterations, out, frames, width, height,
         as_json, guidance, first_valid=False, first_k=4, tasks_path=None):
    """Plan one task with a trained planner (or the reference planner) and report metrics.

    Candidates are refined (``--refine``, default 30 iterations; ``--refine 0`` for the raw
    samples) and returned ranked: valid first, then by length. An arm planner file
    (e.g. ``--checkpoint fixtures/checkpoints/franka-small.pt``) plans a tabletop task in joint
    space and also draws the best plan's motion (plan.png: 6 frames in rows of 3; plan.gif).
    """

    # bfref pulls SciPy: only when planning, so `bf plan --help` stays light
    from bfref import fields, sampler

    ctx = click.get_current_context()
    params = {p.name: p for p in ctx.command.params}
    if tasks_path is not None:
        _check_tasks_options(tasks_path, start, goal, request_path)
    elif request_path is None:  # --start and --goal are required without a request
        for name, value in (("start", start), ("goal", goal)):
            if value is None:
                raise click.MissingParameter(ctx=ctx, param=params[name])
    check_output_dir(out, "--out")  # before any work
    _check_inputs_kept(out, scene=scene_path, request=request_path, checkpoint=checkpoint,
                       tasks=tasks_path)
    if request_path is not None:
        _check_request(request_path, scene_path, start, goal, checkpoint, reference, out)
    explicit = checkpoint is not None  # only a given file can be an arm planner
    if checkpoint is not None and not Path(checkpoint).is_file():  # before importing torch
        raise ValueError(f"--checkpoint {checkpoint}: checkpoint not found")
    if reference and checkpoint:
        raise ValueError("give either --checkpoint or --reference, not both")
    if checkpoint is None and not reference and SHIPPED_CHECKPOINT.is_file():
        checkpoint = str(SHIPPED_CHECKPOINT)
    if checkpoint is None and omega is not None:
        raise ValueError("--omega needs a trained planner (--checkpoint)")
    if checkpoint is None and guidance:
        raise ValueError("--guidance needs a trained planner (--checkpoint)")
    loaded = None
    if explicit:
        from bflightning.planners import load  # torch: only with a checkpoint

        loaded = load(checkpoint)
        if loaded.space.arm is not None:
            # the arm's path (its models, FCL, pictures): loaded only for an arm planner
            from cli.commands.plan_arm import plan_arm

            return plan_arm(loaded, checkpoint, scene_path=scene_path, start=start, goal=goal,
                            steps=steps, candidates=candidates, sigma=sigma, omega=omega,
                            time_power=time_power, seed=seed, waypoints=waypoints,
                            margin=DEFAULT_MARGIN_ARM if margin is None else margin,
                            refine_iterations=refine_iterations, out=out, frames=frames,
                            width=width, height=height, as_json=as_json, guidance=guidance,
                            request_path=request_path, first_valid=first_valid,
                            first_k=first_k, tasks_path=tasks_path)
        if request_path is not None:
            raise ValueError(f"--request: {checkpoint} is a {loaded.space.kind} planner; a MoveIt "
                             "request is planned by an arm planner")
    if tasks_path is not None:  # the first task stands for --start/--goal in the checks below
        start, goal = (",".join(str(v) for v in e) for e in load_tasks(tasks_path, 2)[0])
    start = POINT.convert(start, params["start"], ctx)  # click's wording for a bad x,y
    goal = POINT.convert(goal, params["goal"], ctx)
    if scene_path is None:
        raise click.MissingParameter(ctx=ctx, param=params["scene_path"])
    margin = DEFAULT_MARGIN_2D if margin is None else margin
    waypoints = 64 if waypoints is None else waypoints
    scene = load_scene_2d(scene_path, "--scene")
    start, goal = np.asarray(start), np.asarray(goal)
    check_task(scene, start, goal, margin)
    if tasks_path is not None:
        if first_valid:
            raise ValueError("--first-valid plans one task: drop --tasks (or --first-valid)")
        if checkpoint is None:
            raise ValueError("--tasks needs a trained planner (--checkpoint)")
        ends = load_tasks(tasks_path, 2)
        for i, (s_i, g_i) in enumerate(ends):
            try:
                check_task(scene, s_i, g_i, margin)
            except ValueError as exc:
                raise ValueError(f"--tasks {tasks_path}: task {i}: {exc}") from None
    eps = np.random.default_rng(seed).standard_normal((candidates, waypoints, 2))
    if checkpoint is None:
        if first_valid:
            raise ValueError("--first-valid needs a trained planner (--checkpoint)")
        steps = 5 if steps is None else steps
        sigma = 0.1 if sigma is None else sigma
        time_power = 1.0 if time_power is None else time_power
        x = sampler.plan(fields.repulsion_field(), start, goal, eps, sigma=sigma, steps=steps,
                         scene=scene, time_power=time_power)
        name, label = "reference (repulsion field)", "reference planner"
        method = "reference"
        settings = {"steps": steps, "sigma": sigma, "omega": omega, "time_power": time_power}
        return _finish_2d(x, scene, start, goal, out, name=name, label=label, method=method,
                          settings=settings, candidates=candidates, margin=margin,
                          refine_iterations=refine_iterations, as_json=as_json)
    planner = configured_planner(checkpoint, loaded, eps.shape, sigma=sigma, omega=omega,
                                 guidance=guidance, time_power=time_power)
    used = used_settings(planner, steps)
    name = f"checkpoint {checkpoint}"
    label = f"{planner.display_name} ({Path(checkpoint).name})"
    common = dict(name=name, label=label, method=planner.name, settings=used,
                  candidates=candidates, margin=margin, refine_iterations=refine_iterations)
    if first_valid:
        # torch and the planners: only with a checkpoint
        from bflightning.evaluation.first_valid import first_valid as plan_first
        from bflightning.evaluation.first_valid import planar_stages

        stages = planar_stages(scene, start, goal, margin=margin, iterations=refine_iterations)
        rec = plan_first(planner, start, goal, scene, eps, stages, steps=used["steps"],
                         k0=min(first_k, candidates), k_max=candidates)
        return _finish_first_valid_2d(rec, scene, start, goal, out, as_json=as_json,
                                      n_waypoints=waypoints, **common)
    if tasks_path is None:
        x = plan_tasks(planner, [scene], start[None], goal[None], eps[None], used["steps"])[0]
        return _finish_2d(x, scene, start, goal, out, as_json=as_json, **common)
    B = len(ends)
    starts = np.stack([e[0] for e in ends])
    goals = np.stack([e[1] for e in ends])
    x = plan_tasks(planner, [scene] * B, starts, goals, np.repeat(eps[None], B, axis=0),
                   used["steps"])  # every task in one batched forward, each with --seed's noise
    results = []
    for i in range(B):
        results.append(_finish_2d(x[i], scene, starts[i], goals[i], Path(out) / task_dir(i),
                                  as_json=None, prefix=f"{task_dir(i)}: ", **common))
    if as_json:
        click.echo(json.dumps(results))


def _finish_first_valid_2d(rec, scene, start, goal, out, *, name, label, method, settings,
                           candidates, margin, refine_iterations, as_json, n_waypoints):
    """``bf plan --first-valid``'s files: the one plan (none when no candidate was valid)."""

    # bfref pulls SciPy: only when planning, so `bf plan --help` stays light
    from bfref import metrics

    x = rec.trajectory[None] if rec.found else np.zeros((0, n_waypoints, 2))
    valid = np.ones(len(x), bool)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    arrays = dict(trajectories=x, valid=valid, start=start, goal=goal)
    if rec.found:
        arrays["index"] = np.int64(rec.index)
    write_atomic(out / "candidates.npz", npz_bytes(arrays))
    if refine_iterations and rec.stage == "refined":
        method, label = f"{method}+refine", f"{label} + refine"
    length = float(metrics.path_length(x)[0]) if rec.found else None
    result = {
        "planner": name, "method": method, "steps": settings["steps"],
        "sigma": settings["sigma"], "omega": settings["omega"],
        "time_power": settings["time_power"], "candidates": candidates,
        "refine": refine_iterations, "success": rec.found, "path_length": length,
        "first_valid": rec.summary(),
    }
    write_atomic(out / "plan.json", (json.dumps(result, indent=1) + "\n").encode())
    took = (f"first valid plan: candidate {rec.index} ({rec.stage}) after {rec.sampled} sampled, "
            f"{rec.refined} refined, {rec.checked} checked in {1e3 * rec.time_s:.1f} ms"
            if rec.found else f"no valid plan in {rec.sampled} candidates "
            f"({rec.refined} refined, {rec.checked} checked, {1e3 * rec.time_s:.1f} ms)")
    png = out / "plan.png"
    partial = draw_plan(out / f".plan.partial-{os.getpid()}.png", scene, x, valid, start, goal,
                        title=f"{label}, {settings['steps']} steps: {took}")
    os.replace(partial, png)
    if as_json:
        click.echo(json.dumps(result))
        return
    click.echo(f"{label}: {took}" + (f", length {length:.3f}" if rec.found else ""))
    click.echo(f"wrote {out / 'candidates.npz'}, {out / 'plan.json'}, {png}")


def _finish_2d(x, scene, start, goal, out, *, name, label, method, settings, candidates, margin,
               refine_iterations, as_json, prefix=""):
    """Refine, rank and write one task's candidates ``x (K, N, 2)`` into ``out``; print the
    summary (``as_json`` None: print the summary line only, return the result)."""

    # bfref pulls SciPy: only when planning, so `bf plan --help` stays light
    from bfref import metrics
    from bfref.refine import refine

    steps, sigma, omega = settings["steps"], settings["sigma"], settings["omega"]
    time_power = settings["time_power"]
    m = metrics.evaluate(x, scene, margin=margin, start=start, goal=goal)
    before = x_sampled = None
    if refine_iterations:
        before = {"success": m.success, "valid_rate": m.valid_rate,
                  "collision_intensity": m.collision_intensity, "n_valid": m.n_valid}
        x_sampled, valid_sampled = x, m.valid
        with stage(f"bf plan: refining {len(x)} candidates ({refine_iterations} iterations)",
                   len(x) * refine_iterations):
            x = refine(x, scene, iterations=refine_iterations, margin=margin).trajectories
        m = metrics.evaluate(x, scene, margin=margin, start=start, goal=goal)
        method, label = f"{method}+refine", f"{label} + refine"
    order = np.lexsort((metrics.path_length(x), ~m.valid))
    x, valid = x[order], m.valid[order]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    arrays = dict(trajectories=x, valid=valid, start=start, goal=goal)
    if x_sampled is not None:  # row i of each is the same candidate, before and after refinement
        arrays.update(refine=np.int64(refine_iterations), sampled_trajectories=x_sampled[order],
                      sampled_valid=valid_sampled[order])
    write_atomic(out / "candidates.npz", npz_bytes(arrays))
    result = {
        "planner": name, "method": method, "steps": steps, "sigma": sigma, "omega": omega,
        "time_power": time_power, "candidates": candidates,
        "success": m.success, "valid_rate": m.valid_rate,
        "collision_intensity": m.collision_intensity, "path_length": m.path_length,
        "diversity": m.diversity,
    }
    if before is not None:
        result["refine"] = refine_iterations
        result["n_valid"] = m.n_valid
        result["before_refine"] = before
    # NaN (no valid candidate, fewer than two for diversity) is null: plan.json stays JSON
    result = {k: None if isinstance(v, float) and v != v else v for k, v in result.items()}
    write_atomic(out / "plan.json", (json.dumps(result, indent=1) + "\n").encode())
    counts = f"{m.n_valid}/{candidates} valid"
    if before is not None:
        counts += f" ({before['n_valid']}/{candidates} as sampled)"
    png = out / "plan.png"
    partial = draw_plan(out / f".plan.partial-{os.getpid()}.png", scene, x, valid, start, goal,
                        title=f"{label}, {steps} steps: {counts}")
    os.replace(partial, png)  # atomic: a reader never sees half a picture
    if as_json:
        click.echo(json.dumps(result))
    elif as_json is None:
        click.echo(f"{prefix}{m.n_valid}/{candidates} valid, wrote {out}")
        return result
    else:
        valid_text = f"valid {m.n_valid}/{candidates} (rate {m.valid_rate:.2f})"
        if before is not None:
            valid_text = (f"valid {m.n_valid}/{candidates} after refine (up to "
                          f"{refine_iterations} iterations; {before['n_valid']}/{candidates} "
                          f"as sampled)")
        click.echo(f"{label}: {valid_text}, "
                   f"collision intensity {m.collision_intensity:.2f}%, "
                   f"mean length {_number(m.path_length, '.3f', 'no valid candidate')}, "
                   f"diversity {_number(m.diversity, '.4f', 'fewer than 2 valid')}")
        click.echo(f"wrote {out / 'candidates.npz'}, {out / 'plan.json'}, {png}")
