"""Planning helpers shared by ``bf plan``'s 2D and arm paths (cli/commands/plan.py and
plan_arm.py): one planner call for any planner file, and the bytes of an ``.npz`` for an atomic
write."""

from __future__ import annotations

import io

__all__ = ["plan_with_checkpoint", "npz_bytes"]


def npz_bytes(arrays: dict) -> bytes:
    """``arrays`` as the bytes of an ``.npz`` file (``np.savez``), for an atomic write."""
    import numpy as np

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def plan_with_checkpoint(path, scene, start, goal, eps, *, steps, sigma, omega, guidance=False,
                         time_power=None, planner=None):
    """Plan one task with any planner file (2D or arm); returns ``(x_world (K, N, d), planner,
    used)`` where ``used`` holds the steps, sigma and time_power (None for diffusion) and omega
    that ran. ``guidance``: a flow planner plans with cost guidance inside its Euler steps
    (``FlowPlanner.with_guidance``); ``time_power``: a flow planner's Euler grid; ``planner``:
    the planner already loaded from ``path``."""
    import numpy as np
    import torch

    from bflightning.planners import load

    planner = load(path) if planner is None else planner
    if eps.shape[-1] != planner.d:
        raise ValueError(f"{path} is a {planner.space.kind} planner (d = {planner.d}); the task "
                         f"has d = {eps.shape[-1]}")
    if eps.shape[-2] != planner.n_waypoints:
        raise ValueError(f"--waypoints {eps.shape[-2]} does not match the checkpoint's "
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
    s = planner.settings
    steps = s.steps if steps is None else steps
    x = planner.plan(torch.as_tensor(start[None]), torch.as_tensor(goal[None]), [scene],
                     torch.as_tensor(eps[None]), int(steps))
    omega = s.omega_at(steps) if planner.method == "flow" else s.omega  # a flow's step_omega
    used = {"steps": steps, "sigma": getattr(s, "sigma", None), "omega": omega,
            "time_power": getattr(s, "time_power", None)}
    return np.asarray(x[0].numpy(), dtype=np.float64), planner, used
