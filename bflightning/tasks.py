"""Task spaces: the only robot difference that planners (and the trainer) see.

(Over 500 lines on purpose: the two task spaces sit side by side, method for method, so that
what differs between the point mass and the arm reads in one file.)

A task is a start and a goal in the robot's state space, plus a scene. A :class:`TaskSpace` says
what the planner network sees of it:

- ``d``, the state dimension (2 for the planar point mass, 7 for the Panda);
- the frame choice ``canonicalize``: the task's canonical frame (BridgeFlow; equivariant by
  construction) or one fixed world frame (FlowMP, MPD, the ablation);
- the maps of a task batch in the network's frame, and the network call with classifier-free
  guidance (:meth:`TaskSpace.condition`);
- trajectories and velocities between the world and the network's frame, the task's start and
  goal in the network's frame, endpoint in-painting;
- the data range a diffusion planner clips to and the cost its guidance descends.

:class:`PlanarSpace` calls :mod:`bflightning.twins.canon` and :mod:`bflightning.twins.frames` (SE(2)
canonicalization, Eq. (10) of docs/method.md, or the fixed reference segment of the world
frame); :class:`JointSpace` calls :mod:`bflightning.twins.joint` (the q1 shift). Nothing here
re-derives a formula. Every trajectory is ``(B, K, N, d)`` and every start/goal ``(B, d)``;
frame conversions run in float64.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, NamedTuple

import numpy as np
import torch

from bflightning.franka import scene as joint_scene
from bflightning.franka.kinematics import project_to_limits
from bflightning.twins import canon, cfg, frames, joint, sampler
from bflightning.twins._validate import replace_fields
from bflightning.twins.scene import (
    DEFAULT_MAP_RESOLUTION,
    DEFAULT_MAP_SIZE,
    MAP_CHANNELS,
    canonical_map,
    signed_distance,
)
from bfref.metrics import DEFAULT_MARGIN

__all__ = [
    "TaskSpace",
    "PlanarSpace",
    "JointSpace",
    "TaskBatch",
    "inpaint",
    "collision_cost",
    "segment_points",
    "joint_collision_cost",
    "joint_limit_cost",
    "smoothness_cost",
    "joint_inputs",
    "space_from_dict",
]


class TaskBatch(NamedTuple):
    """A batch of B tasks as the network sees them (made by :meth:`TaskSpace.task`).

    Fields
    ------
    start, goal : (B, d) float64 tensors, world frame
    start_net, goal_net : (B, d) float64 tensors, the network's frame
    maps : (B, C, H, W) tensor (maps in the network's frame) or None
    scenes : list of B scenes or None (needed by cost guidance)
    frame : space-specific data of the frame (PlanarSpace: ``(frame_start, frame_goal,
        distance, ends)``; JointSpace: ``(q_start, limits_net)``)
    """

    start: torch.Tensor
    goal: torch.Tensor
    start_net: torch.Tensor
    goal_net: torch.Tensor
    maps: torch.Tensor | None
    scenes: list | None
    frame: tuple


def inpaint(x, start_net, goal_net):
    """``x`` with waypoint 0 set to ``start_net`` and waypoint N-1 to ``goal_net`` (a new tensor).

    Parameters
    ----------
    x : (B, K, N, d) tensor; start_net, goal_net : (B, d) tensors, the frame of ``x``

    Returns
    -------
    (B, K, N, d) tensor, dtype of ``x``
    """
    out = x.clone()
    out[..., 0, :] = start_net.to(x)[:, None, :]
    out[..., -1, :] = goal_net.to(x)[:, None, :]
    return out


def segment_points(x, points: int):
    """The waypoints and ``points`` evenly spaced points inside each segment, in order.

    Mirrors bfref.metrics.dense_points (torch, differentiable); ``points = 0`` returns ``x``
    itself.

    Parameters
    ----------
    x : (..., N, d) tensor, any frame; points : int >= 0

    Returns
    -------
    (..., N + (N - 1) * points, d) tensor
    """
    c = int(points)
    if c < 0:
        raise ValueError(f"segment points must be >= 0, got {points}")
    if c == 0:
        return x
    s = (torch.arange(c + 1, dtype=x.dtype, device=x.device) / (c + 1))[:, None]
    seg = (1.0 - s) * x[..., :-1, None, :] + s * x[..., 1:, None, :]  # (..., N-1, c+1, d)
    seg = seg.reshape(x.shape[:-2] + (-1, x.shape[-1]))
    return torch.cat([seg, x[..., -1:, :]], dim=-2)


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


def joint_limit_cost(q_world, lower, upper, *, clearance: float = 0.0):
    """Hinge joint-limit cost ``sum_ij relu(q_ij - upper_j + c)^2 + relu(lower_j + c - q_ij)^2``.

    q_world : (..., N, d) tensor, world frame (radians); lower, upper : (d,) limits;
    clearance : float >= 0, radians kept inside the limits (default 0). Returns (...) tensor.
    """
    lo = torch.as_tensor(lower, dtype=q_world.dtype, device=q_world.device)
    hi = torch.as_tensor(upper, dtype=q_world.dtype, device=q_world.device)
    c = float(clearance)
    over = torch.relu(q_world - hi + c) ** 2 + torch.relu(lo + c - q_world) ** 2
    return over.sum(dim=(-1, -2))


@lru_cache(maxsize=1)
def _sphere_collision():
    # the sphere model pulls in the FCL checker and the URDF: only when the arm is guided
    from bflightning.franka.spheres import SphereCollision

    return SphereCollision()


@lru_cache(maxsize=4)
def sphere_collision(dtype=torch.float64):
    """One shared :class:`bflightning.franka.spheres.SphereCollision` per dtype."""
    if dtype == torch.float64:
        return _sphere_collision()
    from bflightning.franka.spheres import SphereCollision  # see _sphere_collision

    return SphereCollision(dtype=dtype)


@lru_cache(maxsize=1)
def _waypoint_features():
    from bflightning.franka.features import WaypointFeatures  # see _sphere_collision

    return WaypointFeatures()


def waypoint_features(q_net, boxes):
    """The arm's per-waypoint features ``(B, K, F, N)`` of waypoints ``q_net`` ``(B, K, N, 7)``
    against packed boxes ``(B, nb, 9)``, both in the network's frame
    (:class:`bflightning.franka.features.WaypointFeatures`, one shared instance)."""
    return _waypoint_features()(q_net, boxes)


def waypoint_feature_channels() -> int:
    """F, the number of channels of :func:`waypoint_features`."""
    return _waypoint_features().channels


def _scene_boxes(scenes):
    from bflightning.franka.spheres import scene_boxes  # see _sphere_collision

    return scene_boxes(list(scenes))


def joint_collision_cost(q_world, boxes, *, clearance: float = 0.0, points: int = 0):
    """The Panda sphere model's hinge collision cost per candidate, summed over the waypoints and
    ``points`` configurations inside each segment (:func:`segment_points`, linear in joint space).

    Parameters
    ----------
    q_world : (B, K, N, 7) tensor, world joint angles (radians; differentiable)
    boxes : SceneBoxes of the B tasks' scenes (:func:`bflightning.franka.spheres.scene_boxes`)
    clearance : float >= 0, metres each sphere keeps from the boxes (the hinge's margin)
    points : int >= 0, default 0

    Returns
    -------
    (B, K) tensor, metres: ``sum_{i,s,b} relu(clearance - sd_{s,b}(q_i))``
    """
    q = segment_points(q_world, points)
    return _sphere_collision().collision_cost(q, boxes, margin=float(clearance)).sum(-1)


def smoothness_cost(x):
    """``sum_i ||x_{i+1} - x_i||^2`` per candidate: ``(..., N, d) -> (...)`` (any frame)."""
    return (torch.diff(x, dim=-2) ** 2).sum(dim=(-1, -2))


def _needs_null(omega) -> bool:
    """Whether the guided field of Eq. (6) needs the null-map branch: not for ``omega`` None
    (conditional only) nor for ``omega == 1`` exactly, where ``v_null + 1 (v_M - v_null)`` is
    ``v_M`` (the skip changes the result only at rounding level: float ``v_u + (v_c - v_u)`` is
    not always ``v_c``, and a batch of B may round apart from one of 2B)."""
    return omega is not None and float(omega) != 1.0


def _guided(call: Callable, x, t, omega, device, interval=None):
    """The field ``call(x_in, t, null_mask, doubled, interval) -> v`` (float64), guided by
    Eq. (6) when ``omega`` is given and not 1: both branches in one call on the doubled batch
    (maps ``[M, M]``, ``null_mask = [False] * B + [True] * B``). With ``omega`` None or 1 (see
    :func:`_needs_null`), one call on the batch of B: the conditional branch. ``interval``: the
    step length of an average-velocity field (a float or None), passed through."""
    B = x.shape[0]
    no = torch.zeros(B, dtype=torch.bool, device=device)
    if not _needs_null(omega):
        return call(x, t, no, False, interval)
    v2 = call(torch.cat([x, x]), t, torch.cat([no, ~no]), True, interval)
    return cfg.guided_velocity(v2[:B], v2[B:], float(omega))


class TaskSpace:
    """Base of the task spaces (see the module docstring). Subclasses are frozen dataclasses with
    a ``canonicalize`` field and the map settings of their robot."""

    kind: str = ""
    d: int = 0
    canonicalize: bool = True

    # -- frames ------------------------------------------------------------------------------
    def task(self, start, goal, scenes=None, maps=None) -> TaskBatch:  # pragma: no cover
        raise NotImplementedError

    def to_world(self, x_net, task: TaskBatch):  # pragma: no cover
        """Trajectories ``(B, K, N, d)`` (or any ``(B, *M, d)``) from the network's frame."""
        raise NotImplementedError

    def to_net(self, x_world, task: TaskBatch):  # pragma: no cover
        """Trajectories ``(B, *M, d)`` to the network's frame."""
        raise NotImplementedError

    def inpaint(self, x_net, task: TaskBatch):
        """``x_net`` with the task's start and goal (network frame) as its end waypoints."""
        return inpaint(x_net, task.start_net, task.goal_net)

    # -- the network ---------------------------------------------------------------------------
    def condition(self, net, task: TaskBatch, omega, *, encode_map_once: bool = True):
        """The network's field of the task batch, ``field(x_net, t, interval=None) -> v``
        (float64 in and out, ``(B, K, N, d)``), guided by Eq. (6) with weight ``omega`` (None:
        conditional only), both branches in one batched call. ``net`` runs in its own dtype.
        ``interval`` (a float) is the step length of an average-velocity network
        (``interval_cond``; docs/method.md, Sec. 5.2), None for an instantaneous field."""
        raise NotImplementedError

    # -- diffusion ------------------------------------------------------------------------------
    def clip_x0(self, x_net, task: TaskBatch):  # pragma: no cover
        """A predicted clean trajectory clipped to the data range (network frame)."""
        raise NotImplementedError

    def guide(self, x_net, task: TaskBatch, guidance, guide_fn: Callable):  # pragma: no cover
        """Cost guidance of a diffusion planner: ``guide_fn(x, cost, ...)`` on this space's
        cost (see :class:`bflightning.planners.settings.GuidanceSettings`)."""
        raise NotImplementedError

    # -- (de)serialisation ----------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Plain types, with ``"kind"`` (read back by :func:`space_from_dict`)."""
        out = {"kind": self.kind}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    def replace(self, **changes):
        """A copy with ``changes`` (unknown keys: one-line ValueError)."""
        return replace_fields(self, changes)


def _check_bool(name, v):
    if not isinstance(v, bool):
        raise ValueError(f"task space setting {name} must be true or false, got {v!r}")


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

        doubled_inputs = _needs_null(omega)  # omega None or 1: the batch is never doubled
        code2 = twice(code) if doubled_inputs else code
        d2 = torch.cat([d_in, d_in]) if doubled_inputs else d_in
        extra2 = tuple(torch.cat([e, e]) for e in extra) if doubled_inputs else extra

        def call(xin, t, null, doubled, interval=None):
            h = {} if interval is None else {"interval": interval}
            if doubled:
                return net.field(xin, t, d2, code2, null, *extra2, **h).to(torch.float64)
            return net.field(xin, t, d_in, code, null, *extra, **h).to(torch.float64)

        def field(x, t, interval=None):
            return _guided(call, x.to(dtype), t, omega, task.start.device, interval)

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


def joint_inputs(q_start, q_goal, q1_lower, q1_upper, canonicalize: bool = True):
    """Start, goal and joint-1 interval of Panda tasks in the network's frame.

    Parameters
    ----------
    q_start, q_goal : (B, 7) tensors, world frame (radians)
    q1_lower, q1_upper : float, the robot's joint-1 limits
    canonicalize : bool; True: the q1-shifted canonical frame (start q1 = 0, interval
        ``(lower - q1_start, upper - q1_start)``); False: the world frame, the start and goal as
        they are and the fixed interval ``(lower, upper)``

    Returns
    -------
    start_net, goal_net : (B, 7) tensors; limits_net : (B, 2) tensor (dtype of ``q_start``)
    """
    if canonicalize:
        s_n = joint.canonicalize(q_start, q_start)  # q1 exactly 0
        g_n = joint.goal_canon(q_start, q_goal)
        lo, hi = joint.q1_limits_canon(q_start, q1_lower, q1_upper)
    else:
        s_n, g_n = q_start.clone(), q_goal.to(q_start).clone()
        lo = torch.full_like(q_start[:, 0], float(q1_lower))
        hi = torch.full_like(q_start[:, 0], float(q1_upper))
    return s_n, g_n, torch.stack([lo, hi], -1)


@lru_cache(maxsize=1)
def _panda_limits() -> tuple[tuple, tuple]:
    from bflightning.franka.robot import (
        load_panda,  # parses the URDF: only when a JointSpace needs it
    )

    lim = load_panda().limits
    return tuple(float(v) for v in lim.lower), tuple(float(v) for v in lim.upper)


@dataclass(frozen=True)
class JointSpace(TaskSpace):
    """The 7-DoF Panda in joint space: ``d = 7``, the q1-shift canonicalization.

    Parameters
    ----------
    canonicalize : bool, default True: ``q_canon = q - q1_start e1``
        (:func:`bflightning.twins.joint.canonicalize`); False: raw joint angles (world frame)
    map_heights : tuple of float, height slices of the top-down map (metres)
    map_size : float, side of the map window (metres), default 1.6
    map_resolution : int, cells per side, default 32
    lower, upper : tuples of 7 joint limits (radians), default the Panda URDF's; ``lower[0]``,
        ``upper[0]`` are the joint-1 interval fed to a network with ``condition_on_limits``
    """

    canonicalize: bool = True
    map_heights: tuple = joint_scene.DEFAULT_MAP_HEIGHTS
    map_size: float = joint_scene.DEFAULT_MAP_SIZE
    map_resolution: int = 32  # the Panda planners' (the map function's own default is 64)
    lower: tuple | None = None
    upper: tuple | None = None

    kind = "joint"
    d = 7

    def __post_init__(self):
        _check_bool("canonicalize", self.canonicalize)
        object.__setattr__(self, "map_heights", tuple(float(h) for h in self.map_heights))
        object.__setattr__(self, "map_size", float(self.map_size))
        object.__setattr__(self, "map_resolution", int(self.map_resolution))
        lo, hi = _panda_limits() if self.lower is None or self.upper is None else (None, None)
        lower = tuple(float(v) for v in (lo if self.lower is None else self.lower))
        upper = tuple(float(v) for v in (hi if self.upper is None else self.upper))
        if len(lower) != self.d or len(upper) != self.d or not all(
            a < b for a, b in zip(lower, upper, strict=True)
        ):
            raise ValueError(f"joint limits must be 7 pairs with lower < upper, "
                             f"got {lower}, {upper}")
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)

    def maps(self, scenes: Sequence, q_start):
        """Top-down maps in the network's frame: canonical (turned by ``-q1_start``) or, without
        canonicalization, the world map of the robot-base frame (rotation 0).

        Parameters
        ----------
        scenes : list of B TabletopScene; q_start : (B, 7) float array (radians)

        Returns
        -------
        (B, C, H, W) float32 tensor of 0/1
        """
        q = np.asarray(torch.as_tensor(q_start, dtype=torch.float64).cpu().numpy())
        if not self.canonicalize:
            q = np.zeros_like(q)
        maps = [joint_scene.canonical_map(sc, q[i], size=self.map_size,
                                          resolution=self.map_resolution, heights=self.map_heights)
                for i, sc in enumerate(scenes)]
        if not maps:
            return torch.zeros(0, len(self.map_heights), self.map_resolution, self.map_resolution)
        return torch.from_numpy(np.stack(maps).astype(np.float32))

    def task(self, start, goal, scenes=None, maps=None) -> TaskBatch:
        """The task batch in the network's frame.

        Parameters
        ----------
        start, goal : (B, 7) tensors, world frame (radians; converted to float64)
        scenes : list of B TabletopScene, optional; maps : (B, C, H, W) tensor, optional
        """
        q_start = torch.as_tensor(start).double()
        q_goal = torch.as_tensor(goal, device=q_start.device).double()
        if q_start.ndim != 2 or q_start.shape[-1] != self.d or q_goal.shape != q_start.shape:
            raise ValueError(f"q_start and q_goal must have shape (B, 7), got "
                             f"{tuple(q_start.shape)} and {tuple(q_goal.shape)}")
        s_n, g_n, limits = joint_inputs(q_start, q_goal, self.lower[0], self.upper[0],
                                        self.canonicalize)
        if maps is None and scenes is not None:
            maps = self.maps(scenes, q_start)
        elif maps is not None:
            maps = torch.as_tensor(maps, device=q_start.device)
        return TaskBatch(q_start, q_goal, s_n, g_n, maps, None if scenes is None else list(scenes),
                         (q_start, limits))

    def to_world(self, x_net, task: TaskBatch):
        return joint.decanonicalize(x_net, task.frame[0]) if self.canonicalize else x_net

    def to_net(self, x_world, task: TaskBatch):
        return joint.canonicalize(x_world, task.frame[0]) if self.canonicalize else x_world

    def velocity_to_world(self, v_net, task: TaskBatch):
        """Velocities are unchanged by the q1 shift (a copy)."""
        return joint.velocity_to_world(v_net, task.frame[0])

    def velocity_to_net(self, v_world, task: TaskBatch):
        """Velocities are unchanged by the q1 shift (a copy)."""
        return joint.velocity_to_canon(v_world, task.frame[0])

    def condition(self, net, task: TaskBatch, omega, *, encode_map_once: bool = True):
        if task.maps is None:
            raise ValueError("planning needs the tasks' scenes (or their maps)")
        dtype = next(net.parameters()).dtype
        B = task.start.shape[0]
        m = task.maps.to(dtype)
        limits = task.frame[1].to(dtype)
        s_in, g_in = task.start_net.to(dtype), task.goal_net.to(dtype)
        doubled_inputs = _needs_null(omega)  # omega None or 1: the batch is never doubled
        if doubled_inputs and not encode_map_once:
            emb2 = net.encode_map(torch.cat([m, m]))
            emb = emb2[:B]
        else:
            emb = net.encode_map(m)
            emb2 = torch.cat([emb, emb]) if doubled_inputs else None
        s2, g2, l2 = ((torch.cat([a, a]) for a in (s_in, g_in, limits)) if doubled_inputs
                      else (None, None, None))
        boxes = self.boxes(task, dtype) if getattr(net, "waypoint_features", 0) else None

        def call(xin, t, null, doubled, interval=None):
            h = {} if interval is None else {"interval": interval}
            # per-waypoint features of the current waypoints (doubled batches repeat them)
            f = None if boxes is None else waypoint_features(xin[: B], boxes)
            if doubled:
                f2 = None if f is None else torch.cat([f, f])
                return net.field(xin, t, s2, g2, emb2, null, l2, f2, **h).double()
            return net.field(xin, t, s_in, g_in, emb, null, limits, f, **h).double()

        def field(x, t, interval=None):
            return _guided(call, x.to(dtype), t, omega, task.start.device, interval)

        return field

    def boxes(self, task: TaskBatch, dtype=torch.float64):
        """The tasks' scene boxes in the network's frame, packed ``(B, nb, 9)``
        (:func:`bflightning.franka.features.packed_canonical_boxes`): what a network with
        per-waypoint features reads.

        Raises a one-line ValueError when the batch carries no scenes."""
        from bflightning.franka.features import packed_canonical_boxes  # see _sphere_collision

        if task.scenes is None:
            raise ValueError("this planner reads the scene at every waypoint: pass the tasks' "
                             "scenes, not only their maps")
        return packed_canonical_boxes(task.scenes, task.frame[0],
                                      canonicalize=self.canonicalize).to(dtype)

    def clip_x0(self, x_net, task: TaskBatch):
        """Clamp to the joint limits (world frame), back in the network's frame."""
        x_world = self.to_world(x_net, task)
        lo, hi = (torch.as_tensor(v, dtype=x_world.dtype) for v in (self.lower, self.upper))
        return self.to_net(torch.maximum(torch.minimum(x_world, hi), lo), task)

    def guide(self, x_net, task: TaskBatch, guidance, guide_fn: Callable):
        """Guidance on the sphere model's collision hinge (:func:`joint_collision_cost`, world
        joint angles: the trajectory is decanonicalized first) plus smoothness, descended in the
        world frame, with the joint limits as a hard projection after every gradient step
        (:func:`bflightning.franka.kinematics.project_to_limits`). Without the tasks' scenes the
        collision term is left out (limits and smoothness only)."""
        lower, upper = self.lower, self.upper
        boxes = None if task.scenes is None else _scene_boxes(task.scenes)

        def cost(q):
            c = float(guidance.smooth_weight) * smoothness_cost(q)
            if boxes is not None and float(guidance.weight) > 0.0:
                c = c + float(guidance.weight) * joint_collision_cost(
                    q, boxes, clearance=guidance.clearance, points=guidance.segment_points
                )
            return c

        def project(q):
            return project_to_limits(q, lower, upper)

        x_world = guide_fn(self.to_world(x_net, task), cost, guide_steps=guidance.guide_steps,
                           lr=guidance.lr, max_step=guidance.max_step, project=project)
        return self.to_net(x_world, task)


SPACES: dict[str, Any] = {"planar": PlanarSpace, "joint": JointSpace}


def space_from_dict(d: dict) -> TaskSpace:
    """The task space of :meth:`TaskSpace.to_dict` (one-line ValueError for a bad dict)."""
    if not isinstance(d, dict) or d.get("kind") not in SPACES:
        raise ValueError(f"task space must be a dict with kind in {sorted(SPACES)}, got {d!r:.120}")
    cls = SPACES[d["kind"]]
    kw = {k: v for k, v in d.items() if k != "kind"}
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(kw) - names)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} key(s) {unknown}; known: {sorted(names)}")
    try:
        return cls(**kw)
    except TypeError as exc:
        raise ValueError(f"bad {cls.__name__} settings ({exc})") from None
