"""Planning helpers shared by ``bf plan``'s 2D and arm paths (cli/commands/plan.py and
plan_arm.py): one planner call for any planner file, and the bytes of an ``.npz`` for an atomic
write."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from cli.progress import stage

__all__ = ["plan_with_checkpoint", "plan_tasks", "configured_planner", "used_settings",
           "npz_bytes"]


def npz_bytes(arrays: dict) -> bytes:
    """``arrays`` as the bytes of an ``.npz`` file (``np.savez``), for an atomic write."""

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def configured_planner(path, planner, eps_shape, *, sigma, omega, guidance=False,
                       time_power=None):
    """The planner of ``path`` (``planner``: already loaded, else loaded) with ``bf plan``'s
    options applied, checked against the noise's shape ``(..., N, d)``; one-line errors."""
    # torch and the planners: only when a planner file is planned (not the reference planner)
    from bflightning.planners import load

    planner = load(path) if planner is None else planner
    if eps_shape[-1] != planner.d:
        raise ValueError(f"{path} is a {planner.space.kind} planner (d = {planner.d}); the task "
                         f"has d = {eps_shape[-1]}")
    if eps_shape[-2] != planner.n_waypoints:
        raise ValueError(f"--waypoints {eps_shape[-2]} does not match the checkpoint's "
                         f"{planner.n_waypoints} waypoints")
    changes = {} if omega is None else {"omega": omega}
    if sigma is not None:
        if planner.method != "flow":
            raise ValueError(f"--sigma: {path} is a {planner.name} ({planner.method}) planner "
                             "without a prior scale")
        changes["sigma"] = sigma
    if time_power is not None:
        if planner.method != "flow":
            raise ValueError(f"--time-power: {path} is a {planner.name} ({planner.method}) "
                             "planner; its steps are DDIM steps, not an Euler grid")
        changes["time_power"] = time_power
    planner = planner.with_settings(**changes)
    if guidance:
        if planner.method != "flow":
            raise ValueError(f"--guidance: {path} is a {planner.name} ({planner.method}) planner; "
                             "its own settings say whether it is cost-guided")
        planner = planner.with_guidance()
    return planner


def used_settings(planner, steps) -> dict:
    """The steps, sigma, omega and time_power a plan at ``steps`` (None: the planner's) ran
    with (sigma and time_power None for diffusion)."""
    s = planner.settings
    steps = s.steps if steps is None else int(steps)
    omega = s.omega_at(steps) if planner.method == "flow" else s.omega  # a flow's step_omega
    return {"steps": steps, "sigma": getattr(s, "sigma", None), "omega": omega,
            "time_power": getattr(s, "time_power", None)}


def plan_tasks(planner, scenes, starts, goals, eps, steps):
    """B tasks in one batched forward: ``starts, goals (B, d)``, ``scenes`` B scenes,
    ``eps (B, K, N, d)``; returns ``x_world (B, K, N, d)`` float64."""
    import torch  # only when a planner file is planned (not the reference planner)

    n = used_settings(planner, steps)["steps"]
    B, K = np.asarray(eps).shape[:2]
    with stage(f"bf plan: sampling {B * K} candidates ({n} steps)", B * K * int(n or 1)):
        x = planner.plan(torch.as_tensor(np.asarray(starts)), torch.as_tensor(np.asarray(goals)),
                         list(scenes), torch.as_tensor(np.asarray(eps)), n)
    return np.asarray(x.numpy(), dtype=np.float64)


def plan_with_checkpoint(path, scene, start, goal, eps, *, steps, sigma, omega, guidance=False,
                         time_power=None, planner=None):
    """Plan one task with any planner file (2D or arm); returns ``(x_world (K, N, d), planner,
    used)`` where ``used`` holds the steps, sigma and time_power (None for diffusion) and omega
    that ran. ``guidance``: a flow planner plans with cost guidance inside its Euler steps
    (``FlowPlanner.with_guidance``); ``time_power``: a flow planner's Euler grid; ``planner``:
    the planner already loaded from ``path``."""
    planner = configured_planner(path, planner, eps.shape, sigma=sigma, omega=omega,
                                 guidance=guidance, time_power=time_power)
    x = plan_tasks(planner, [scene], start[None], goal[None], eps[None], steps)
    return x[0], planner, used_settings(planner, steps)


#: ``--tasks``: at most this many tasks in one file (one batched forward)
MAX_PLAN_TASKS = 1024


def task_dir(i: int) -> str:
    """The output subfolder of task ``i`` of ``--tasks``."""
    return f"task-{i:03d}"


def load_tasks(path, d: int, *, regions: bool = False) -> list:
    """The tasks of ``--tasks``: a list of ``(start, goal)``, each a ``(d,)`` float array (or,
    with ``regions``, a region name); one-line errors naming the file and the task."""

    try:
        data = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"--tasks {path}: cannot read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"--tasks {path}: not JSON ({exc.msg}, line {exc.lineno})") from None
    if not isinstance(data, list) or not data:
        raise ValueError(f"--tasks {path}: must be a non-empty JSON list of "
                         '{"start": ..., "goal": ...} objects')
    if len(data) > MAX_PLAN_TASKS:
        raise ValueError(f"--tasks {path}: {len(data)} tasks, at most {MAX_PLAN_TASKS}")
    out = []
    for i, t in enumerate(data):
        if not isinstance(t, dict) or set(t) != {"start", "goal"}:
            raise ValueError(f"--tasks {path}: task {i} must be an object with exactly "
                             '"start" and "goal"')
        ends = []
        for key in ("start", "goal"):
            v = t[key]
            if regions and isinstance(v, str):
                ends.append(v)
                continue
            if (not isinstance(v, list) or len(v) != d
                    or not all(isinstance(c, (int, float)) and not isinstance(c, bool)
                               for c in v)):
                what = f"{d} numbers" + (" or a region name" if regions else "")
                raise ValueError(f"--tasks {path}: task {i} {key} must be {what}, got "
                                 f"{json.dumps(v)[:60]}")
            q = np.asarray(v, np.float64)
            if not np.all(np.isfinite(q)):
                raise ValueError(f"--tasks {path}: task {i} {key} contains NaN or inf")
            ends.append(q)
        out.append(tuple(ends))
    return out
