"""Planning metrics of Panda trajectories in joint space, the Franka rows of docs/metrics.md.

The definitions of :mod:`bfref.metrics` with the point-mass collision test replaced by the arm's:
a checked configuration *fails* when it is outside the joint limits or the arm touches the table,
an obstacle (within the checker's margin) or itself. Checked configurations
(:func:`check_configurations`) are the waypoints plus, inside each joint-space segment, evenly
spaced configurations **at most** ``max_step`` **radians apart in every joint** (max-norm; default
:data:`DEFAULT_MAX_STEP` = 0.02 rad, the expert generator's ``dense_resolution``, so a plan and
an expert are checked alike). The spacing follows the trajectory: a 0.64 rad segment gets 32
sub-steps, a 0.01 rad one none. Joint-limit violations make a candidate invalid and count in the
collision intensity (the percentage of checked configurations that fail, over all candidates).
Path length is the joint-space polyline length (radians) and diversity the summed per-waypoint
variance, as in bfref.

Smoothness (:func:`smoothness`, over the candidates it is given, the valid ones in the rows):
the joint-space length relative to the task's expert (median over candidates of ``length /
expert_length``), the end-effector path length (metres, the polyline of
:data:`~bflightning.franka.robot.EE_LINK` through the waypoints) and the mean second and third
difference per waypoint (:func:`bfref.metrics.second_difference`, :func:`bfref.metrics.jerk`,
radians).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bfref.metrics import TaskMetrics, diversity, jerk, path_length, second_difference

__all__ = [
    "joint_trajectories",
    "DEFAULT_MAX_STEP",
    "Smoothness",
    "check_configurations",
    "evaluate",
    "failing_points",
    "smoothness",
]

#: Largest joint step (radians, max-norm over the 7 joints) between checked configurations: the
#: expert generator's dense re-check (``JointExpertConfig.dense_resolution``).
DEFAULT_MAX_STEP = 0.02


class Smoothness(NamedTuple):
    """Smoothness of one task's candidates (NaN fields when there is none).

    Fields
    ------
    length_ratio : float, median over candidates of joint-space length / ``expert_length``
    path_length : float, mean joint-space length (radians)
    ee_path_length : float, mean end-effector path length through the waypoints (metres)
    second_difference : float, mean over candidates of the mean ||second difference|| per waypoint
        (radians)
    jerk : float, the same with the third difference (radians)
    n : int, candidates measured
    """

    length_ratio: float
    path_length: float
    ee_path_length: float
    second_difference: float
    jerk: float
    n: int



def joint_trajectories(trajectories, dof: int | None = None) -> np.ndarray:
    """``trajectories`` as a float64 ``(K, N, dof)`` array of finite joint angles (radians);
    one-line ValueError for a wrong shape (``dof`` None: any last dimension), NaN or inf."""
    x = np.asarray(trajectories, dtype=np.float64)
    if x.ndim != 3 or (dof is not None and x.shape[-1] != dof):
        raise ValueError(f"trajectories must have shape (K, N, {dof or 'd'}), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("trajectories contain NaN or inf")
    return x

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
    d = checker.robot.dof
    if q.ndim == 0 or q.shape[-1] != d:
        raise ValueError(
            f"configurations must have {d} joint values ({checker.robot.title} arm), "
            f"got shape {q.shape}"
        )
    flat = q.reshape(-1, d)
    out = ~checker.robot.within_limits(flat)
    inside = ~out
    if inside.any():
        out[inside] = checker.in_collision(flat[inside])
    return out.reshape(q.shape[:-1])


def check_configurations(trajectories, max_step: float = DEFAULT_MAX_STEP):
    """The configurations a validity check visits: every waypoint and, inside each segment,
    configurations at most ``max_step`` apart in every joint.

    Segment ``a -> b`` is split into ``n = max(1, ceil(max_j |b_j - a_j| / max_step))`` equal
    steps; its configurations are ``(1 - s) a + s b`` for ``s = 0, 1/n, ..., (n - 1)/n``, and each
    candidate's last waypoint closes the list (the same points as the expert generator's
    ``motion_points`` with ``ends``).

    Parameters
    ----------
    trajectories : (K, N, 7) float array, radians
    max_step : float > 0, radians, default :data:`DEFAULT_MAX_STEP`

    Returns
    -------
    points : (P, 7) float64 array
    owner : (P,) int64 array, the candidate each configuration belongs to (non-decreasing)

    Examples
    --------
    >>> x = np.zeros((1, 2, 7)); x[0, 1, 0] = 0.05
    >>> p, owner = check_configurations(x, 0.02)
    >>> p[:, 0].round(6).tolist(), owner.tolist()
    ([0.0, 0.016667, 0.033333, 0.05], [0, 0, 0, 0])
    """
    x = np.asarray(trajectories, dtype=np.float64)
    if x.ndim != 3:
        raise ValueError(f"trajectories must have shape (K, N, d), got {x.shape}")
    if not (np.isfinite(max_step) and max_step > 0):
        raise ValueError(f"max_step must be a finite number > 0 (radians), got {max_step}")
    K, N, d = x.shape
    a, b = x[:, :-1].reshape(-1, d), x[:, 1:].reshape(-1, d)  # (K (N-1), d), candidate-major
    n = np.maximum(1, np.ceil(np.abs(b - a).max(axis=-1, initial=0.0) / max_step)).astype(np.int64)
    seg = np.repeat(np.arange(n.size), n)
    j = np.arange(seg.size) - np.repeat(np.cumsum(n) - n, n)
    s = (j / n[seg])[:, None]
    inner = (1.0 - s) * a[seg] + s * b[seg]
    # a convex combination lies between its ends, but rounding can put it one ulp past them:
    # past a joint limit that both ends sit on (refinement and the planner clamp to the limits),
    # which made in-limit plans "invalid" (12 of 40 on a MotionBenchMaker problem, found by the
    # pybullet agreement of bf benchmark --pybullet); clipped back into the segment's box
    inner = np.clip(inner, np.minimum(a[seg], b[seg]), np.maximum(a[seg], b[seg]))
    inner_owner = seg // max(N - 1, 1)
    # insert each candidate's last waypoint after its segments, keeping the owners sorted
    ends = np.searchsorted(inner_owner, np.arange(K), side="right")
    points = np.insert(inner, ends, x[:, -1], axis=0)
    owner = np.insert(inner_owner, ends, np.arange(K))
    return points, owner.astype(np.int64)


def evaluate(
    trajectories,
    checker,
    *,
    max_step: float = DEFAULT_MAX_STEP,
    start=None,
    goal=None,
    endpoint_tolerance: float = 1e-3,
) -> TaskMetrics:
    """Metrics of one task's ``K`` joint-space candidates (mirrors bfref.metrics.evaluate, with
    the check spacing of :func:`check_configurations`).

    Parameters
    ----------
    trajectories : (K, N, 7) float array, radians
    checker : FrankaCollisionChecker of the task's scene
    max_step : float > 0, radians between checked configurations (max-norm), default 0.02
    start, goal : (7,) float arrays, optional; a candidate whose first/last waypoint is farther
        than ``endpoint_tolerance`` (radians, Euclidean; default 1e-3) from them is invalid
    endpoint_tolerance : float >= 0

    Returns
    -------
    bfref.metrics.TaskMetrics (path length in radians; collision intensity in percent of the
    checked configurations)
    """
    x = joint_trajectories(trajectories, checker.robot.dof)
    K = x.shape[0]
    pts, owner = check_configurations(x, max_step)
    hit = failing_points(checker, pts)  # (P,)
    valid = np.bincount(owner[hit], minlength=K) == 0
    for name, target, idx in (("start", start, 0), ("goal", goal, -1)):
        if target is not None:
            target = np.asarray(target, dtype=np.float64)
            if target.shape != (x.shape[-1],):
                raise ValueError(f"{name} must have {x.shape[-1]} joint values, "
                                 f"got shape {target.shape}")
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


def smoothness(trajectories, robot, *, expert_length: float | None = None) -> Smoothness:
    """Length and smoothness of candidates (the valid ones, in the evaluation rows).

    Parameters
    ----------
    trajectories : (K, N, 7) float array, radians (K may be 0: every field NaN)
    robot : Arm (e.g. :func:`bflightning.franka.robot.load_panda`), for the tool's path
    expert_length : float > 0 or None, the task's mean expert joint-space length (radians);
        None: ``length_ratio`` is NaN

    Returns
    -------
    Smoothness
    """
    x = np.asarray(trajectories, dtype=np.float64)
    if x.ndim != 3 or x.shape[-1] != robot.dof:
        raise ValueError(f"trajectories must have shape (K, N, {robot.dof}), got {x.shape}")
    K, N, d = x.shape
    if K == 0:
        nan = float("nan")
        return Smoothness(nan, nan, nan, nan, nan, 0)
    lengths = path_length(x)
    ratio = (float(np.median(lengths / float(expert_length)))
             if expert_length is not None and expert_length > 0 else float("nan"))
    ee = robot.ee_position(x.reshape(-1, d)).reshape(K, N, 3)
    return Smoothness(
        length_ratio=ratio,
        path_length=float(lengths.mean()),
        ee_path_length=float(path_length(ee).mean()),
        second_difference=float(np.mean(second_difference(x))),
        jerk=float(np.mean(jerk(x))),
        n=K,
    )
