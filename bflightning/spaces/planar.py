"""The planar point mass's task space: ``d = 2``, SE(2) canonicalization.

:class:`PlanarSpace` calls :mod:`bflightning.twins.canon` and :mod:`bflightning.twins.frames`
(SE(2) canonicalization, Eq. (10) of docs/method.md, or the fixed reference segment of the world
frame); nothing here re-derives a formula. :func:`collision_cost` is the hinge its cost guidance
(and the repair of :mod:`bflightning.evaluation.repair`) descends.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch

from bflightning.spaces.base import (
    TaskBatch,
    TaskSpace,
    _check_bool,
    register_space,
    segment_points,
    smoothness_cost,
)
from bflightning.twins import canon, cfg, frames, sampler
from bflightning.twins.scene import (
    DEFAULT_MAP_RESOLUTION,
    DEFAULT_MAP_SIZE,
    MAP_CHANNELS,
    canonical_map,
    signed_distance,
)
from bfref.metrics import DEFAULT_MARGIN

__all__ = ["PlanarSpace", "collision_cost"]


def collision_cost(x_world, scenes, *, margin: float = DEFAULT_MARGIN, clearance: float = 0.02,
                   points: int = 0):
    """Hinge collision cost ``sum_p relu(margin + clearance - sd(p))`` per candidate (2D), over
    the waypoints and ``points`` points inside each segment (:func:`segment_points`).

    Parameters
    ----------
    x_world : (B, K, N, 2) tensor, world frame (differentiable)
    scenes : list of B Scene2D
    margin : float, the point mass's radius (default 0.01)
    clearance : float >= 0, extra distance the hinge keeps (default 0.02)
    points : int >= 0, points per segment besides the waypoints (default 0: waypoints only)

    Returns
    -------
    (B, K) tensor

    Notes
    -----
    The hinge is 0 with a zero gradient wherever ``sd >= margin + clearance``, so the signed
    distance is evaluated a second time, differentiably, only at the points where it is active
    (found without gradients): the same values and gradients, with a backward pass through
    those points alone.
    """
    if len(scenes) != x_world.shape[0]:
        raise ValueError(f"{len(scenes)} scenes for a batch of {x_world.shape[0]} tasks")
    x_world = segment_points(x_world, points)
    threshold = float(margin) + float(clearance)
    costs = []
    for b, sc in enumerate(scenes):
        p = x_world[b]  # (K, P, 2)
        with torch.no_grad():
            active = torch.nonzero(signed_distance(sc, p) < threshold, as_tuple=True)
        hinge = torch.zeros(p.shape[:-1], dtype=p.dtype, device=p.device)
        hinge = hinge.index_put(active, torch.relu(threshold - signed_distance(sc, p[active])))
        costs.append(hinge.sum(-1))
    return torch.stack(costs)


@register_space
@dataclass(frozen=True)
class PlanarSpace(TaskSpace):
    """The planar point mass: ``d = 2``, SE(2) canonicalization.

    Parameters
    ----------
    canonicalize : bool, default True: the task's canonical frame (Eq. (10)); False: the fixed
        world frame of :mod:`bflightning.twins.frames` (the network is told the task's endpoints)
    map_channels : tuple of str, channels of the map (default occupancy and signed distance)
    map_size : float, side of the map window (world units), default 3.0
    map_resolution : int, cells per side, default 64
    margin : float, the point mass's radius used by the collision cost, default
        :data:`bfref.metrics.DEFAULT_MARGIN`
    """

    canonicalize: bool = True
    map_channels: tuple = MAP_CHANNELS
    map_size: float = DEFAULT_MAP_SIZE
    map_resolution: int = DEFAULT_MAP_RESOLUTION
    margin: float = DEFAULT_MARGIN

    kind = "planar"
    d = 2

    def __post_init__(self):
        _check_bool("canonicalize", self.canonicalize)
        object.__setattr__(self, "map_channels", tuple(str(c) for c in self.map_channels))
        object.__setattr__(self, "map_size", float(self.map_size))
        object.__setattr__(self, "map_resolution", int(self.map_resolution))
        object.__setattr__(self, "margin", float(self.margin))

    def maps(self, scenes: Sequence, frame_start, frame_goal):
        """Maps of the scenes in the frame of the reference segments, once per task.

        Parameters
        ----------
        scenes : list of B Scene2D; frame_start, frame_goal : (B, 2) float64 tensors, world frame

        Returns
        -------
        (B, C, H, W) float64 tensor
        """
        size, res, ch = self.map_size, self.map_resolution, self.map_channels
        return sampler.canonical_maps(
            list(scenes),
            frame_start,
            frame_goal,
            map_fn=lambda sc, a, b: canonical_map(sc, a, b, size=size, resolution=res, channels=ch),
        )

    def task(self, start, goal, scenes=None, maps=None) -> TaskBatch:
        """The task batch in the network's frame.

        Parameters
        ----------
        start, goal : (B, 2) tensors, world frame (converted to float64)
        scenes : list of B Scene2D, optional (maps, collision cost)
        maps : (B, C, H, W) tensor, optional: the maps already made (:meth:`maps`)
        """
        start = torch.as_tensor(start).double()
        goal = torch.as_tensor(goal, device=start.device).double()
        if start.ndim != 2 or start.shape[-1] != 2 or goal.shape != start.shape:
            raise ValueError(f"start and goal must have shape (B, 2), got {tuple(start.shape)} "
                             f"and {tuple(goal.shape)}")
        g_canon = canon.goal_canon(start, goal)  # (B, 2); raises on start == goal
        fs, fg = frames.reference_segment(start, goal, self.canonicalize)
        ends = None
        if self.canonicalize:
            s_net, g_net = torch.zeros_like(g_canon), g_canon
        else:  # the task's endpoints in the fixed reference frame
            ends = frames.endpoints_in_frame(start, goal, fs, fg)
            g_canon = canon.goal_canon(fs, fg)
            s_net, g_net = ends[:, :2], ends[:, 2:]
        if maps is None and scenes is not None:
            if not isinstance(scenes, (list, tuple)):
                raise ValueError("scenes must be a list of B Scene2D (one per task)")
            maps = self.maps(scenes, fs, fg)
        elif maps is not None:
            maps = torch.as_tensor(maps, device=start.device)
        return TaskBatch(start, goal, s_net, g_net, maps, None if scenes is None else list(scenes),
                         (fs, fg, g_canon[:, 0], ends))

    def to_world(self, x_net, task: TaskBatch):
        fs, fg = task.frame[:2]
        return canon.decanonicalize(x_net, fs, fg)

    def to_net(self, x_world, task: TaskBatch):
        fs, fg = task.frame[:2]
        return canon.canonicalize(x_world, fs, fg)

    def velocity_to_world(self, v_net, task: TaskBatch):
        """Velocities ``(B, *M, 2)`` from the network's frame to the world, Eq. (12)."""
        fs, fg = task.frame[:2]
        return canon.velocity_to_world(v_net, fs, fg)

    def velocity_to_net(self, v_world, task: TaskBatch):
        """Velocities ``(B, *M, 2)`` from the world to the network's frame."""
        fs, fg = task.frame[:2]
        return canon.velocity_to_canon(v_world, fs, fg)

    def condition(self, net, task: TaskBatch, omega, *, encode_map_once: bool = True):
        if task.maps is None:
            raise ValueError("planning needs the tasks' scenes (or their maps)")
        dtype = next(net.parameters()).dtype
        _, _, distance, ends = task.frame
        m = task.maps.to(dtype)
        code = net.encode_map(m) if encode_map_once else m
        d_in = distance.to(dtype)
        extra = () if ends is None else (ends.to(dtype),)  # world frame: a 6th argument

        def twice(c):
            if isinstance(c, torch.Tensor):
                return torch.cat([c, c])
            return type(c)(*(None if a is None else torch.cat([a, a]) for a in c))  # MapCode

        doubled_inputs = cfg.needs_null_branch(omega)  # omega None or 1: the batch is never doubled
        code2 = twice(code) if doubled_inputs else code
        d2 = torch.cat([d_in, d_in]) if doubled_inputs else d_in
        extra2 = tuple(torch.cat([e, e]) for e in extra) if doubled_inputs else extra

        def call(xin, t, null, doubled, interval=None):
            h = {} if interval is None else {"interval": interval}
            if doubled:
                return net.field(xin, t, d2, code2, null, *extra2, **h).to(torch.float64)
            return net.field(xin, t, d_in, code, null, *extra, **h).to(torch.float64)

        def field(x, t, interval=None):
            return cfg.guided_batch(call, x.to(dtype), t, omega, task.start.device, interval)

        return field

    def clip_x0(self, x_net, task: TaskBatch):
        """Clamp to the map window ``[d/2 - size/2, d/2 + size/2] x [-size/2, size/2]`` of the
        network frame (centred on the reference segment's midpoint)."""
        h = 0.5 * float(self.map_size)
        c = (0.5 * task.frame[2].to(x_net.dtype))[:, None, None]
        return torch.stack([torch.clamp(x_net[..., 0], c - h, c + h),
                            torch.clamp(x_net[..., 1], -h, h)], dim=-1)

    def guide(self, x_net, task: TaskBatch, guidance, guide_fn: Callable):
        """Guidance on the world-frame cost, descended in the network's frame (a rotation away:
        the same norms)."""
        if task.scenes is None:
            raise ValueError("cost guidance needs the tasks' scenes")
        # inference_mode(False) + clone: guidance also runs inside Lightning's validation loop
        with torch.inference_mode(False):
            fs, fg = (a.detach().clone() for a in task.frame[:2])
        scenes, margin = task.scenes, self.margin

        def cost(x):
            xw = canon.decanonicalize(x, fs, fg)
            return float(guidance.weight) * collision_cost(
                xw, scenes, margin=margin, clearance=guidance.clearance,
                points=guidance.segment_points,
            ) + float(guidance.smooth_weight) * smoothness_cost(xw)

        return guide_fn(x_net, cost, guide_steps=guidance.guide_steps, lr=guidance.lr,
                        max_step=guidance.max_step)
