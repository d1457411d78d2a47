"""The diffusion planner (MPD with cost guidance, MPD-prior without) for any task space: DDPM
noise schedules, deterministic DDIM (eta = 0) with endpoint in-painting, classifier-free guidance
on the predicted noise, the predicted clean trajectory clipped to the data range, and pluggable
cost guidance after every update (:func:`guide` on the task space's cost).

One DDIM update at training step ``k`` (``a = abar[k]``, ``a' = abar[k_next]``, 1 after the last)::

    e      = guided noise prediction of the network at t = (k + 1) / T
    x0_hat = (x - sqrt(1 - a) e) / sqrt(a)          [clipped; e recomputed from it]
    x      = sqrt(a') x0_hat + sqrt(1 - a') e       [ends in-painted, then cost guidance]

With ``state_scale`` the state is ``z = (x_net - center) / half_range``; clipping and guidance
act on ``x_net``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from bflightning.planners.base import Planner
from bflightning.planners.settings import SCHEDULES, DiffusionSettings
from bflightning.spaces import TaskBatch, inpaint

__all__ = ["DiffusionPlanner", "alphas_cumprod", "ddim_timesteps", "guide", "state_maps",
           "SCHEDULES"]


def alphas_cumprod(T: int, schedule: str = "cosine", *, cosine_s: float = 0.008):
    """Cumulative products ``abar_k`` of a DDPM noise schedule, ``k = 0..T-1``.

    Parameters
    ----------
    T : int >= 1, diffusion steps
    schedule : "cosine" (Nichol & Dhariwal, offset ``cosine_s``, betas clipped to 0.999) or
        "linear" (betas from 1e-4 to 0.02 scaled to T = 1000)

    Returns
    -------
    abar : (T,) float64 tensor, decreasing in (0, 1)
    """
    T = int(T)
    if T < 1:
        raise ValueError(f"diffusion_steps must be >= 1, got {T}")
    if schedule == "cosine":
        s = torch.arange(T + 1, dtype=torch.float64) / T
        f = torch.cos((s + cosine_s) / (1 + cosine_s) * math.pi / 2) ** 2
        betas = torch.clamp(1 - f[1:] / f[:-1], max=0.999)
    elif schedule == "linear":
        scale = 1000.0 / T
        betas = torch.linspace(scale * 1e-4, min(scale * 0.02, 0.999), T, dtype=torch.float64)
    else:
        raise ValueError(f"beta_schedule must be one of {SCHEDULES}, got {schedule!r}")
    return torch.cumprod(1 - betas, dim=0)


def ddim_timesteps(T: int, steps: int) -> list[int]:
    """``steps`` training step indices from ``T - 1`` down to 0, evenly spaced (DDIM's
    sub-sequence).

    Examples
    --------
    >>> ddim_timesteps(100, 5)
    [99, 74, 50, 25, 0]
    """
    steps = int(steps)
    if not 1 <= steps <= int(T):
        raise ValueError(f"DDIM steps must lie in [1, {T}], got {steps}")
    return [int(k) for k in np.round(np.linspace(int(T) - 1, 0, steps)).astype(int)]


def guide(x, cost: Callable, *, guide_steps: int, lr: float, max_step: float,
          project: Callable | None = None):
    """Cost guidance: ``guide_steps`` clipped gradient steps of ``cost`` with respect to ``x``.

    Each step is ``lr * grad`` with every waypoint's step clipped to norm ``max_step``; the end
    waypoints are not moved. Runs with gradients even under ``no_grad``/``inference_mode``
    (guidance also runs inside Lightning's validation loop). Used by the diffusion planner after
    every DDIM update and by the flow planner inside its Euler steps.

    Parameters
    ----------
    x : (B, K, N, d) tensor, any frame
    cost : callable ``(B, K, N, d) tensor -> (B, K)`` tensor, differentiable
    guide_steps : int >= 0; lr : float; max_step : float > 0
    project : callable ``(B, K, N, d) -> (B, K, N, d)`` or None, a hard projection applied after
        every step (e.g. onto the joint limits); it must keep the end waypoints where they are

    Returns
    -------
    (B, K, N, d) tensor, the frame of ``x``
    """
    with torch.inference_mode(False):
        x = x.detach().clone()
    for _ in range(int(guide_steps)):
        with torch.inference_mode(False), torch.enable_grad():
            xg = x.clone().requires_grad_(True)
            (grad,) = torch.autograd.grad(cost(xg).sum(), xg)
            step = float(lr) * grad
            norm = torch.linalg.vector_norm(step, dim=-1, keepdim=True)
            step = step * torch.clamp(float(max_step) / torch.clamp(norm, min=1e-12), max=1.0)
            step[..., 0, :] = 0.0
            step[..., -1, :] = 0.0
            x = x - step
            if project is not None:
                x = project(x)
    return x


def state_maps(state_scale):
    """``(to_z, to_x)``: ``z = (x - center) / half_range`` and back (identity for None)."""
    if state_scale is None:
        return (lambda x: x), (lambda z: z)
    center, half = (torch.as_tensor(v, dtype=torch.float64) for v in state_scale)
    return (lambda x: (x - center.to(x)) / half.to(x)), (lambda z: z * half.to(z) + center.to(z))


@dataclass(frozen=True)
class DiffusionPlanner(Planner):
    """MPD-style planners: ``settings`` is a :class:`DiffusionSettings`; the network predicts
    the noise (epsilon-prediction) at ``t = (k + 1) / T``."""

    def __post_init__(self):
        if not isinstance(self.settings, DiffusionSettings):
            raise ValueError(
                f"DiffusionPlanner needs DiffusionSettings, got {type(self.settings).__name__}"
            )
        super().__post_init__()

    def timesteps(self, steps: int) -> list[int]:
        """The DDIM sub-sequence of ``steps`` updates (see ``skip_last_step``)."""
        T = self.settings.diffusion_steps
        if self.settings.skip_last_step:
            return ddim_timesteps(T, int(steps) + 1)[1:]
        return ddim_timesteps(T, int(steps))

    def sample(self, task: TaskBatch, eps, steps: int):
        return self._ddim(task, eps, steps)[-1]

    def path(self, start, goal, scenes, eps, steps: int | None = None, *, maps=None):
        """Every DDIM state ``(S + 1, B, K, N, d)`` float64, world frame (the in-painted noise
        first, then the state after each update; the last is :meth:`plan`'s result)."""
        task = self.space.task(start, goal, scenes, maps)
        with torch.no_grad():
            states = self._ddim(task, torch.as_tensor(eps).double(),
                                self.settings.steps if steps is None else int(steps))
        P = torch.stack(states)
        return self.space.to_world(P.movedim(0, 1), task).movedim(1, 0)

    def _ddim(self, task: TaskBatch, eps, steps: int) -> list:
        """The states of the sampler in the network's frame (``x_net``, not ``z``)."""
        s, space = self.settings, self.space
        if s.guidance is not None and task.scenes is None and space.guidance_needs_scenes:
            raise ValueError("cost guidance needs the tasks' scenes, not only their maps")
        field = space.condition(self.net, task, s.omega)
        abar = alphas_cumprod(s.diffusion_steps, s.beta_schedule)
        T = abar.shape[0]
        ks = self.timesteps(steps)
        to_z, to_x = state_maps(s.state_scale)
        s_z, g_z = to_z(task.start_net), to_z(task.goal_net)
        x = inpaint(eps, s_z, g_z)
        states = [to_x(x)]
        for j, k in enumerate(ks):
            e = field(x, (k + 1) / T)
            a = abar[k]
            a_prev = abar[ks[j + 1]] if j + 1 < len(ks) else torch.tensor(1.0, dtype=torch.float64)
            x0_hat = (x - torch.sqrt(1 - a) * e) / torch.sqrt(a)
            if s.clip_x0:  # MPD's clip of the predicted clean sample to the data's range
                x0_hat = to_z(space.clip_x0(to_x(x0_hat), task))
                e = (x - torch.sqrt(a) * x0_hat) / torch.sqrt(1 - a)
            x = torch.sqrt(a_prev) * x0_hat + torch.sqrt(1 - a_prev) * e
            x = inpaint(x, s_z, g_z)
            if s.guidance is not None:
                x = inpaint(to_z(space.guide(to_x(x), task, s.guidance, guide)), s_z, g_z)
            states.append(to_x(x))
        # the ends exactly (the affine state map is not bit-exact)
        states[-1] = inpaint(states[-1], task.start_net, task.goal_net)
        return states
