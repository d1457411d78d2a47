"""Task-centric canonicalization (Sec. 3.5 of the paper, Eqs. (10)-(12) of docs/method.md).

The canonical frame of a task ``(start, goal)`` puts ``start`` at the origin and ``goal`` on the
positive x-axis at ``(||goal - start||, 0)``::

    p_canon = R(-theta) (p_world - start),   theta = atan2(goal - start)

The rotation is built from the unit vector ``(goal - start) / ||goal - start||`` rather than from
``cos(atan2(...))``, so a quarter turn of the task permutes its entries exactly and canonical
coordinates of a quarter-turned task are bit-identical.

Batching: ``start`` and ``goal`` have shape ``(*B, 2)``; ``points`` has shape ``(*B, *M, 2)``: its
leading dimensions are the task batch ``B`` and any further dimensions (candidates ``K``,
waypoints ``N``) share that task's frame.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bfref._validate import as_float_array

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

#: Smallest start-goal distance for which the heading is defined (world units). Below it the
#: canonical frame is ill-conditioned: a tiny move of the goal turns the whole plan.
DEFAULT_MIN_DISTANCE = 1e-6


class CanonicalFrame(NamedTuple):
    """The canonical frame of a batch of tasks: ``world_from_canon(p) = R(theta) p + start``.

    Fields
    ------
    cos, sin : (*B,) float arrays, cosine and sine of the heading theta
    start : (*B, 2) float array, world frame
    distance : (*B,) float array, ``||goal - start||``
    """

    cos: np.ndarray
    sin: np.ndarray
    start: np.ndarray
    distance: np.ndarray


def frame(start, goal, *, min_distance: float = DEFAULT_MIN_DISTANCE) -> CanonicalFrame:
    """The canonical frame of tasks ``(start, goal)``.

    Parameters
    ----------
    start, goal : (*B, 2) float arrays, world frame
    min_distance : float, default ``DEFAULT_MIN_DISTANCE`` (1e-6); must be > 0
        ``ValueError`` when ``||goal - start|| < min_distance`` for any task.

    Returns
    -------
    CanonicalFrame
    """
    start = as_float_array(start, "start", last_dim=2)
    goal = as_float_array(goal, "goal", last_dim=2)
    if start.shape != goal.shape:
        raise ValueError(
            f"start and goal must have the same shape, got {start.shape} and {goal.shape}"
        )
    if not min_distance > 0:
        raise ValueError(f"min_distance must be > 0, got {min_distance}")
    delta = goal - start
    distance = np.hypot(delta[..., 0], delta[..., 1])
    if np.any(distance < min_distance):
        worst = float(np.min(distance))
        raise ValueError(
            f"start and goal are {worst:.3g} apart, closer than min_distance={min_distance:g}: "
            "the heading is undefined"
        )
    return CanonicalFrame(delta[..., 0] / distance, delta[..., 1] / distance, start, distance)


def heading(start, goal, *, min_distance: float = DEFAULT_MIN_DISTANCE):
    """Heading angle ``theta = atan2(goal - start)`` in radians, shape ``(*B,)``.

    Raises ``ValueError`` when ``||goal - start|| < min_distance`` (default 1e-6).

    Examples
    --------
    >>> float(heading([0.0, 0.0], [0.0, 2.0]))
    1.5707963267948966
    """
    f = frame(start, goal, min_distance=min_distance)
    return np.arctan2(f.sin, f.cos)


def _expand(f: CanonicalFrame, points: np.ndarray):
    extra = points.ndim - f.start.ndim
    if extra < 0 or points.shape[: f.start.ndim - 1] != f.start.shape[:-1]:
        raise ValueError(
            f"points of shape {points.shape} do not start with the task batch shape "
            f"{f.start.shape[:-1]} of start/goal"
        )
    shape = f.cos.shape + (1,) * extra
    start = f.start.reshape(f.start.shape[:-1] + (1,) * extra + (2,))
    return f.cos.reshape(shape), f.sin.reshape(shape), start


def canonicalize(points, start, goal, *, min_distance: float = DEFAULT_MIN_DISTANCE):
    """World points to the canonical frame: ``R(-theta)(p - start)``, Eq. (10).

    Parameters
    ----------
    points : (*B, *M, 2) float array, world frame
    start, goal : (*B, 2) float arrays, world frame

    Returns
    -------
    points_canon : (*B, *M, 2) float array, canonical frame

    Examples
    --------
    >>> canonicalize([[1.0, 1.0], [1.0, 3.0]], [1.0, 1.0], [1.0, 3.0])
    array([[0., 0.],
           [2., 0.]])
    """
    points = as_float_array(points, "points", last_dim=2)
    c, s, st = _expand(frame(start, goal, min_distance=min_distance), points)
    dx = points[..., 0] - st[..., 0]
    dy = points[..., 1] - st[..., 1]
    return np.stack([c * dx + s * dy, c * dy - s * dx], axis=-1)


def decanonicalize(points_canon, start, goal, *, min_distance: float = DEFAULT_MIN_DISTANCE):
    """Canonical points back to the world frame: ``R(theta) p_canon + start``, Eq. (11).

    Parameters
    ----------
    points_canon : (*B, *M, 2) float array, canonical frame
    start, goal : (*B, 2) float arrays, world frame

    Returns
    -------
    points_world : (*B, *M, 2) float array
    """
    points_canon = as_float_array(points_canon, "points_canon", last_dim=2)
    c, s, st = _expand(frame(start, goal, min_distance=min_distance), points_canon)
    x, y = points_canon[..., 0], points_canon[..., 1]
    return np.stack([c * x - s * y + st[..., 0], s * x + c * y + st[..., 1]], axis=-1)


def velocity_to_world(v_canon, start, goal, *, min_distance: float = DEFAULT_MIN_DISTANCE):
    """Canonical velocities to the world frame: ``R(theta) v_canon``, Eq. (12) (no translation).

    Parameters
    ----------
    v_canon : (*B, *M, 2) float array, canonical frame
    start, goal : (*B, 2) float arrays, world frame

    Returns
    -------
    v_world : (*B, *M, 2) float array
    """
    v_canon = as_float_array(v_canon, "v_canon", last_dim=2)
    c, s, _ = _expand(frame(start, goal, min_distance=min_distance), v_canon)
    x, y = v_canon[..., 0], v_canon[..., 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def velocity_to_canon(v_world, start, goal, *, min_distance: float = DEFAULT_MIN_DISTANCE):
    """World velocities to the canonical frame: ``R(-theta) v_world``.

    Parameters
    ----------
    v_world : (*B, *M, 2) float array, world frame
    start, goal : (*B, 2) float arrays, world frame

    Returns
    -------
    v_canon : (*B, *M, 2) float array
    """
    v_world = as_float_array(v_world, "v_world", last_dim=2)
    c, s, _ = _expand(frame(start, goal, min_distance=min_distance), v_world)
    x, y = v_world[..., 0], v_world[..., 1]
    return np.stack([c * x + s * y, c * y - s * x], axis=-1)


def goal_canon(start, goal, *, min_distance: float = DEFAULT_MIN_DISTANCE):
    """The canonical goal ``(||goal - start||, 0)``, shape ``(*B, 2)``.

    Examples
    --------
    >>> goal_canon([0.0, 0.0], [3.0, 4.0])
    array([5., 0.])
    """
    f = frame(start, goal, min_distance=min_distance)
    return np.stack([f.distance, np.zeros_like(f.distance)], axis=-1)
