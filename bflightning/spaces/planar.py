"""The planar point mass's task space: ``d = 2``, SE(2) canonicalization.

:class:`PlanarSpace` is the robot's one class, for the planners and the trainer. The planner's
side calls :mod:`bflightning.twins.canon` and :mod:`bflightning.twins.frames` (SE(2)
canonicalization, Eq. (10) of docs/method.md, or the fixed reference segment of the world
frame); nothing here re-derives a formula. :func:`collision_cost` is the hinge its cost guidance
(and the repair of :mod:`bflightning.evaluation.repair`) descends. The trainer's side reads the
2D datasets (:mod:`bflightning.scenes.planar.data`), builds :class:`bflightning.nets.PlannerNet`,
mirrors tasks as augmentation and scores validation plans with :func:`bfref.metrics.evaluate`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from bflightning.nets import MAP_MODES, PlannerNet
from bflightning.nets.blocks import DEFAULT_ACTIVATION
from bflightning.scenes.planar.data import load_dataset as load_planar_dataset
from bflightning.spaces.base import (
    Framed,
    TaskBatch,
    TaskSpace,
    _check_bool,
    register_space,
    segment_points,
    smoothness_cost,
    training_field,
)
from bflightning.twins import canon, cfg, frames, sampler
from bflightning.twins.refine import refine
from bflightning.twins.scene import (
    DEFAULT_MAP_RESOLUTION,
    DEFAULT_MAP_SIZE,
    MAP_CHANNEL_NAMES,
    MAP_CHANNELS,
    canonical_map,
    sample_canonical_map,
    signed_distance,
)
from bfref import metrics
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
    """The planar point mass: ``d = 2``, SE(2) canonicalization (planner and trainer).

    Parameters
    ----------
    canonicalize : bool, default True: the task's canonical frame (Eq. (10)); False: the fixed
        world frame of :mod:`bflightning.twins.frames` (the network is told the task's endpoints)
    map_channels : tuple of str from :data:`bflightning.twins.scene.MAP_CHANNEL_NAMES`
        ("occupancy", "sdf", and the signed distance's canonical gradient "sdf_dx", "sdf_dy"),
        default ("occupancy", "sdf")
    map_size : float, side of the map window (world units), default 3.0
    map_resolution : int, cells per side, default 64
    margin : float, the point mass's radius used by the collision cost and the training
        collision loss, default :data:`bfref.metrics.DEFAULT_MARGIN`
    map_mode, map_features : map conditioning of :class:`PlannerNet` ("both", 16; trainer)
    reflect : bool, mirror half of the training tasks across the frame's x-axis (map rows
        flipped, y negated, and so the "sdf_dy" channel), an exact symmetry of the planar
        problem; default True (trainer)
    waypoint_patch, patch_spacing : the raw map read on a ``p x p`` patch around each waypoint
        (:class:`PlannerNet`; default 0, off) and its spacing (default None: one map cell;
        trainer)

    The first five are the planner's (its file stores them, :meth:`to_dict`); the rest only
    shape training and the network (its file stores the network's arguments instead).
    """

    canonicalize: bool = True
    map_channels: tuple[str, ...] = MAP_CHANNELS
    map_size: float = DEFAULT_MAP_SIZE
    map_resolution: int = DEFAULT_MAP_RESOLUTION
    margin: float = DEFAULT_MARGIN
    map_mode: str = training_field("both")
    map_features: int = training_field(16)
    reflect: bool = training_field(True)
    waypoint_patch: int = training_field(0)
    patch_spacing: float | None = training_field(None)

    kind = "planar"
    guidance_needs_scenes = True
    robot_title = "a 2D (PointMass2D)"
    d = 2
    planner_file = "planner.pt"
    #: planner defaults the shipped 2D planners were measured with (bflightning.planners.settings)
    encode_map_once, skip_last_step = False, False
    CHANNELS = MAP_CHANNEL_NAMES

    def __post_init__(self):
        _check_bool("canonicalize", self.canonicalize)
        channels = tuple(str(c) for c in self.map_channels)
        bad = [c for c in channels if c not in self.CHANNELS]
        if bad or not channels:
            raise ValueError(f"map_channels must be a non-empty subset of {self.CHANNELS}, "
                             f"got {list(channels)}")
        if self.map_mode not in MAP_MODES:
            raise ValueError(f"map_mode must be one of {MAP_MODES}, got {self.map_mode!r}")
        object.__setattr__(self, "map_channels", channels)
        object.__setattr__(self, "map_size", float(self.map_size))
        object.__setattr__(self, "map_resolution", int(self.map_resolution))
        object.__setattr__(self, "margin", float(self.margin))
        object.__setattr__(self, "map_mode", str(self.map_mode))
        object.__setattr__(self, "map_features", int(self.map_features))
        object.__setattr__(self, "reflect", bool(self.reflect))
        object.__setattr__(self, "waypoint_patch", int(self.waypoint_patch))
        if self.patch_spacing is not None:
            object.__setattr__(self, "patch_spacing", float(self.patch_spacing))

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

    # == the trainer's side ======================================================================
    def _args(self) -> dict:
        out = {"canonicalize": self.canonicalize, "map_channels": list(self.map_channels),
               "map_size": self.map_size, "map_resolution": self.map_resolution,
               "map_mode": self.map_mode, "map_features": self.map_features,
               "reflect": self.reflect, "waypoint_patch": self.waypoint_patch,
               "patch_spacing": self.patch_spacing}
        if self.margin != DEFAULT_MARGIN:  # older checkpoints' configs stay as they were
            out["margin"] = self.margin
        return out

    def net_kwargs(self, *, n_waypoints, base_width, multipliers, map_width, cond_dim,
                   activation: str = DEFAULT_ACTIVATION) -> dict:
        return {"n_waypoints": int(n_waypoints), "base_width": int(base_width),
                "multipliers": [int(m) for m in multipliers],
                "map_channels": len(self.map_channels), "map_resolution": self.map_resolution,
                "map_size": self.map_size, "map_mode": self.map_mode,
                "map_features": self.map_features, "map_width": int(map_width),
                "cond_dim": int(cond_dim), "endpoint_cond": not self.canonicalize,
                "activation": str(activation), "waypoint_patch": self.waypoint_patch,
                "patch_spacing": self.patch_spacing}

    def build_net(self, net_kwargs):
        return PlannerNet(**net_kwargs)

    def field(self, net, x, t, framed, maps, null_mask, *, interval=None):
        ends = torch.cat([framed.start, framed.goal], -1).to(x.dtype)
        h = {} if interval is None else {"interval": interval}
        return net.field(x, t, framed.cond.to(x.dtype), maps, null_mask, ends, **h)

    def _cond(self, task):
        return task.frame[2]  # the reference segment's length (the goal distance when canonical)

    def augment(self, framed, maps, generator=None):
        """The mirror across the frame's x-axis on a random half of the batch (``reflect``)."""
        if not self.reflect:
            return framed, maps
        B = framed.x1.shape[0]
        flip = torch.rand(B, generator=generator, device=framed.x1.device) < 0.5
        sign = torch.where(flip, -1.0, 1.0).to(framed.x1.dtype)
        x1 = torch.stack([framed.x1[..., 0], framed.x1[..., 1] * sign[:, None, None]], -1)
        s = torch.stack([framed.start[:, 0], framed.start[:, 1] * sign], -1)
        g = torch.stack([framed.goal[:, 0], framed.goal[:, 1] * sign], -1)
        flipped = maps.flip(-2)
        if "sdf_dy" in self.map_channels:  # the mirror negates the gradient's y-component
            dy = torch.tensor([c == "sdf_dy" for c in self.map_channels], device=maps.device)
            flipped = torch.where(dy[:, None, None], -flipped, flipped)
        maps = torch.where(flip[:, None, None, None], flipped, maps)
        return Framed(x1, s, g, framed.cond), maps

    def check_collision_loss(self):
        if "sdf" not in self.map_channels:
            raise ValueError("collision_weight > 0 needs the 'sdf' map channel, got "
                             f"map_channels {list(self.map_channels)}")

    def collision_loss(self, x_net, framed, maps, *, clearance=0.02):
        """Mean squared hinge ``relu(margin + clearance - sd(x_i))^2`` over the ``N`` waypoints
        of each trajectory, ``sd`` read bilinearly from the map's signed-distance channel.

        Parameters
        ----------
        x_net : (B, M, N, 2) tensor, network frame (differentiable)
        framed : Framed of the batch (``cond``: the window's reference length); maps : (B, C, H,
            W) maps of the batch in the network frame (after augmentation), canonical layout
        clearance : float >= 0, world units kept beyond the point mass's radius (``margin``)

        Returns
        -------
        (B, M) tensor, world units squared. The map's signed distance is exact at the cell
        centres (world units; the frame is an isometry) and clamped to the border value outside
        the ``map_size`` window.
        """
        self.check_collision_loss()
        sdf = maps[:, self.map_channels.index("sdf")][:, None]  # (B, 1, H, W)
        sd = sample_canonical_map(sdf, x_net, framed.cond, size=self.map_size)[:, 0]  # (B, M, N)
        threshold = float(self.margin) + float(clearance)
        return (torch.relu(threshold - sd.to(x_net.dtype)) ** 2).mean(-1)

    def load_dataset(self, path):
        return load_planar_dataset(path)

    def task_split(self, data):
        return np.asarray(data.scene_split)[np.asarray(data.scene_index)].astype(str)

    def dataset_maps(self, data, tasks):
        tasks = np.asarray(tasks, dtype=np.int64)
        scenes = [data.scenes[int(s)] for s in np.asarray(data.scene_index)[tasks]]
        start = torch.from_numpy(np.asarray(data.starts[tasks], dtype=np.float64))
        goal = torch.from_numpy(np.asarray(data.goals[tasks], dtype=np.float64))
        fs, fg = frames.reference_segment(start, goal, self.canonicalize)
        return self.maps(scenes, fs, fg).float().cpu().numpy()

    def scene_item(self, data, task):
        return data.scenes[int(data.scene_index[int(task)])]

    def plan_scenes(self, scene_items):
        return list(scene_items)  # the collision cost of diffusion guidance needs them

    def evaluate(self, x_world, scene_item, start, goal):
        m = metrics.evaluate(x_world, scene_item, start=start, goal=goal)
        return {"valid_rate": m.valid_rate, "success": float(m.success),
                "collision_intensity": m.collision_intensity}

    def refine_plans(self, x_world, scene_items, iterations):
        """:func:`bflightning.twins.refine.refine` in float64 (its defaults); ``valid`` is the
        exact check of :func:`bfref.metrics.evaluate` (margin, segment checks)."""
        r = refine(x_world.double(), list(scene_items), iterations=int(iterations))
        return r.trajectories.to(x_world.dtype), r.valid
