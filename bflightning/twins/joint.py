"""Joint-space (q1-shift) canonicalization, torch twin of :mod:`bfref.joint`.

``q_canon = q - q1_start e1``: only joint 1 moves, velocities are unchanged. Same batching as
bfref: ``q_start`` is ``(*B, d)``, ``q`` is ``(*B, *M, d)``. Results keep the dtype/device of
``q`` (``q_start`` is cast to them). The obstacle rotations of bfref.joint (``points_to_canon``,
``boxes_to_canon``) have no twin: canonical maps are built once per task in NumPy.

Mirrors bfref.joint.
"""

from __future__ import annotations

import torch

from bflightning.twins._validate import as_float_tensor, check_same_shape

__all__ = [
    "canonicalize",
    "decanonicalize",
    "shift_q1",
    "velocity_to_canon",
    "velocity_to_world",
    "goal_canon",
    "q1_limits_canon",
]


def _q1_start(q: torch.Tensor, q_start, name: str) -> torch.Tensor:
    d = q.shape[-1]
    q_start = as_float_tensor(q_start, "q_start", last_dim=d, dtype=q.dtype, device=q.device)
    lead = tuple(q_start.shape[:-1])
    if q.ndim - 1 < len(lead) or tuple(q.shape[: len(lead)]) != lead:
        raise ValueError(
            f"{name} of shape {tuple(q.shape)} does not start with the task batch "
            f"shape {lead} of q_start"
        )
    return q_start[..., 0].reshape(lead + (1,) * (q.ndim - 1 - len(lead)))


def canonicalize(q, q_start):
    """Mirrors bfref.joint.canonicalize: ``q1 - q1_start``; other joints returned as they are.

    q : (*B, *M, d) tensor; q_start : (*B, d) tensor. Returns (*B, *M, d) tensor.
    """
    q = as_float_tensor(q, "q", min_ndim=1)
    out = q.clone()
    out[..., 0] = q[..., 0] - _q1_start(q, q_start, "q")
    return out


def decanonicalize(q_canon, q_start):
    """Mirrors bfref.joint.decanonicalize: ``q1_canon + q1_start``."""
    q_canon = as_float_tensor(q_canon, "q_canon", min_ndim=1)
    out = q_canon.clone()
    out[..., 0] = q_canon[..., 0] + _q1_start(q_canon, q_start, "q_canon")
    return out


def shift_q1(q, alpha):
    """Mirrors bfref.joint.shift_q1: the scene turned by ``alpha``, ``q1 + alpha``."""
    q = as_float_tensor(q, "q", min_ndim=1)
    alpha = as_float_tensor(alpha, "alpha", dtype=q.dtype, device=q.device)
    out = q.clone()
    out[..., 0] = q[..., 0] + alpha
    return out


def velocity_to_canon(v_world, q_start):
    """Mirrors bfref.joint.velocity_to_canon: a copy (the shift leaves velocities unchanged)."""
    v = as_float_tensor(v_world, "v_world", min_ndim=1)
    _q1_start(v, q_start, "v_world")
    return v.clone()


def velocity_to_world(v_canon, q_start):
    """Mirrors bfref.joint.velocity_to_world: a copy."""
    v = as_float_tensor(v_canon, "v_canon", min_ndim=1)
    _q1_start(v, q_start, "v_canon")
    return v.clone()


def goal_canon(q_start, q_goal):
    """Mirrors bfref.joint.goal_canon: ``q_goal - q1_start e1``, shape ``(*B, d)``."""
    q_start = as_float_tensor(q_start, "q_start", min_ndim=1)
    q_goal = as_float_tensor(
        q_goal, "q_goal", min_ndim=1, dtype=q_start.dtype, device=q_start.device
    )
    check_same_shape(q_start, q_goal, "q_start", "q_goal")
    return canonicalize(q_goal, q_start)


def q1_limits_canon(q_start, lower, upper):
    """Mirrors bfref.joint.q1_limits_canon: ``(lower - q1_start, upper - q1_start)``, ``(*B,)``
    each; the conditioning input of a limit-aware planner."""
    q_start = as_float_tensor(q_start, "q_start", min_ndim=1)
    lower, upper = float(lower), float(upper)
    if not lower < upper:
        raise ValueError(f"joint-1 limits must satisfy lower < upper, got {lower} and {upper}")
    return lower - q_start[..., 0], upper - q_start[..., 0]
