"""Joint-space canonicalization of an arm whose first joint turns about the base's vertical axis.

Rotating the whole scene (robot base included) by ``alpha`` about the base axis ``z`` acts on
joint space as ``q1 -> q1 + alpha`` and leaves every other joint unchanged; translating robot
and scene together changes nothing. The canonical frame of a task ``(q_start, q_goal)`` is the
scene turned by ``-q1_start``, so that the canonical start has ``q1 = 0``::

    q_canon = q - q1_start e1,         p_canon = Rz(-q1_start) p_world

(``e1`` the first unit vector; velocities are unchanged by the shift). This is the joint-space
twin of :mod:`bfref.canon`: configurations play the role of points, ``q1_start`` that of the
heading, and obstacles (points, boxes, maps) rotate by ``-q1_start`` about the base axis.

Joint limits do not rotate with the scene: the canonical interval of ``q1`` is
``[lower1 - q1_start, upper1 - q1_start]`` (:func:`q1_limits_canon`), which depends on the task;
a planner that must respect limits can be conditioned on it.

Exactness: ``canonicalize`` touches only ``q[..., 0]``; the other joints are returned
bit-for-bit, the canonical start's ``q1`` is exactly 0, and ``decanonicalize(canonicalize(q))``
is exact whenever the subtraction is (e.g. values on a common dyadic grid); otherwise it is
within one rounding of ``q1``.

Batching: ``q_start`` has shape ``(*B, d)``; ``q`` has shape ``(*B, *M, d)`` (candidates ``K``,
waypoints ``N`` share their task's frame), as in :mod:`bfref.canon`.
"""

from __future__ import annotations

import numpy as np

from bfref._validate import as_float_array

__all__ = [
    "canonicalize",
    "decanonicalize",
    "shift_q1",
    "velocity_to_canon",
    "velocity_to_world",
    "goal_canon",
    "q1_limits_canon",
    "points_to_canon",
    "points_to_world",
    "boxes_to_canon",
]


def _q1_start(q: np.ndarray, q_start, name: str) -> np.ndarray:
    """``q_start[..., 0]`` reshaped to broadcast against ``q[..., 0]``."""
    d = q.shape[-1]
    q_start = as_float_array(q_start, "q_start", last_dim=d)
    lead = q_start.shape[:-1]
    if q.ndim - 1 < len(lead) or q.shape[: len(lead)] != lead:
        raise ValueError(
            f"{name} of shape {q.shape} does not start with the task batch shape {lead} of q_start"
        )
    return q_start[..., 0].reshape(lead + (1,) * (q.ndim - 1 - len(lead)))


def canonicalize(q, q_start):
    """World configurations to the canonical frame of their task: ``q1 - q1_start``.

    Parameters
    ----------
    q : (*B, *M, d) float array, world frame (radians; ``d >= 1``, joint 1 first)
    q_start : (*B, d) float array, world frame

    Returns
    -------
    q_canon : (*B, *M, d) float array; ``q_canon[..., 1:] == q[..., 1:]`` bit-for-bit

    Examples
    --------
    >>> canonicalize([[0.75, 0.1], [1.0, -0.2]], [0.75, 0.1])
    array([[ 0.  ,  0.1 ],
           [ 0.25, -0.2 ]])
    """
    q = as_float_array(q, "q", min_ndim=1)
    out = q.copy()
    out[..., 0] = q[..., 0] - _q1_start(q, q_start, "q")
    return out


def decanonicalize(q_canon, q_start):
    """Canonical configurations back to the world frame: ``q1_canon + q1_start``.

    Parameters
    ----------
    q_canon : (*B, *M, d) float array, canonical frame
    q_start : (*B, d) float array, world frame

    Returns
    -------
    q_world : (*B, *M, d) float array

    Examples
    --------
    >>> decanonicalize([[0.0, 0.1], [0.25, -0.2]], [0.75, 0.1])
    array([[ 0.75,  0.1 ],
           [ 1.  , -0.2 ]])
    """
    q_canon = as_float_array(q_canon, "q_canon", min_ndim=1)
    out = q_canon.copy()
    out[..., 0] = q_canon[..., 0] + _q1_start(q_canon, q_start, "q_canon")
    return out


def shift_q1(q, alpha):
    """The action of turning the scene by ``alpha`` about the base axis: ``q1 + alpha``.

    Parameters
    ----------
    q : (..., d) float array
    alpha : float or (...,) float array broadcastable against ``q[..., 0]``, radians

    Returns
    -------
    (..., d) float array

    Examples
    --------
    >>> shift_q1([0.5, 1.0, 2.0], 0.25)
    array([0.75, 1.  , 2.  ])
    """
    q = as_float_array(q, "q", min_ndim=1)
    alpha = as_float_array(alpha, "alpha")
    out = q.copy()
    out[..., 0] = q[..., 0] + alpha
    return out


def velocity_to_canon(v_world, q_start):
    """Joint velocities are unchanged by the shift: returns a float64 copy of ``v_world``.

    Parameters
    ----------
    v_world : (*B, *M, d) float array
    q_start : (*B, d) float array (checked for shape only)
    """
    v = as_float_array(v_world, "v_world", min_ndim=1)
    _q1_start(v, q_start, "v_world")
    return v.copy()


