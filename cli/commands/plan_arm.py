"""``bf plan`` with an arm planner file: a tabletop task for its robot (the 7-DoF Panda, the
6-DoF xArm6, any described arm: ``planner.space.arm``) in joint space.

The task's ends are 7 joint angles (radians) or regions (``A``..``D``, solved by the project's
IK, :func:`bflightning.franka.ik.region_configuration`, seeded by ``--seed``). The candidates are
scored by the project's checker (:func:`bflightning.franka.metrics.evaluate`: joint limits, the
table, the obstacles and self-collision at 5 points per segment), refined in joint space by
default (:func:`bflightning.franka.refine.refine_joint`) and ranked valid first, then by
joint-space length. Written atomically into ``--out``: ``candidates.npz`` (``trajectories``
``(K, N, d)`` radians, valid first, the sampled ones alongside), ``plan.json`` and two pictures
of the best plan (pybullet TinyRenderer, no display): ``plan.png``, up to 6 frames in rows of 3,
and ``plan.gif``, every frame.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import click
import numpy as np
import torch

from bflightning.evaluation.benchmark import end_issues, load_problem
from bflightning.evaluation.first_valid import arm_stages
from bflightning.evaluation.first_valid import first_valid as plan_first
from bflightning.franka.collision import FrankaCollisionChecker
from bflightning.franka.ik import IKSolver, region_configuration
from bflightning.franka.metrics import evaluate, path_length
from bflightning.franka.motion import motion_stats
from bflightning.franka.refine import refine_joint
from bflightning.franka.render import frame_indices, render_frames
from bflightning.franka.robot import check_configuration
from bflightning.franka.scene import REGIONS, default_scene
from bflightning.scenes.franka.moveit import ARM_JOINTS
from cli.inputs import load_tabletop_scene
from cli.options import write_atomic
from cli.planning import (
    configured_planner,
    load_tasks,
    npz_bytes,
    plan_tasks,
    task_dir,
    used_settings,
)
from cli.progress import stage

__all__ = ["plan_arm", "parse_task_end", "DEFAULT_ARM_SCENE", "STRIP_FRAMES"]

#: The bundled tabletop scene (written by fixtures/make_franka_scene.py); when it is absent (an
#: installed copy without the fixtures) the same scene is built in code (``default_scene()``).
DEFAULT_ARM_SCENE = (Path(__file__).resolve().parents[2] / "fixtures" / "scenes" / "franka"
                     / "tabletop.json")
#: frames of the best plan shown in plan.png (in rows of STRIP_COLUMNS)
STRIP_FRAMES = 6
#: frames per row of plan.png
STRIP_COLUMNS = 3
#: plan.gif's frame time (milliseconds)
GIF_FRAME_MS = 120
#: below this joint-space distance (radians) a start and a goal are the same configuration
SAME_CONFIGURATION = 1e-6


def parse_task_end(text: str, option: str, dof: int, title: str):
    """``--start`` / ``--goal`` of an arm task: a region name (str) or ``dof`` joint angles
    ``(dof,)`` float array (the robot's, ``title`` naming it); a one-line ValueError naming
    ``option`` otherwise."""

    if text.replace("_", "").isalpha():
        if text not in REGIONS:
            raise ValueError(f"{option} {text}: unknown region {text!r}; regions are "
                             f"{', '.join(REGIONS)} (or give {dof} joint angles "
                             f"q1,...,q{dof})")
        return text
    try:
        q = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise ValueError(f"{option} {text!r}: not {dof} comma-separated joint angles (radians) "
                         f"nor a region A, B, C or D") from None
    if len(q) != dof:
        raise ValueError(f"{option} {text!r}: the {title} has {dof} joints, got {len(q)} value"
                         f"{'' if len(q) == 1 else 's'}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"{option} {text!r}: contains NaN or inf")
    return q


def load_scene(path):
    """The tabletop scene of ``--scene`` (the bundled one when ``path`` is None), with one-line
    errors naming the file."""

    if path is None:
        if not DEFAULT_ARM_SCENE.is_file():
            return default_scene(), "default tabletop scene"
        path = DEFAULT_ARM_SCENE
    scene = load_tabletop_scene(path, "--scene")
    return scene, str(path)


def _resolve(scene, checker, start, goal, seed):
    """World-frame ``(q_start, q_goal)`` from parsed ends; regions by IK with one generator
    seeded by ``seed`` (start first), so ``--start A --goal C --seed s`` is
    ``sample_task(scene, "A", "C", default_rng(s))``'s configurations."""

    if isinstance(start, str) and isinstance(goal, str) and start == goal:
        raise ValueError(f"--start {start} and --goal {goal} are the same region")
    rng = np.random.default_rng(seed)
    solver = None
    out = []
    for option, end in (("--start", start), ("--goal", goal)):
        if isinstance(end, str):
            solver = solver or IKSolver(checker.robot)
            try:
                q, _ = region_configuration(scene, end, rng, checker=checker, solver=solver)
            except ValueError as exc:
                raise ValueError(f"{option} {end}: {exc}") from None
        else:
            q = check_configuration(checker.robot, end, option)
            if checker.in_collision(q[None])[0]:
                raise ValueError(f"{option} {np.round(q, 4).tolist()}: the arm is in collision "
                                 f"(table, an obstacle or itself; margin {checker.margin:g} m)")
        out.append(q)
    qs, qg = out
    if np.linalg.norm(qg - qs) < SAME_CONFIGURATION:
        raise ValueError(f"start equals goal: --start and --goal are {np.linalg.norm(qg - qs):.3g}"
                         f" rad apart, less than {SAME_CONFIGURATION:g}")
    return qs, qg


def _pictures(frames: np.ndarray, idx: np.ndarray, n_waypoints: int, label: str):
    """``(png_bytes, gif_bytes)``: up to :data:`STRIP_FRAMES` frames in rows of 3, and every
    frame as an animated GIF (Pillow), each frame labelled with its waypoint."""
    from PIL import Image, ImageDraw  # optional dependency (Pillow): loaded only to draw

    images = []
    for im, i in zip(frames, idx, strict=True):
        img = Image.fromarray(im)
        draw = ImageDraw.Draw(img)
        draw.text((6, 4), f"waypoint {i + 1}/{n_waypoints}", fill=(20, 20, 20))
        draw.text((6, img.height - 14), label, fill=(20, 20, 20))
        images.append(img)
    pick = np.unique(np.linspace(0, len(images) - 1, min(STRIP_FRAMES, len(images)))
                     .round().astype(int))
    w, h = images[0].size
    cols = min(len(pick), STRIP_COLUMNS)
    rows = -(-len(pick) // cols)
    strip = Image.new("RGB", (w * cols, h * rows), (255, 255, 255))
    for j, k in enumerate(pick):
        strip.paste(images[k], ((j % cols) * w, (j // cols) * h))
    png, gif = io.BytesIO(), io.BytesIO()
    strip.save(png, format="PNG")
    images[0].save(gif, format="GIF", save_all=True, append_images=images[1:],
                   duration=GIF_FRAME_MS, loop=0)
    return png.getvalue(), gif.getvalue()


def moveit_joints() -> tuple:
    """The joint names a MoveIt request of this project carries (the Panda's)."""

    return tuple(ARM_JOINTS)


def moveit_task(scene_path, request_path, margin: float):
    """A MoveIt problem of ``bf plan --scene sceneNNNN.yaml --request requestNNNN.yaml``:
    ``(world, checker, q_start, q_goal, finger)``, the fingers at the request's opening clamped
    into the URDF's range (``finger`` says what was asked and used), the scene's allowed
    collision matrix honoured. A start or goal outside the joint limits or in collision under
    the project's model is one ``ValueError`` line naming the end, the link and the object."""

    setup = load_problem(scene_path, request_path, margin=margin)
    issues = end_issues(setup.checker, setup.start, setup.goal)
    if issues:
        raise ValueError(f"--request {request_path}: {'; '.join(issues)} (scene {scene_path}, "
                         f"margin {margin:g} m)")
    finger = {"requested": setup.finger_requested, "used": setup.finger,
              "note": setup.finger_note}
    return setup.world, setup.checker, setup.start, setup.goal, finger


def plan_arm(planner, checkpoint, *, scene_path, start, goal, steps, candidates, sigma, omega,
             time_power, seed, waypoints, margin, refine_iterations, out, frames, width, height,
             as_json, guidance, request_path=None, first_valid=False, first_k=4,
             tasks_path=None):
    """The arm's ``bf plan`` (module docstring); ``planner`` is the loaded arm planner.
    ``request_path``: a MoveIt request (with ``scene_path`` its MoveIt scene) gives the task
    (:func:`moveit_task`) instead of ``start``, ``goal`` and a tabletop scene."""

    arm = planner.space.arm  # the planner's robot: its joints, checker, pictures
    if request_path is not None and arm.joint_names != moveit_joints():
        raise ValueError(f"--request: MoveIt requests name the joints {moveit_joints()}; "
                         f"{checkpoint} plans the {arm.title}")
    if waypoints is not None and waypoints != planner.n_waypoints:
        raise ValueError(f"--waypoints {waypoints} does not match the checkpoint's "
                         f"{planner.n_waypoints} waypoints")
    finger = None
    if request_path is not None:
        scene, checker, q_start, q_goal, finger = moveit_task(scene_path, request_path,
                                                              float(margin))
        scene_name, start_end, goal_end = str(scene_path), q_start, q_goal
        if np.linalg.norm(q_goal - q_start) < SAME_CONFIGURATION:
            raise ValueError(f"--request {request_path}: start equals goal (less than "
                             f"{SAME_CONFIGURATION:g} rad apart)")
    else:
        if tasks_path is not None:  # the first task's ends; the others after the checker
            start_end, goal_end = load_tasks(tasks_path, arm.dof, regions=True)[0]
            if first_valid:
                raise ValueError("--first-valid plans one task: drop --tasks (or --first-valid)")
        else:
            start_end = parse_task_end(start, "--start", arm.dof, arm.title)
            goal_end = parse_task_end(goal, "--goal", arm.dof, arm.title)
        scene, scene_name = load_scene(scene_path)
        try:
            checker = FrankaCollisionChecker(scene, margin=float(margin), robot=arm)
        except ValueError as exc:  # e.g. an obstacle on the robot's base
            raise ValueError(f"--scene {scene_name}: {exc}") from None
        q_start, q_goal = _resolve(scene, checker, start_end, goal_end, seed)
    n = planner.n_waypoints
    eps = np.random.default_rng(seed).standard_normal((candidates, n, arm.dof))
    planner = configured_planner(checkpoint, planner, eps.shape, sigma=sigma, omega=omega,
                                 guidance=guidance, time_power=time_power)
    used = used_settings(planner, steps)
    view = dict(frames=frames, width=width, height=height)
    if first_valid:

        stages = arm_stages(scene, checker, q_start, q_goal, iterations=refine_iterations)
        rec = plan_first(planner, q_start, q_goal, scene, eps, stages, steps=used["steps"],
                         k0=min(first_k, candidates), k_max=candidates)
        x = rec.trajectory[None] if rec.found else np.repeat(q_start[None, None], n, axis=1)
        return _finish_arm(x, planner, checkpoint, scene, scene_name, checker, q_start, q_goal,
                           start_end, goal_end, used=used, seed=seed, candidates=candidates,
                           margin=margin, refine_iterations=0, out=out, view=view,
                           as_json=as_json, request_path=request_path, finger=finger, rec=rec)
    if tasks_path is None:
        x = plan_tasks(planner, [scene], q_start[None], q_goal[None], eps[None], used["steps"])
        return _finish_arm(x[0], planner, checkpoint, scene, scene_name, checker, q_start,
                           q_goal, start_end, goal_end, used=used, seed=seed,
                           candidates=candidates, margin=margin,
                           refine_iterations=refine_iterations, out=out, view=view,
                           as_json=as_json, request_path=request_path, finger=finger)
    ends = [(q_start, q_goal, start_end, goal_end)]
    for i, (s_i, g_i) in enumerate(load_tasks(tasks_path, arm.dof, regions=True)[1:], start=1):
        try:
            ends.append((*_resolve(scene, checker, s_i, g_i, seed), s_i, g_i))
        except ValueError as exc:
            raise ValueError(f"--tasks {tasks_path}: task {i}: {exc}") from None
    B = len(ends)
    starts = np.stack([e[0] for e in ends])
    goals = np.stack([e[1] for e in ends])
    # every task in one batched forward, each with --seed's noise
    x = plan_tasks(planner, [scene] * B, starts, goals, np.repeat(eps[None], B, axis=0),
                   used["steps"])
    results = []
    for i, (qs, qg, se, ge) in enumerate(ends):
        results.append(_finish_arm(x[i], planner, checkpoint, scene, scene_name, checker, qs, qg,
                                   se, ge, used=used, seed=seed, candidates=candidates,
                                   margin=margin, refine_iterations=refine_iterations,
                                   out=Path(out) / task_dir(i), view=view, as_json=None,
                                   prefix=f"{task_dir(i)}: "))
    if as_json:
        click.echo(json.dumps(results))


def _finish_arm(x, planner, checkpoint, scene, scene_name, checker, q_start, q_goal, start_end,
                goal_end, *, used, seed, candidates, margin, refine_iterations, out, view,
                as_json, request_path=None, finger=None, rec=None, prefix=""):
    """Refine, rank, draw and write one arm task's candidates ``x (K, N, d)`` into ``out``
    (``rec``: the any-time record of ``--first-valid``, ``x`` its one plan); ``as_json`` None:
    print one line and return the result."""

    frames, width, height = view["frames"], view["width"], view["height"]
    n = planner.n_waypoints
    m = evaluate(x, checker, start=q_start, goal=q_goal)
    method, label = planner.name, f"{planner.display_name} ({Path(checkpoint).name})"
    before = x_sampled = None
    if refine_iterations:
        stats = motion_stats(x, checker.robot)
        before = {"success": m.success, "valid_rate": m.valid_rate,
                  "collision_intensity": m.collision_intensity, "n_valid": m.n_valid,
                  "second_difference": float(stats.second_difference.mean())}
        x_sampled, valid_sampled = x, m.valid
        with stage(f"bf plan: refining {len(x)} candidates ({refine_iterations} iterations)",
                   len(x) * refine_iterations):
            x = refine_joint(torch.from_numpy(x)[None], [scene], iterations=refine_iterations,
                             robot=checker.robot).trajectories[0].numpy()
        m = evaluate(x, checker, start=q_start, goal=q_goal)
        method, label = f"{method}+refine", f"{label} + refine"
    order = np.lexsort((path_length(x), ~m.valid))
    x, valid = x[order], m.valid[order]
    stats = motion_stats(x, checker.robot)
    # output: the planner's candidates, ranked, then the pictures of the best (row 0)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    arrays = dict(trajectories=x, valid=valid, start=q_start, goal=q_goal)
    if x_sampled is not None:  # row i of each is the same candidate, before and after refinement
        arrays.update(refine=np.int64(refine_iterations), sampled_trajectories=x_sampled[order],
                      sampled_valid=valid_sampled[order])
    for name, end in (("start_region", start_end), ("goal_region", goal_end)):
        if isinstance(end, str):
            arrays[name] = np.array(end)
    lo, hi = checker.robot.limits
    best = np.clip(x[0], lo, hi)  # a raw sample may leave the limits: drawn at the limit
    idx = frame_indices(n, frames)
    counts = f"{m.n_valid}/{candidates} valid"
    if before is not None:
        counts += f" ({before['n_valid']}/{candidates} as sampled)"
    if rec is not None:
        keep = 1 if rec.found else 0
        arrays = {**dict(trajectories=x[:keep], valid=valid[:keep], start=q_start, goal=q_goal),
                  **{k: v for k, v in arrays.items() if k.endswith("_region")}}
        if rec.found:
            arrays["index"] = np.int64(rec.index)
            if rec.stage == "refined":
                method, label = f"{method}+refine", f"{label} + refine"
    pictures = render_frames(best, scene, frames=frames, width=width, height=height,
                             robot=checker.robot)
    shown = "best plan" if valid[0] else "no valid plan: best-ranked (invalid) candidate"
    if rec is not None:
        shown = "first valid plan" if rec.found else "no valid plan: the start held"
    png, gif = _pictures(pictures, idx, n, f"{planner.display_name}: {shown}")
    result = {
        "planner": f"checkpoint {checkpoint}", "method": method, "robot": checker.robot.name,
        "scene": scene_name, "start": q_start.tolist(), "goal": q_goal.tolist(),
        "start_region": start_end if isinstance(start_end, str) else None,
        "goal_region": goal_end if isinstance(goal_end, str) else None,
        "seed": seed, "steps": used["steps"], "sigma": used["sigma"], "omega": used["omega"],
        "time_power": used["time_power"], "candidates": candidates, "waypoints": n,
        "margin": float(margin),
        "success": m.success, "valid_rate": m.valid_rate,
        "collision_intensity": m.collision_intensity, "path_length": m.path_length,
        "diversity": m.diversity,
        "best": {"valid": bool(valid[0]), "path_length": float(stats.path_length[0]),
                 "second_difference": float(stats.second_difference[0]),
                 "ee_travel": float(stats.ee_travel[0])},
        "second_difference": float(stats.second_difference.mean()),
        "pictures": {"frames": len(idx), "width": width, "height": height},
    }
    if before is not None:
        result["refine"] = refine_iterations
        result["n_valid"] = m.n_valid
        result["before_refine"] = before
    if rec is not None:  # the one plan: what it took, no candidate set
        for key in ("valid_rate", "collision_intensity", "diversity"):
            result.pop(key)
        result.update(success=rec.found, path_length=m.path_length if rec.found else None,
                      first_valid=rec.summary())
        result["best"]["valid"] = rec.found
    if request_path is not None:
        result["request"] = str(request_path)
        result["finger"] = finger
        if finger["note"]:
            result["note"] = finger["note"]
    result = {k: None if isinstance(v, float) and v != v else v for k, v in result.items()}
    paths = [out / "candidates.npz", out / "plan.json", out / "plan.png", out / "plan.gif"]
    write_atomic(paths[0], npz_bytes(arrays))
    write_atomic(paths[1], (json.dumps(result, indent=1) + "\n").encode())
    write_atomic(paths[2], png)
    write_atomic(paths[3], gif)
    if as_json:
        click.echo(json.dumps(result))
        return
    if as_json is None:
        click.echo(f"{prefix}{m.n_valid}/{candidates} valid, wrote {out}")
        return result
    if rec is not None:
        took = (f"first valid plan: candidate {rec.index} ({rec.stage}) after {rec.sampled} "
                f"sampled, {rec.refined} refined, {rec.checked} checked in "
                f"{1e3 * rec.time_s:.1f} ms" if rec.found else
                f"no valid plan in {rec.sampled} candidates ({rec.refined} refined, "
                f"{rec.checked} checked, {1e3 * rec.time_s:.1f} ms)")
        click.echo(f"{label}, {used['steps']} steps: {took}")
        click.echo(f"wrote {', '.join(str(p) for p in paths)}")
        return
    valid_text = f"valid {m.n_valid}/{candidates} (rate {m.valid_rate:.2f})"
    if before is not None:
        valid_text = (f"valid {m.n_valid}/{candidates} after refine (up to {refine_iterations} "
                      f"iterations; {before['n_valid']}/{candidates} as sampled)")
    length = "n/a (no valid candidate)" if m.path_length != m.path_length else \
        f"{m.path_length:.2f} rad"
    click.echo(f"{label}, {used['steps']} steps: {valid_text}, mean length {length}; best plan "
               f"{stats.ee_travel[0]:.2f} m of gripper travel, second difference "
               f"{stats.second_difference[0]:.3f} rad/waypoint")
    click.echo(f"wrote {', '.join(str(p) for p in paths)}")
