"""Planning helpers shared by ``bf plan``'s 2D and arm paths (cli/commands/plan.py and
plan_arm.py): one planner call for any planner file, and the bytes of an ``.npz`` for an atomic
write."""

from __future__ import annotations

import io

__all__ = ["plan_with_checkpoint", "plan_tasks", "configured_planner", "used_settings",
           "npz_bytes"]


def npz_bytes(arrays: dict) -> bytes:
    """``arrays`` as the bytes of an ``.npz`` file (``np.savez``), for an atomic write."""
    import numpy as np

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def configured_planner(path, planner, eps_shape, *, sigma, omega, guidance=False,
                       time_power=None):
    """The planner of ``path`` (``planner``: already loaded, else loaded) with ``bf plan``'s
    options applied, checked against the noise's shape ``(..., N, d)``; one-line errors."""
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
    import numpy as np
    import torch

    from cli.progress import stage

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