def velocity_to_world(v_canon, q_start):
    """Joint velocities are unchanged by the shift: returns a float64 copy of ``v_canon``.

    Parameters
    ----------
    v_canon : (*B, *M, d) float array
    q_start : (*B, d) float array (checked for shape only)
    """
    v = as_float_array(v_canon, "v_canon", min_ndim=1)
    _q1_start(v, q_start, "v_canon")
    return v.copy()


def goal_canon(q_start, q_goal):
    """The canonical goal ``q_goal - q1_start e1``, shape ``(*B, d)``.

    Examples
    --------
    >>> goal_canon([1.0, 0.5], [2.5, -0.5])
    array([ 1.5, -0.5])
    """
    q_start = as_float_array(q_start, "q_start", min_ndim=1)
    q_goal = as_float_array(q_goal, "q_goal", min_ndim=1)
    if q_goal.shape != q_start.shape:
        raise ValueError(
            f"q_start and q_goal must have the same shape, got {q_start.shape} and {q_goal.shape}"
        )
    return canonicalize(q_goal, q_start)


def q1_limits_canon(q_start, lower, upper):
    """The canonical interval of joint 1: ``(lower - q1_start, upper - q1_start)``.

    Joint limits are fixed to the robot, not to the scene, so this interval changes from task to
    task: it is the part of the problem that the symmetry does not remove.

    Parameters
    ----------
    q_start : (*B, d) float array, world frame
    lower, upper : float, the world limits of joint 1 (radians), ``lower < upper``

    Returns
    -------
    lo, hi : (*B,) float arrays, canonical limits of ``q1`` (``lo <= 0 <= hi`` for a start within
    limits)

    Examples
    --------
    >>> lo, hi = q1_limits_canon([1.0, 0.0], -2.5, 2.5)
    >>> float(lo), float(hi)
    (-3.5, 1.5)
    """
    q_start = as_float_array(q_start, "q_start", min_ndim=1)
    lower, upper = float(lower), float(upper)
    if not lower < upper:
        raise ValueError(f"joint-1 limits must satisfy lower < upper, got {lower} and {upper}")
    return lower - q_start[..., 0], upper - q_start[..., 0]


def _rotate_z(c, s, p):
    x, y = p[..., 0], p[..., 1]
    out = p.copy()
    out[..., 0] = c * x - s * y
    out[..., 1] = s * x + c * y
    return out


def points_to_canon(points, q1_start):
    """Points turned by ``-q1_start`` about the base axis: ``p_canon = Rz(-q1_start) p_world``.

    Parameters
    ----------
    points : (..., 2) or (..., 3) float array, base (world) frame; ``z`` is kept bit-for-bit
    q1_start : float, the start's joint-1 angle (radians)

    Returns
    -------
    points_canon : same shape, canonical frame

    Examples
    --------
    >>> np.round(points_to_canon([[0.0, 1.0, 0.5]], np.pi / 2), 12)
    array([[1. , 0. , 0.5]])
    """
    points = as_float_array(points, "points", min_ndim=1)
    if points.shape[-1] not in (2, 3):
        raise ValueError(f"points must have a last dimension of 2 or 3, got shape {points.shape}")
    a = float(as_float_array(q1_start, "q1_start"))
    return _rotate_z(np.cos(a), -np.sin(a), points)


def points_to_world(points_canon, q1_start):
    """Canonical points back to the base (world) frame: ``Rz(q1_start) p_canon``.

    Parameters
    ----------
    points_canon : (..., 2) or (..., 3) float array, canonical frame
    q1_start : float, radians

    Returns
    -------
    points_world : same shape
    """
    points_canon = as_float_array(points_canon, "points_canon", min_ndim=1)
    if points_canon.shape[-1] not in (2, 3):
        raise ValueError(
            f"points_canon must have a last dimension of 2 or 3, got shape {points_canon.shape}"
        )
    a = float(as_float_array(q1_start, "q1_start"))
    return _rotate_z(np.cos(a), np.sin(a), points_canon)


def boxes_to_canon(boxes, q1_start):
    """z-yawed boxes turned by ``-q1_start`` about the base axis.

    Parameters
    ----------
    boxes : (k, 7) float array, rows ``[cx, cy, cz, hx, hy, hz, yaw]``, base (world) frame
    q1_start : float, radians

    Returns
    -------
    boxes_canon : (k, 7) float array; centres rotated, ``yaw - q1_start``, sizes and ``cz`` kept

    Examples
    --------
    >>> np.round(boxes_to_canon([[0.0, 0.5, 0.1, 0.1, 0.2, 0.1, 0.0]], np.pi / 2), 12)
    array([[ 0.5       ,  0.        ,  0.1       ,  0.1       ,  0.2       ,
             0.1       , -1.57079633]])
    """
    boxes = as_float_array(np.reshape(boxes, (-1, 7)) if np.size(boxes) == 0 else boxes, "boxes")
    if boxes.ndim != 2 or boxes.shape[1] != 7:
        raise ValueError(
            f"boxes must have shape (k, 7) rows [cx, cy, cz, hx, hy, hz, yaw], got {boxes.shape}"
        )
    a = float(as_float_array(q1_start, "q1_start"))
    out = boxes.copy()
    out[:, :3] = points_to_canon(boxes[:, :3], a)
    out[:, 6] = boxes[:, 6] - a
    return out
