"""Task-centric canonicalization, torch twin of :mod:`bfref.canon` (Eqs. (10)-(12) of
docs/method.md).

``p_canon = R(-theta) (p_world - start)`` with the rotation built from the unit vector
``(goal - start) / ||goal - start||`` (never from ``cos(atan2(...))``), so that a quarter turn of
a task permutes the entries exactly and canonical coordinates stay bit-identical.

Batching as in bfref: ``start``, ``goal`` are ``(*B, 2)``; ``points`` are ``(*B, *M, 2)``.
Computations run in the dtype of ``start``/``goal`` promoted with that of ``points``; call them
in float64 for canonicalization (the planner does) and cast to float32 only for the network.

Mirrors bfref.canon.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from bflightning.twins._validate import as_float_tensor, check_same_shape
from bfref.canon import DEFAULT_MIN_DISTANCE

__all__ = [
    "DEFAULT_MIN_DISTANCE",
    "CanonicalFrame",
    "heading",
    "frame",
    "canonicalize",
    "decanonicalize",
    "velocity_to_world",
    "velocity_to_canon",
    "goal_canon",
]


class CanonicalFrame(NamedTuple):
    """The canonical frame of a batch of tasks: ``world_from_canon(p) = R(theta) p + start``.

    Mirrors bfref.canon.CanonicalFrame (same fields, tensors).

    Fields
    ------
    cos, sin : (*B,) tensors
    start : (*B, 2) tensor, world frame
    distance : (*B,) tensor, ``||goal - start||``
    """

    cos: torch.Tensor
    sin: torch.Tensor
    start: torch.Tensor
    distance: torch.Tensor


def frame(start, goal, *, min_distance: float = DEFAULT_MIN_DISTANCE) -> CanonicalFrame:
    """The canonical frame of tasks ``(start, goal)``.

    Mirrors bfref.canon.frame. ``goal`` is cast to the dtype/device of ``start``.

    Parameters
    ----------
    start, goal : (*B, 2) tensors, world frame
    min_distance : float > 0, default 1e-6; ``ValueError`` when a task is shorter

    Returns
    -------
    CanonicalFrame
    """
    start = as_float_tensor(start, "start", last_dim=2)
    goal = as_float_tensor(goal, "goal", last_dim=2, dtype=start.dtype, device=start.device)
    check_same_shape(start, goal, "start", "goal")
    if not min_distance > 0:
        raise ValueError(f"min_distance must be > 0, got {min_distance}")
    delta = goal - start
    distance = torch.hypot(delta[..., 0], delta[..., 1])
    if bool((distance < min_distance).any()):
        worst = float(distance.min())
        raise ValueError(
            f"start and goal are {worst:.3g} apart, closer than min_distance={min_distance:g}: "
            "the heading is undefined"
        )
    return CanonicalFrame(delta[..., 0] / distance, delta[..., 1] / distance, start, distance)


def heading(start, goal, *, min_distance: float = DEFAULT_MIN_DISTANCE):
    """Heading angle ``theta = atan2(goal - start)``, shape ``(*B,)``.

    Mirrors bfref.canon.heading.
    """
    f = frame(start, goal, min_distance=min_distance)
    return torch.atan2(f.sin, f.cos)


def _expand(f: CanonicalFrame, points: torch.Tensor):
    extra = points.ndim - f.start.ndim
    if extra < 0 or tuple(points.shape[: f.start.ndim - 1]) != tuple(f.start.shape[:-1]):
        raise ValueError(
            f"points of shape {tuple(points.shape)} do not start with the task batch shape "
            f"{tuple(f.start.shape[:-1])} of start/goal"
        )
    shape = tuple(f.cos.shape) + (1,) * extra
    start = f.start.reshape(tuple(f.start.shape[:-1]) + (1,) * extra + (2,))
    return f.cos.reshape(shape), f.sin.reshape(shape), start


def _points(points, name, f):
    p = as_float_tensor(points, name, last_dim=2)
    return p.to(device=f.start.device)


def canonicalize(points, start, goal, *, min_distance: float = DEFAULT_MIN_DISTANCE):
    """World points to the canonical frame: ``R(-theta)(p - start)``, Eq. (10).

    Mirrors bfref.canon.canonicalize. Result dtype: promotion of ``points`` and ``start``.

    Parameters
    ----------
    points : (*B, *M, 2) tensor, world frame
    start, goal : (*B, 2) tensors, world frame

    Returns
    -------
    points_canon : (*B, *M, 2) tensor, canonical frame
    """
    f = frame(start, goal, min_distance=min_distance)
    points = _points(points, "points", f)
    c, s, st = _expand(f, points)
    dx = points[..., 0] - st[..., 0]
    dy = points[..., 1] - st[..., 1]
    return torch.stack([c * dx + s * dy, c * dy - s * dx], dim=-1)


def decanonicalize(points_canon, start, goal, *, min_distance: float = DEFAULT_MIN_DISTANCE):
    """Canonical points back to the world frame: ``R(theta) p_canon + start``, Eq. (11).

    Mirrors bfref.canon.decanonicalize.

    Parameters
    ----------
    points_canon : (*B, *M, 2) tensor, canonical frame
    start, goal : (*B, 2) tensors, world frame

    Returns
    -------
    points_world : (*B, *M, 2) tensor
    """
    f = frame(start, goal, min_distance=min_distance)
    points_canon = _points(points_canon, "points_canon", f)
    c, s, st = _expand(f, points_canon)
    x, y = points_canon[..., 0], points_canon[..., 1]
    return torch.stack([c * x - s * y + st[..., 0], s * x + c * y + st[..., 1]], dim=-1)


def velocity_to_world(v_canon, start, goal, *, min_distance: float = DEFAULT_MIN_DISTANCE):
    """Canonical velocities to the world frame: ``R(theta) v_canon``, Eq. (12).

    Mirrors bfref.canon.velocity_to_world.

    Parameters
    ----------
    v_canon : (*B, *M, 2) tensor, canonical frame
    start, goal : (*B, 2) tensors, world frame

    Returns
    -------
    v_world : (*B, *M, 2) tensor
    """
    f = frame(start, goal, min_distance=min_distance)
    v_canon = _points(v_canon, "v_canon", f)
    c, s, _ = _expand(f, v_canon)
    x, y = v_canon[..., 0], v_canon[..., 1]
    return torch.stack([c * x - s * y, s * x + c * y], dim=-1)


def velocity_to_canon(v_world, start, goal, *, min_distance: float = DEFAULT_MIN_DISTANCE):
    """World velocities to the canonical frame: ``R(-theta) v_world``.

    Mirrors bfref.canon.velocity_to_canon.

    Parameters
    ----------
    v_world : (*B, *M, 2) tensor, world frame
    start, goal : (*B, 2) tensors, world frame

    Returns
    -------
    v_canon : (*B, *M, 2) tensor
    """
    f = frame(start, goal, min_distance=min_distance)
    v_world = _points(v_world, "v_world", f)
    c, s, _ = _expand(f, v_world)
    x, y = v_world[..., 0], v_world[..., 1]
    return torch.stack([c * x + s * y, c * y - s * x], dim=-1)


def goal_canon(start, goal, *, min_distance: float = DEFAULT_MIN_DISTANCE):
    """The canonical goal ``(||goal - start||, 0)``, shape ``(*B, 2)``.

    Mirrors bfref.canon.goal_canon.
    """
    f = frame(start, goal, min_distance=min_distance)
    return torch.stack([f.distance, torch.zeros_like(f.distance)], dim=-1)
