"""The flow planner: prior sample, Euler integration of the guided field (Eqs. (1), (6), (7) of
docs/method.md), for any task space. The prior and the integrator are the torch twins
(:func:`bflightning.twins.prior.bridge_from_noise`, :func:`bflightning.twins.sampler.euler`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch

from bflightning.planners.base import Planner
from bflightning.planners.diffusion import guide
from bflightning.planners.settings import FLOW_GUIDANCE, FlowSettings, GuidanceSettings
from bflightning.spaces import TaskBatch, inpaint
from bflightning.twins import flow, prior, sampler

__all__ = ["FlowPlanner", "prior_from_noise"]


def prior_from_noise(prior_name: str, start_net, goal_net, eps, sigma: float,
                     correlation: str = "independent", length: float = 0.1):
    """Prior sample of the flow from standard-normal noise, in the network's frame.

    Parameters
    ----------
    prior_name : "bridge" (Eq. (1) from ``start_net`` to ``goal_net``, scale ``sigma``) or
        "gaussian" (``x0 = eps`` with the end waypoints in-painted, plain flow matching)
    start_net, goal_net : (B, d) tensors; eps : (B, K, N, d) tensor; sigma : float >= 0
    correlation, length : the bridge's noise along the waypoints
        (:func:`bflightning.twins.prior.bridge_from_noise`): "independent" (default, Eq. (1)),
        "walk"
        or "smooth" with length scale ``length``; the "gaussian" prior takes only "independent"

    Returns
    -------
    x0 : (B, K, N, d) tensor, dtype of ``eps``
    """
    if prior_name == "bridge":
        s, g = start_net.to(eps)[:, None, :], goal_net.to(eps)[:, None, :]
        return prior.bridge_from_noise(s, g, eps, float(sigma), correlation, float(length))
    if prior_name == "gaussian":
        if correlation != "independent":
            raise ValueError(f"the gaussian prior has no correlation, got {correlation!r}")
        return inpaint(eps, start_net, goal_net)
    raise ValueError(f"prior must be 'bridge' or 'gaussian', got {prior_name!r}")


@dataclass(frozen=True)
class FlowPlanner(Planner):
    """BridgeFlow, FlowMP and their variants: ``settings`` is a :class:`FlowSettings`."""

    def __post_init__(self):
        if not isinstance(self.settings, FlowSettings):
            raise ValueError(f"FlowPlanner needs FlowSettings, got {type(self.settings).__name__}")
        super().__post_init__()

    def velocity(self, task: TaskBatch):
        """The guided (and, with ``pin_endpoints``, end-pinned) field ``v(x_net, t)``, float64.

        With ``prediction="x1"`` the network's (CFG-mixed) output is the clean-trajectory
        estimate and the field is its implied velocity ``(x1_hat - x) / max(1 - t, x1_t_min)``.
        With ``average_velocity`` it is the average velocity ``u(x_net, t, h)`` of a step of
        length ``h`` (:meth:`average_field`).
        """
        s = self.settings
        field = self.space.condition(self.net, task, s.omega, encode_map_once=s.encode_map_once)
        if s.average_velocity:
            return self.average_field(field)
        if s.prediction == "x1":
            net_field = field

            def field(x, t):
                return flow.velocity_from_x1(net_field(x, t), x, t, s.x1_t_min)

        if not s.pin_endpoints:
            return field

        def pinned(x, t):
            v = field(x, t).clone()
            v[..., 0, :] = 0.0
            v[..., -1, :] = 0.0
            return v

        return pinned

    def average_field(self, field):
        """The average-velocity field ``u(x, t, h)`` of a conditioned network field
        ``field(x, t, interval)``, end-pinned when ``pin_endpoints`` (an average of zero end
        velocities is zero)."""
        if not self.settings.pin_endpoints:
            return field

        def pinned(x, t, h):
            u = field(x, t, h).clone()
            u[..., 0, :] = 0.0
            u[..., -1, :] = 0.0
            return u

        return pinned

    def integrate(self, task: TaskBatch, x0, steps: int, *, return_path: bool = False):
        """The sampler of the settings from ``x0`` (network frame): Euler on
        :meth:`guided_velocity` (Eq. (7)), or average-velocity steps (Eq. (20),
        :func:`bflightning.twins.sampler.average_euler`) with ``average_velocity``."""
        s = self.settings
        if s.average_velocity:
            return sampler.average_euler(self.velocity(task), x0, int(steps),
                                         time_power=s.time_power, return_path=return_path)
        return sampler.euler(self.guided_velocity(task, steps), x0, int(steps),
                             time_power=s.time_power, return_path=return_path)

    def with_guidance(self, guidance: GuidanceSettings | None = None, **changes) -> FlowPlanner:
        """The same planner with cost guidance inside its Euler steps, named ``<name>+guide``.

        Parameters
        ----------
        guidance : GuidanceSettings, default :data:`~bflightning.planners.settings.FLOW_GUIDANCE`
        **changes : other FlowSettings (``guide_from``, ``guide_on``, ...)
        """
        gs = FLOW_GUIDANCE if guidance is None else guidance
        q = self.with_settings(cost_guidance=gs, **changes)
        return dataclasses.replace(q, name=f"{self.name}+guide")

    def guided_velocity(self, task: TaskBatch, steps: int):
        """The field the Euler sampler integrates in ``steps`` steps: :meth:`velocity`, with the
        task space's cost guidance acting inside the steps when ``settings.cost_guidance`` is
        set (see :class:`FlowSettings`: ``guide_from``, ``guide_on``).

        In the steps ``k`` with ``t_{k+1} > guide_from`` (``t = t_k``, ``dt = t_{k+1} - t_k`` on
        the grid of :func:`bflightning.twins.sampler.euler_times`: ``t_k = k / steps`` at the
        default
        ``time_power``), with ``g = guide`` (:func:`bflightning.planners.diffusion.guide` on
        :meth:`TaskSpace.guide`'s cost, end waypoints fixed)::

            "x1":  x1_hat = x + (1 - t) v;   v <- v + (g(x1_hat) - x1_hat) / (1 - t)
            "xt":  v <- (g(x + dt v) - x) / dt      (the state after the step is guided)

        Both act in the network's frame on a cost of the world-frame trajectory, so guidance
        commutes with the frame (SE(2) for the planar space).
        """
        s, field = self.settings, self.velocity(task)
        gs = s.cost_guidance
        if gs is None:
            return field
        times, dts = sampler.euler_grid(int(steps), s.time_power)
        times = times + [1.0]

        def g(x):
            return self.space.inpaint(self.space.guide(x, task, gs, guide), task)

        def guided(x, t):
            v = field(x, t)
            k = min(range(len(times) - 1), key=lambda i: abs(times[i] - t))
            if times[k + 1] <= s.guide_from:
                return v
            dt = dts[k]
            if s.guide_on == "x1":
                x1_hat = x + (1.0 - t) * v
                return v + (g(x1_hat) - x1_hat) / (1.0 - t)
            return (g(x + dt * v) - x) / dt

        return guided

    def at_steps(self, steps: int) -> FlowPlanner:
        """This planner as it plans with ``steps`` Euler steps: its guidance weight is
        ``settings.omega_at(steps)`` (:attr:`FlowSettings.step_omega`)."""
        s = self.settings
        w = s.omega_at(steps)
        if w == s.omega and not s.step_omega:
            return self
        return dataclasses.replace(self, settings=s.replace(omega=w, step_omega=()))

    def sample(self, task: TaskBatch, eps, steps: int):
        if self.settings.step_omega:
            return self.at_steps(steps).sample(task, eps, steps)
        s = self.settings
        x0 = prior_from_noise(s.prior, task.start_net, task.goal_net, eps, s.sigma,
                              s.prior_correlation, s.prior_length)
        x = self.integrate(task, x0, int(steps))
        if s.cost_guidance is not None:  # the ends exactly (guidance works in float64 sums)
            x = self.space.inpaint(x, task)
        return x

    def path(self, start, goal, scenes, eps, steps: int | None = None, *, maps=None,
             frame: str = "world"):
        """Every Euler state ``(S + 1, B, K, N, d)`` float64, in ``frame`` ("world" or "net")."""
        if frame not in ("world", "net"):
            raise ValueError(f"frame must be 'world' or 'net', got {frame!r}")
        task = self.space.task(start, goal, scenes, maps)
        s = self.settings
        steps = int(s.steps if steps is None else steps)
        if s.step_omega:
            return self.at_steps(steps).path(start, goal, scenes, eps, steps, maps=maps,
                                             frame=frame)
        x0 = prior_from_noise(s.prior, task.start_net, task.goal_net,
                              torch.as_tensor(eps).double(), s.sigma, s.prior_correlation,
                              s.prior_length)
        with torch.no_grad():
            p = self.integrate(task, x0, steps, return_path=True)
        if s.cost_guidance is not None:
            p = torch.stack([self.space.inpaint(x, task) for x in p])
        if frame == "net":
            return p
        return self.space.to_world(p.movedim(0, 1), task).movedim(1, 0)
