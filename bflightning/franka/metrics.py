"""Planning metrics of Panda trajectories in joint space, the Franka rows of docs/metrics.md.

The definitions of :mod:`bfref.metrics` with the point-mass collision test replaced by the arm's:
a checked configuration *fails* when it is outside the joint limits or the arm touches the table,
an obstacle (within the checker's margin) or itself. Checked configurations are the waypoints plus
``checks_per_segment`` evenly spaced configurations strictly inside each joint-space segment
(:func:`bfref.metrics.dense_points`). Joint-limit violations therefore make a candidate invalid
and count in the collision intensity. Path length is the joint-space polyline length (radians)
and diversity the summed per-waypoint variance, as in bfref.
"""

from __future__ import annotations

import numpy as np

from bfref.metrics import (
    DEFAULT_CHECKS_PER_SEGMENT,
    TaskMetrics,
    dense_points,
    diversity,
    path_length,
)

__all__ = ["evaluate", "failing_points"]


def failing_points(checker, points) -> np.ndarray:
    """Which configurations fail: outside the joint limits, or in collision.

    Parameters
    ----------
    checker : FrankaCollisionChecker of the task's scene (its margin is the benchmark's)
    points : (..., 7) float array, radians

    Returns
    -------
    (...,) bool array
    """
    q = np.asarray(points, dtype=np.float64)
    if q.ndim == 0 or q.shape[-1] != 7:
        raise ValueError(
            f"configurations must have 7 joint values (Panda arm), got shape {q.shape}"
        )
    flat = q.reshape(-1, 7)
    out = ~checker.robot.within_limits(flat)
    inside = ~out
    if inside.any():
        out[inside] = checker.in_collision(flat[inside])
    return out.reshape(q.shape[:-1])


def evaluate(
    trajectories,
    checker,
    *,
    checks_per_segment: int = DEFAULT_CHECKS_PER_SEGMENT,
    start=None,
    goal=None,
    endpoint_tolerance: float = 1e-3,
) -> TaskMetrics:
    """Metrics of one task's ``K`` joint-space candidates (mirrors bfref.metrics.evaluate).

    Parameters
    ----------
    trajectories : (K, N, 7) float array, radians
    checker : FrankaCollisionChecker of the task's scene
    checks_per_segment : int >= 0, default 5
    start, goal : (7,) float arrays, optional; a candidate whose first/last waypoint is farther
        than ``endpoint_tolerance`` (radians, Euclidean; default 1e-3) from them is invalid
    endpoint_tolerance : float >= 0

    Returns
    -------
    bfref.metrics.TaskMetrics (path length in radians)
    """
    x = np.asarray(trajectories, dtype=np.float64)
    if x.ndim != 3 or x.shape[-1] != 7:
        raise ValueError(f"trajectories must have shape (K, N, 7), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("trajectories contain NaN or inf")
    K = x.shape[0]
    pts = dense_points(x, checks_per_segment)
    hit = failing_points(checker, pts)  # (K, P)
    valid = ~hit.any(axis=1)
    for name, target, idx in (("start", start, 0), ("goal", goal, -1)):
        if target is not None:
            target = np.asarray(target, dtype=np.float64)
            if target.shape != (7,):
                raise ValueError(f"{name} must have 7 joint values, got shape {target.shape}")
            valid &= np.linalg.norm(x[:, idx] - target, axis=-1) <= endpoint_tolerance
    n_valid = int(valid.sum())
    lengths = path_length(x[valid]) if n_valid else np.zeros(0)
    return TaskMetrics(
        success=bool(n_valid > 0),
        valid_rate=n_valid / K if K else float("nan"),
        collision_intensity=100.0 * float(hit.mean()) if hit.size else float("nan"),
        path_length=float(lengths.mean()) if n_valid else float("nan"),
        diversity=diversity(x[valid]) if n_valid >= 2 else float("nan"),
        n_valid=n_valid,
        valid=valid,
    )
