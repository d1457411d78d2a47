"""The task-space base: what every robot's task space gives the planners (and the trainer).

A task is a start and a goal in the robot's state space, plus a scene. A :class:`TaskSpace` says
what the planner network sees of it:

- ``d``, the state dimension (2 for the planar point mass, 7 for the Panda);
- the frame choice ``canonicalize``: the task's canonical frame (BridgeFlow; equivariant by
  construction) or one fixed world frame (FlowMP, MPD, the ablation);
- the maps of a task batch in the network's frame, and the network call with classifier-free
  guidance (:meth:`TaskSpace.condition`, batched by :func:`bflightning.twins.cfg.guided_batch`);
- trajectories and velocities between the world and the network's frame, the task's start and
  goal in the network's frame, endpoint in-painting;
- the data range a diffusion planner clips to and the cost its guidance descends.

Each robot's space is one class in its own module (:mod:`.planar`, :mod:`.joint`), registered
by its ``kind`` in :data:`SPACES` (:func:`space_from_dict` reads a saved one back). Every
trajectory is ``(B, K, N, d)`` and every start/goal ``(B, d)``; frame conversions run in float64.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import torch

from bflightning.twins._validate import replace_fields

__all__ = ["TaskSpace", "TaskBatch", "inpaint", "segment_points", "smoothness_cost",
           "register_space", "space_from_dict", "SPACES"]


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


def smoothness_cost(x):
    """``sum_i ||x_{i+1} - x_i||^2`` per candidate: ``(..., N, d) -> (...)`` (any frame)."""
    return (torch.diff(x, dim=-2) ** 2).sum(dim=(-1, -2))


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


#: The task-space classes by ``kind`` (filled by :func:`register_space`)
SPACES: dict[str, type] = {}


def register_space(cls):
    """Class decorator: register a :class:`TaskSpace` subclass under its ``kind``."""
    if not cls.kind or cls.kind in SPACES:
        raise ValueError(f"task space kind {cls.kind!r} is empty or registered twice")
    SPACES[cls.kind] = cls
    return cls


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
