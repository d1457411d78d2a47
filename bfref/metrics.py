"""Planning metrics, defined in docs/metrics.md.

For one task and ``K`` candidate trajectories ``(K, N, 2)``:

- a candidate is *valid* when none of its checked points is in collision (``signed_distance <
  margin``, which includes leaving the workspace) and, when ``start``/``goal`` are given, its end
  waypoints are within ``endpoint_tolerance`` of them;
- checked points are the waypoints plus ``checks_per_segment`` evenly spaced points strictly inside
  each segment;
- success: at least one valid candidate; valid rate: valid / K (a fraction);
- collision intensity: points in collision / points checked over all candidates, in percent;
- path length: mean over valid candidates of sum ||p_{i+1} - p_i||;
- diversity: sum over waypoints i of the total variance of the valid candidates' i-th waypoints,
  equal to the mean over ordered pairs (a, b) of ||x_a[i] - x_b[i]||^2 / 2 (see docs/metrics.md);
- smoothness (:func:`second_difference`, :func:`jerk`): the mean over waypoints of the norm of the
  second (third) finite difference ``||x_{i+1} - 2 x_i + x_{i-1}||`` (per waypoint, in the
  trajectory's units; no time scale, the waypoints are the time grid).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bfref._validate import as_float_array, check_int, check_number
from bfref.scene import Scene2D

__all__ = ["TaskMetrics", "Summary", "dense_points", "path_length", "diversity",
           "second_difference", "jerk", "evaluate", "summarize", "DEFAULT_MARGIN",
           "DEFAULT_CHECKS_PER_SEGMENT"]

#: Radius of the benchmark's point mass (world units).
DEFAULT_MARGIN = 0.01
DEFAULT_CHECKS_PER_SEGMENT = 5


class TaskMetrics(NamedTuple):
    """Metrics of one task's candidate set.

    Fields
    ------
    success : bool, at least one valid candidate
    valid_rate : float in [0, 1]
    collision_intensity : float, percent of checked points in collision
    path_length : float, mean length of valid candidates (NaN when none is valid)
    diversity : float, see module docstring (NaN when fewer than two are valid)
    n_valid : int
    valid : (K,) bool array
    """

    success: bool
    valid_rate: float
    collision_intensity: float
    path_length: float
    diversity: float
    n_valid: int
    valid: np.ndarray


class Summary(NamedTuple):
    """Metrics aggregated over tasks: rates are means over tasks; length and diversity are means
    over the tasks where they are defined."""

    success_rate: float
    valid_rate: float
    collision_intensity: float
    path_length: float
    diversity: float
    tasks: int


def dense_points(trajectories, checks_per_segment: int = DEFAULT_CHECKS_PER_SEGMENT):
    """Waypoints plus ``checks_per_segment`` evenly spaced interior points per segment, in order.

    Parameters
    ----------
    trajectories : (..., N, d) float array
    checks_per_segment : int >= 0

    Returns
    -------
    (..., N + (N - 1) * checks_per_segment, d) float array

    Examples
    --------
    >>> dense_points(np.array([[0.0], [1.0]]), 1)
    array([[0. ],
           [0.5],
           [1. ]])
    """
    x = as_float_array(trajectories, "trajectories", min_ndim=2)
    c = check_int(checks_per_segment, "checks_per_segment", minimum=0)
    s = (np.arange(c + 1, dtype=np.float64) / (c + 1))[:, None]  # (c+1, 1), s[0] = 0
    a, b = x[..., :-1, None, :], x[..., 1:, None, :]
    seg = (1.0 - s) * a + s * b  # (..., N-1, c+1, d)
    seg = seg.reshape(x.shape[:-2] + (-1, x.shape[-1]))
    return np.concatenate([seg, x[..., -1:, :]], axis=-2)


def path_length(trajectories):
    """Polyline length ``sum_i ||p_{i+1} - p_i||``: ``(..., N, d) -> (...,)``."""
    x = as_float_array(trajectories, "trajectories", min_ndim=2)
    return np.linalg.norm(np.diff(x, axis=-2), axis=-1).sum(axis=-1)


def second_difference(trajectories):
    """Mean size of the second difference per waypoint: ``(..., N, d) -> (...,)``.

    ``mean_{i=1..N-2} ||x_{i+1} - 2 x_i + x_{i-1}||`` (NaN when N < 3): 0 for a straight line at
    constant speed, large for a trajectory that zig-zags from one waypoint to the next.

    Examples
    --------
    >>> float(second_difference(np.array([[0.0], [1.0], [0.0], [1.0]])))
    2.0
    """
    x = as_float_array(trajectories, "trajectories", min_ndim=2)
    if x.shape[-2] < 3:
        return np.full(x.shape[:-2], np.nan)[()]
    return np.linalg.norm(np.diff(x, n=2, axis=-2), axis=-1).mean(axis=-1)


def jerk(trajectories):
    """Mean size of the third difference per waypoint: ``(..., N, d) -> (...,)``.

    ``mean_{i} ||x_{i+2} - 3 x_{i+1} + 3 x_i - x_{i-1}||`` (NaN when N < 4).

    Examples
    --------
    >>> float(jerk(np.array([[0.0], [0.0], [0.0], [1.0]])))
    1.0
    """
    x = as_float_array(trajectories, "trajectories", min_ndim=2)
    if x.shape[-2] < 4:
        return np.full(x.shape[:-2], np.nan)[()]
    return np.linalg.norm(np.diff(x, n=3, axis=-2), axis=-1).mean(axis=-1)


def diversity(trajectories):
    """Sum over waypoints of the total variance across candidates: ``(K, N, d) -> float``.

    Equals ``sum_i mean_{a,b} ||x_a[i] - x_b[i]||^2 / 2`` over ordered pairs; NaN when K < 2.

    Examples
    --------
    >>> float(diversity(np.array([[[0.0, 0.0]], [[2.0, 0.0]]])))
    1.0
    """
    x = as_float_array(trajectories, "trajectories", min_ndim=3)
    if x.shape[0] < 2:
        return float("nan")
    return float(x.var(axis=0).sum())


def evaluate(trajectories, scene: Scene2D, *, margin: float = DEFAULT_MARGIN,
             checks_per_segment: int = DEFAULT_CHECKS_PER_SEGMENT, start=None, goal=None,
             endpoint_tolerance: float = 1e-3) -> TaskMetrics:
    """Metrics of one task's ``K`` candidates.

    Parameters
    ----------
    trajectories : (K, N, 2) float array, world frame
    scene : Scene2D
    margin : float >= 0, default 0.01 (the point mass's radius); NaN, inf or a negative margin
        raise ``ValueError`` (they would score colliding candidates as valid, or every one invalid)
    checks_per_segment : int >= 0, default 5
    start, goal : (2,) float arrays, optional; when given, a candidate whose first/last waypoint is
        farther than ``endpoint_tolerance`` (default 1e-3) from them is invalid
    endpoint_tolerance : finite float >= 0

    Returns
    -------
    TaskMetrics
    """
    x = as_float_array(trajectories, "trajectories", last_dim=2)
    if x.ndim != 3 or x.shape[0] < 1 or x.shape[1] < 1:
        raise ValueError(f"trajectories must have shape (K, N, 2) with K, N >= 1, got {x.shape}")
    if not callable(getattr(scene, "occupied", None)):
        raise ValueError(f"scene must be a Scene2D, got {type(scene).__name__}")
    margin = check_number(margin, "margin", minimum=0)
    endpoint_tolerance = check_number(endpoint_tolerance, "endpoint_tolerance", minimum=0)
    K = x.shape[0]
    pts = dense_points(x, checks_per_segment)
    hit = scene.occupied(pts, margin=margin)  # (K, P)
    valid = ~hit.any(axis=1)
    for name, target, idx in (("start", start, 0), ("goal", goal, -1)):
        if target is not None:
            target = as_float_array(target, name, last_dim=2)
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


def summarize(results) -> Summary:
    """Aggregate :class:`TaskMetrics` over tasks (NaN-aware for length and diversity)."""
    results = list(results)
    if not results:
        raise ValueError("summarize needs at least one task")

    def mean(vals):
        vals = np.asarray(vals, dtype=np.float64)
        vals = vals[np.isfinite(vals)]
        return float(vals.mean()) if vals.size else float("nan")

    return Summary(
        success_rate=mean([r.success for r in results]),
        valid_rate=mean([r.valid_rate for r in results]),
        collision_intensity=mean([r.collision_intensity for r in results]),
        path_length=mean([r.path_length for r in results]),
        diversity=mean([r.diversity for r in results]),
        tasks=len(results),
    )
